"""Predict: D estimated from posture alone with calibrated coefficients (monitoring)."""

from __future__ import annotations

import numpy as np

from fieldtest.core.band import Band, coefficient_sd
from fieldtest.core.blocks import block_rows, carry_blocks
from fieldtest.core.clean import grid_span
from fieldtest.core.dsp import lowpass_valid
from fieldtest.core.models import MODELS
from fieldtest.core.safety import ExceedanceFinder
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.errors import ConfigError
from fieldtest.io.blocks import TableReader, TableWriter
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.blocked import Resampler, Source, lowpass_overlap
from fieldtest.stages.campaign import COEFFICIENTS_SCHEMA
from fieldtest.stages.params import PredictParams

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
    reader = TableReader(ctx.store.path("ingest", "posture.parquet"))
    meta = reader.meta
    fs = params.sync.grid_rate_hz
    block = block_rows(ctx.memory_mb, len(reader.columns) + 3 * len(spec.regressors) + 6)
    src = Source(reader, block=block)
    posture = Resampler(src, meta["units"], leeward_side=ctx.config.leeward_side, params=params.sync, despiked=True,
                        columns=[c for c in spec.regressors if c in reader.columns])
    first, n_grid = grid_span(src.first_s, src.last_s, sfreq_hz=fs)
    cutoff = doc.get("filter", {}).get("cutoff_hz", params.filter.cutoff_hz)
    fp = params.filter
    # each regressor is filtered where the ones before it kept their samples: the overlap covers them all
    overlap = len(spec.regressors) * lowpass_overlap(sfreq_hz=fs, cutoffs=[cutoff], order=fp.order, edge_s=fp.edge_s)
    pi = doc["prediction_interval"]
    band = Band.from_dict(doc["prediction_band"]) if "prediction_band" in doc else None
    warn = ExceedanceFinder("D_hat", limit=params.warning_level)
    over = ExceedanceFinder("D_hat", limit=params.limit)
    d_max, n_valid = None, 0
    units = {TIME_COLUMN: "s", "valid": "bool", **{k: meta["units"].get(k, "") for k in spec.regressors},
             "D_hat": "1", "D_hat_lo": "1", "D_hat_hi": "1"}
    out_meta = {"units": units, "clock": "posture",
                "provenance": {"stage": NAME, "stage_version": VERSION,
                               "params": params.model_dump(exclude={"coefficients"}), "coefficients": coef}}
    with TableWriter(ctx.store.path(NAME, PREDICTED), out_meta) as writer:
        for lo, a, b, hi in carry_blocks(n_grid, block, overlap):
            grid = np.arange(first + lo, first + hi) / fs
            cols, valid = posture.onto(grid)
            filt = {}
            for name in spec.regressors:
                filt[name], ok = lowpass_valid(cols[name], valid, sfreq_hz=fs, cutoff_hz=cutoff, order=fp.order,
                                               edge_s=fp.edge_s)
                valid = valid & ok
            own = slice(a - lo, b - lo)
            grid, valid, filt = grid[own], valid[own], {k: v[own] for k, v in filt.items()}
            D_hat = np.where(valid, spec.predict(filt, coef), np.nan)
            if band is not None:  # a spread that depends on |D̂|, with the coefficients' own uncertainty
                sd = coefficient_sd({c: filt[x] for c, x in zip(spec.coefficients, spec.regressors, strict=True)},
                                    doc.get("se", {}))
                d_lo, d_hi = band.limits(D_hat, sd)
            else:  # a coefficients.json from before the level-dependent band
                d_lo, d_hi = D_hat + pi["q025"], D_hat + pi["q975"]
            warn.add(grid, D_hat, start=a, valid=valid)
            over.add(grid, D_hat, start=a, valid=valid)
            finite = np.abs(D_hat[valid])
            if finite.size:
                d_max = max(d_max or 0.0, float(finite.max()))
            n_valid += int(valid.sum())
            writer.write({TIME_COLUMN: grid, "valid": valid, **filt, "D_hat": D_hat, "D_hat_lo": d_lo,
                          "D_hat_hi": d_hi})

    def event(e, limit: float) -> dict:
        out = e.to_dict()
        if band is not None:
            out["p_exceed"] = band.p_exceed(e.max, limit)  # P(|D| > limit) at the stretch's extreme
        return out

    out = StageOutput()
    if why := disagreement(doc):
        out.warnings.append(why)
    spikes = dict(posture.spikes)
    if spikes:
        out.warnings.append("posture: removed " + ", ".join(f"{n} spike(s) in {k}" for k, n in spikes.items()))
    over_events, warn_events = over.events(), warn.events()
    if over_events:
        out.warnings.append(f"|D̂| exceeds the limit {params.limit:g} in {len(over_events)} stretch(es)")
    out.results["prediction"] = {
        "model": spec.name,
        "coefficients": coef,
        "prediction_interval": pi,
        "clock": "posture",
        "D_hat_max": d_max,
        "warning_level": params.warning_level,
        "limit": params.limit,
        "band": "level-dependent (bins of |D̂|) with coefficient uncertainty" if band is not None else "constant",
        "lag_s": doc.get("lag_s"),
        "warnings": [event(e, params.warning_level) for e in warn_events],
        "exceedances": [event(e, params.limit) for e in over_events],
        "valid_fraction": n_valid / n_grid,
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
