"""Fit: D3, D2 and D1 with HAC intervals, peaks and CerrD, safety events, analytic coefficients."""

from __future__ import annotations

import numpy as np

from fieldtest.core.analytic import closed_form
from fieldtest.core.models import MODELS
from fieldtest.core.peaks import cerr, largest_peaks
from fieldtest.core.regression import fit_model
from fieldtest.core.safety import exceedances
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.errors import SignalError, StageError
from fieldtest.io.store import read_table, read_table_meta, write_table
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.filter import FILTERED
from fieldtest.stages.params import FitParams
from fieldtest.stages.sync import ALIGNED
from fieldtest.stages.vehicle import NO_VEHICLE, run_vehicle

NAME, VERSION = "fit", 3
PREDICTED = "predicted.parquet"

#: Why fieldtest decimates before fitting, stated where the number is made.
DECIMATION_NOTE = (
    "fitted on the 2 Hz low-passed series decimated to fit_rate_hz: the dropped samples carry no "
    "information above the cut-off, so the estimates are unchanged, and the HAC intervals account "
    "for the autocorrelation that remains"
)


def fit_all(cols: dict[str, np.ndarray], valid: np.ndarray, *, step: int) -> tuple[dict, list[str]]:
    """Fit every model whose regressors exist; returns fits by name and warnings."""
    fits, warnings = {}, []
    for name, spec in MODELS.items():
        missing = [r for r in spec.regressors if r not in cols]
        if missing:
            warnings.append(f"{name} skipped: no {', '.join(missing)} in this run")
            continue
        ok = valid & np.isfinite(cols["D"])
        for r in spec.regressors:
            ok &= np.isfinite(cols[r])
        idx = np.flatnonzero(ok)
        idx = idx[idx % step == 0]
        try:
            fits[name] = fit_model(spec, {r: cols[r][idx] for r in spec.regressors}, cols["D"][idx])
        except SignalError as exc:
            warnings.append(f"{name} not fitted: {exc.message}")
    return fits, warnings


def sync_effect(cols: dict[str, np.ndarray], valid: np.ndarray, t: np.ndarray, *, lag_s: float, step: int,
                reference) -> dict | None:
    """What cross-correlation sync would have done to D3 on a pulse-synced run.

    Cross-correlation moves the posture so that it lines up with D, absorbing the measured
    lag of D behind the posture (``lag_s``, negative when D leads). D3 is refitted with roll
    and lateral moved by that lag, and the relative change of C and E is returned.
    """
    shifted = dict(cols)
    for name in MODELS["D3"].regressors:
        # D(t) follows the posture at t − lag: that is the posture cross-correlation lines up with D(t)
        shifted[name] = np.interp(t - lag_s, t, cols[name], left=np.nan, right=np.nan)
    fits, _ = fit_all({k: shifted[k] for k in ("D", *MODELS["D3"].regressors)}, valid, step=step)
    if "D3" not in fits:
        return None
    ref, new = reference.coefficients, fits["D3"].coefficients
    return {"lag_s": lag_s, "C_per_deg_xcorr": new["C_per_deg"], "E_per_m_xcorr": new["E_per_m"],
            "r2": reference.r2, "r2_xcorr": fits["D3"].r2,
            "C_change": new["C_per_deg"] / ref["C_per_deg"] - 1.0, "E_change": new["E_per_m"] / ref["E_per_m"] - 1.0}


