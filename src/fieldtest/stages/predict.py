"""Predict: D estimated from posture alone with calibrated coefficients (monitoring)."""

from __future__ import annotations

import numpy as np

from fieldtest.core import indices
from fieldtest.core.band import Band, coefficient_sd
from fieldtest.core.clean import bridge_limit_s, resample, uniform_grid
from fieldtest.core.dsp import lowpass_valid
from fieldtest.core.models import MODELS
from fieldtest.core.safety import exceedances
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.errors import ConfigError
from fieldtest.io.store import read_table, write_table
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.campaign import COEFFICIENTS_SCHEMA
from fieldtest.stages.params import PredictParams
from fieldtest.stages.sync import despike

NAME, VERSION = "predict", 3
PREDICTED = "predicted.parquet"


def disagreement(doc: dict) -> str | None:
    """A sentence when coefficients.json comes from calibration runs that disagree, else None."""
    if doc.get("runs_agree") is not False:
        return None
    parts = [f"{name} (p = {a['p_homogeneity']:.2g}, I² = {a['i2']:.0%})" for name, a in doc.get("agreement", {}).items()
             if a.get("agree") is False and a.get("p_homogeneity") is not None and name != "j"]
    which = ", ".join(parts) or "C or E"
    return (f"the coefficients come from calibration runs that disagree on {which}: their pooled values average over "
            "real differences between runs, and D̂ may be off on any one train")


def check_coefficients(doc: dict, *, file: str) -> dict:
    """The coefficients of a coefficients.json, or a ConfigError that says what is missing."""
    if doc.get("schema") != COEFFICIENTS_SCHEMA:
        raise ConfigError(f"is not a fieldtest coefficients file (schema {doc.get('schema')!r}, "
                          f"expected {COEFFICIENTS_SCHEMA!r})", file=file)
    spec = MODELS[doc.get("model", "D3")]
    missing = [k for k in spec.names if not isinstance(doc.get(k), int | float)]
    if missing or "prediction_interval" not in doc:
        raise ConfigError(f"lacks {', '.join(missing) or 'prediction_interval'}", file=file)
    return {k: float(doc[k]) for k in spec.names}


def run(ctx: RunContext, params: PredictParams) -> StageOutput:
    doc = params.coefficients
    spec = MODELS[doc.get("model", "D3")]
    coef = check_coefficients(doc, file="coefficients")
    posture, meta = read_table(ctx.store.path("ingest", "posture.parquet"))
    t = posture[TIME_COLUMN]
    lee = indices.leeward_frame({k: v for k, v in posture.items() if k != TIME_COLUMN}, ctx.config.leeward_side)
    lee, spikes = despike(lee, meta["units"], params.sync)
    fs = params.sync.grid_rate_hz
    grid = uniform_grid(t[0], t[-1], sfreq_hz=fs)
    cols, valid = resample(t, {k: lee[k] for k in spec.regressors}, grid,
                           max_gap_s=bridge_limit_s(t, params.sync.max_gap_samples))
    cutoff = doc.get("filter", {}).get("cutoff_hz", params.filter.cutoff_hz)
    filt = {}
    for name in spec.regressors:
        filt[name], ok = lowpass_valid(cols[name], valid, sfreq_hz=fs, cutoff_hz=cutoff, order=params.filter.order,
                                       edge_s=params.filter.edge_s)
        valid = valid & ok
    D_hat = np.where(valid, spec.predict(filt, coef), np.nan)
    pi = doc["prediction_interval"]
    band = Band.from_dict(doc["prediction_band"]) if "prediction_band" in doc else None
    if band is not None:  # a spread that depends on |D̂|, with the coefficients' own uncertainty
        sd = coefficient_sd({c: filt[x] for c, x in zip(spec.coefficients, spec.regressors, strict=True)},
                            doc.get("se", {}))
        lo, hi = band.limits(D_hat, sd)
    else:  # a coefficients.json from before the level-dependent band
        lo, hi = D_hat + pi["q025"], D_hat + pi["q975"]
    warn = exceedances("D_hat", grid, D_hat, limit=params.warning_level, valid=valid)
    over = exceedances("D_hat", grid, D_hat, limit=params.limit, valid=valid)

    def event(e, limit: float) -> dict:
        out = e.to_dict()
        if band is not None:
            out["p_exceed"] = band.p_exceed(e.max, limit)  # P(|D| > limit) at the stretch's extreme
        return out

    out = StageOutput()
    if why := disagreement(doc):
        out.warnings.append(why)
    if spikes:
        out.warnings.append("posture: removed " + ", ".join(f"{n} spike(s) in {k}" for k, n in spikes.items()))
    if over:
        out.warnings.append(f"|D̂| exceeds the limit {params.limit:g} in {len(over)} stretch(es)")
    write_table(ctx.store.path(NAME, PREDICTED),
                {TIME_COLUMN: grid, "valid": valid, **filt, "D_hat": D_hat, "D_hat_lo": lo, "D_hat_hi": hi},
                {"units": {TIME_COLUMN: "s", "valid": "bool", **{k: meta["units"].get(k, "") for k in filt},
                           "D_hat": "1", "D_hat_lo": "1", "D_hat_hi": "1"},
                 "clock": "posture",
                 "provenance": {"stage": NAME, "stage_version": VERSION,
                                "params": params.model_dump(exclude={"coefficients"}), "coefficients": coef}})
    finite = np.abs(D_hat[valid])
    out.results["prediction"] = {
        "model": spec.name,
        "coefficients": coef,
        "prediction_interval": pi,
        "clock": "posture",
        "D_hat_max": float(finite.max()) if finite.size else None,
        "warning_level": params.warning_level,
        "limit": params.limit,
        "band": "level-dependent (bins of |D̂|) with coefficient uncertainty" if band is not None else "constant",
        "lag_s": doc.get("lag_s"),
        "warnings": [event(e, params.warning_level) for e in warn],
        "exceedances": [event(e, params.limit) for e in over],
        "valid_fraction": float(valid.mean()),
    }
    return out


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=("ingest/posture.parquet",),
    writes=(f"{NAME}/{PREDICTED}",),
    func=run,
    description="D̂ = C·θ + E·y + j from posture alone, with a prediction interval and exceedances",
)