def run(ctx: RunContext, params: FitParams) -> StageOutput:
    cols, meta = read_table(ctx.store.path("filter", FILTERED))
    names = read_table_meta(ctx.store.path("sync", ALIGNED)).get("units", {})
    aligned, _ = read_table(ctx.store.path("sync", ALIGNED),
                            columns=[TIME_COLUMN, *(["position_m"] if "position_m" in names else [])])
    fs = meta["grid_rate_hz"]
    valid = cols["valid"].astype(bool)
    t = cols[TIME_COLUMN]
    step = max(1, int(round(fs / params.fit_rate_hz)))
    out = StageOutput()
    sync = read_table_meta(ctx.store.path("sync", ALIGNED)).get("sync", {})
    if sync.get("method") == "xcorr":
        out.warnings.append(
            f"clocks were aligned by cross-correlation (offset {sync.get('offset_s', float('nan')):.3f} s), not by a "
            "pulse: any lead of D over the posture is absorbed into that offset, so C and E describe D against the "
            "posture moved by it; how much that changes them depends on the vehicle, and only a run with a shared "
            "sync pulse measures it (see its sync_effect)")
    elif sync.get("method") == "start":
        out.warnings.append("clocks were aligned by the start stamps alone (good to a second or two): C and E are "
                            "fitted to posture that may be shifted against D by that much")
    fits, warnings = fit_all(cols, valid, step=step)
    out.warnings.extend(warnings)
    if "D3" not in fits:
        raise StageError("D3 could not be fitted: " + "; ".join(warnings))
    lag = sync.get("physical_lag_s")
    if sync.get("method") == "pulse" and lag is not None and np.isfinite(lag):
        effect = sync_effect(cols, valid, t, lag_s=float(lag), step=step, reference=fits["D3"])
        if effect is not None:
            out.results["sync_effect"] = effect
            out.notes.append(
                f"D leads the posture by {-lag:.3f} s (measured with the pulse); aligned by cross-correlation "
                f"instead, this run's C would change by {effect['C_change']:+.1%} and E by {effect['E_change']:+.1%}")

    predicted = {name: MODELS[name].predict(cols, f.coefficients) for name, f in fits.items()}
    peaks = []
    ok_D = valid & np.isfinite(cols["D"])
    for i in largest_peaks(cols["D"], sfreq_hz=fs, n=params.n_peaks, min_separation_s=params.peak_separation_s,
                           valid=ok_D):
        row = {"time_s": float(t[i]), "D": float(cols["D"][i])}
        for name, series in predicted.items():
            row[name] = float(series[i])
            row[f"cerr_{name}"] = float(cerr(series[i], cols["D"][i]))
        peaks.append(row)

    position = aligned.get("position_m")
    events = exceedances("D", t, cols["D"], limit=params.limit_D, min_duration_s=params.min_duration_s,
                         valid=ok_D, position_m=position)
    derail = np.fmax(np.abs(cols.get("QP_lee", np.full(t.size, np.nan))),
                     np.abs(cols.get("QP_wind", np.full(t.size, np.nan))))
    if np.isfinite(derail[valid]).any():
        events += exceedances("derailment", t, derail, limit=params.limit_derailment,
                              min_duration_s=params.min_duration_s, valid=valid, position_m=position)
    unload = cols.get("unloading")
    if unload is not None:
        events += exceedances("unloading", t, unload, limit=params.limit_unloading,
                              min_duration_s=params.min_duration_s, valid=valid, position_m=position)

    def _max(x):
        x = np.abs(x[valid & np.isfinite(x)]) if x is not None else np.empty(0)
        return float(x.max()) if x.size else None

    out.results["fits"] = {name: f.to_dict() for name, f in fits.items()}
    out.results["peaks"] = peaks
    out.results["safety"] = {
        "D_max": _max(cols["D"]),
        "derailment_max": _max(derail),
        "unloading_max": _max(unload),
        "limits": {"D": params.limit_D, "derailment": params.limit_derailment, "unloading": params.limit_unloading},
        "exceedances": [e.to_dict() for e in sorted(events, key=lambda e: e.start_s)],
    }
    vehicle = run_vehicle(ctx)
    if vehicle is None:
        out.notes.append(NO_VEHICLE)
        out.results["analytic"] = None
    else:
        out.results["analytic"] = closed_form(vehicle).to_dict()
    out.results["quality"] = {"fit_decimation": step, "fit_note": DECIMATION_NOTE}
    write_table(ctx.store.path(NAME, PREDICTED),
                {TIME_COLUMN: t, "valid": valid, "D": cols["D"], **predicted},
                {"units": {TIME_COLUMN: "s", "valid": "bool", "D": "1", **{k: "1" for k in predicted}},
                 "provenance": {"stage": NAME, "stage_version": VERSION, "params": params.model_dump()}})
    return out


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=(f"filter/{FILTERED}", f"sync/{ALIGNED}"),
    writes=(f"{NAME}/{PREDICTED}",),
    func=run,
    description="OLS fits of D3/D2/D1 with HAC intervals, peaks and CerrD, exceedances, analytic coefficients",
)
