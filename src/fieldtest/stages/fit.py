"""Fit: D3, D2 and D1 with HAC and clock intervals, peaks and CerrD, safety events, analytic coefficients."""

from __future__ import annotations

import numpy as np

from fieldtest.core.analytic import closed_form
from fieldtest.core.blocks import block_rows, carry_blocks, spans
from fieldtest.core.models import MODELS
from fieldtest.core.peaks import PEAK_OVERLAP, PeakFinder, cerr
from fieldtest.core.regression import clock_sensitivity, fit_model_chunks
from fieldtest.core.safety import ExceedanceFinder
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.errors import SignalError, StageError
from fieldtest.io.blocks import TableReader, TableWriter
from fieldtest.io.store import read_json
from fieldtest.report.document import short_time
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.filter import FILTERED
from fieldtest.stages.fit_checks import plausibility_warnings
from fieldtest.stages.params import FitParams
from fieldtest.stages.sync import ALIGNED, CLOCK
from fieldtest.stages.vehicle import NO_VEHICLE, run_vehicle

NAME, VERSION = "fit", 5
PREDICTED = "predicted.parquet"

#: Why fieldtest decimates before fitting, stated where the number is made.
DECIMATION_NOTE = (
    "fitted on the 2 Hz low-passed series decimated to fit_rate_hz: the dropped samples carry no "
    "information above the cut-off, so the estimates are unchanged, and the HAC intervals account "
    "for the autocorrelation that remains"
)


#: The regressors measured on the posture clock: those the clock map moves.
MOVED = MODELS["D3"].regressors


def rate(column: str) -> str:
    """The name :func:`decimated` gives the time derivative of a posture column."""
    return f"d/dt {column}"


def fit_all(chunks, columns, *, clock: dict | None = None) -> tuple[dict, list[str]]:
    """Fit every model whose regressors are among ``columns``; returns fits by name and warnings.

    ``chunks()`` gives the decimated valid rows in consecutive chunks, once per pass. With
    ``clock`` (the sync stage's clock map), they carry the posture's rates
    (:func:`decimated`): each fit also gets its sensitivity to the clock offset, and the
    map's standard error joins its intervals (:meth:`~fieldtest.core.regression.Fit.with_clock`).
    """
    fits, warnings = {}, []
    for name, spec in MODELS.items():
        missing = [r for r in spec.regressors if r not in columns]
        if missing:
            warnings.append(f"{name} skipped: no {', '.join(missing)} in this run")
            continue

        def rows(spec=spec, also=()):
            for c in chunks():
                ok = np.isfinite(c["D"])
                for r in (*spec.regressors, *also):
                    ok &= np.isfinite(c[r])
                yield {r: c[r][ok] for r in (*spec.regressors, *also)}, c["D"][ok]

        try:
            fits[name] = fit_model_chunks(spec, rows)
        except SignalError as exc:
            warnings.append(f"{name} not fitted: {exc.message}")
            continue
        if clock is not None:
            rates = {r: rate(r) for r in MOVED}
            sensitivity = clock_sensitivity(spec, lambda spec=spec: rows(spec, tuple(rates.values())),
                                            fits[name].coefficients, rates)
            fits[name] = fits[name].with_clock(sensitivity, clock.get("offset_se_s"), clock.get("offset_se_dof"))
    return fits, warnings


def decimated(reader: TableReader, *, block: int, step: int, fs: float, lag_s: float | None = None,
              rates: bool = False):
    """The valid rows at every ``step``-th row of the filtered table, block by block, for :func:`fit_all`.

    With ``lag_s``, roll and lateral are moved by that lag (each block reads beyond itself what
    the move needs). With ``rates``, the rows also carry the time derivative of roll and
    lateral (:func:`rate`), taken at the full rate.
    """
    overlap = int(np.ceil(abs(lag_s) * fs)) + 2 if lag_s is not None else int(rates)
    wanted = [c for c in FITTED if c in reader.columns]
    # the decimated rows are read once and kept when they are no more than a block: each fit
    # passes over them five times
    keep = reader.n_rows // step <= block
    kept: list[dict[str, np.ndarray]] | None = None

    def chunks():
        nonlocal kept
        if not keep:
            return read()
        if kept is None:
            kept = list(read())
        return iter(kept)

    def read():
        for lo, a, b, hi in carry_blocks(reader.n_rows, block, overlap):
            cols = reader.read([TIME_COLUMN, "valid", *wanted], lo, hi)
            own = slice(a - lo, b - lo)
            take = cols["valid"][own].astype(bool) & ((np.arange(a, b) % step) == 0)
            out = {c: cols[c][own][take] for c in wanted}
            if lag_s is not None:
                out = {"D": out["D"], **{r: _shift(cols[TIME_COLUMN], cols[r], own, lag_s)[take] for r in MOVED}}
            if rates:
                out |= {rate(r): np.gradient(cols[r], cols[TIME_COLUMN])[own][take] for r in MOVED if r in cols}
            yield out

    return chunks


def sync_effect(shifted, reference) -> dict | None:
    """What cross-correlation sync would have done to D3 on a run on true time (a pulse, or exact stamps).

    Cross-correlation moves the posture so that it lines up with D, absorbing the measured
    lag of D behind the posture. ``shifted`` gives the decimated rows with roll and lateral
    moved by that lag (:func:`decimated`); D3 is refitted on them, and the relative change of
    C and E is returned.
    """
    fits, _ = fit_all(shifted, ("D", *MODELS["D3"].regressors))
    if "D3" not in fits:
        return None
    ref, new = reference.coefficients, fits["D3"].coefficients
    return {"C_per_deg_xcorr": new["C_per_deg"], "E_per_m_xcorr": new["E_per_m"],
            "r2": reference.r2, "r2_xcorr": fits["D3"].r2,
            "C_change": new["C_per_deg"] / ref["C_per_deg"] - 1.0, "E_change": new["E_per_m"] / ref["E_per_m"] - 1.0}


#: A clock that widens C's or E's interval this much (doubles it) decides them more than the data do.
CLOCK_DOMINATES = 1.0


def _on_what(sync: dict) -> str:
    return {"pulse": "with the pulse", "shared": "on the one clock of the acquisition system that logged both"}.get(
        sync.get("method"), "on the start stamps' common time")


def clock_note(fit, sync: dict) -> tuple[str, bool]:
    """What the clock offset's uncertainty does to D3's C and E, and whether that is a warning.

    It is one when the uncertainty is not measured (the intervals leave it out), or when it
    at least doubles C's or E's interval; otherwise it is a note.
    """
    moved = {k: 0.01 * fit.clock_sensitivity[k] / fit.coefficients[k] for k in ("C_per_deg", "E_per_m")}
    per_10ms = f"each 10 ms the clock is off moves C by {moved['C_per_deg']:+.1%} and E by {moved['E_per_m']:+.1%}"
    se = sync.get("offset_se_s")
    if sync.get("method") == "shared":
        return f"both logs are on one acquisition system's clock: the intervals hold no clock error; {per_10ms}", False
    if fit.se_clock is None or se is None:
        return (f"the clock offset's uncertainty is not measured (fewer than three correlation windows along the "
                f"record line up with D): the intervals leave it out; {per_10ms}"), True
    wider = fit.widening()
    text = (f"the clock offset's standard error ({short_time(se)}) is in the intervals: it widens C's by "
            f"{wider['C_per_deg']:.1%} and E's by {wider['E_per_m']:.1%}; {per_10ms}")
    if max(wider["C_per_deg"], wider["E_per_m"]) < CLOCK_DOMINATES:
        return text, False
    return text + ("; the clock decides these coefficients more than the data do (a shared sync pulse on the "
                   "calibration runs fixes it to a fraction of a millisecond)"), True


def _shift(t: np.ndarray, x: np.ndarray, rows: slice, lag_s: float) -> np.ndarray:
    """``x`` at ``t − lag`` for the rows ``rows`` of a block read with an overlap (NaN outside the record)."""
    # D(t) follows the posture at t − lag: that is the posture cross-correlation lines up with D(t)
    return np.interp(t[rows] - lag_s, t, x, left=np.nan, right=np.nan)


#: The columns the fits need, gathered at the decimated rows.
FITTED = ("D", *dict.fromkeys(r for spec in MODELS.values() for r in spec.regressors))


class _Pass:
    """What one pass over the filtered table collects: the peaks, the exceedances and the maxima."""

    def __init__(self, p: FitParams, *, fs: float, keep: int) -> None:
        self.peaks = PeakFinder(sfreq_hz=fs, n=p.n_peaks, min_separation_s=p.peak_separation_s, keep=keep)
        self.events = {"D": ExceedanceFinder("D", limit=p.limit_D, min_duration_s=p.min_duration_s),
                       "derailment": ExceedanceFinder("derailment", limit=p.limit_derailment,
                                                      min_duration_s=p.min_duration_s),
                       "unloading": ExceedanceFinder("unloading", limit=p.limit_unloading,
                                                     min_duration_s=p.min_duration_s)}
        self.maxima: dict[str, float | None] = {"D": None, "derailment": None, "unloading": None}
        self.has_derail = False

    def add(self, lo: int, a: int, b: int, cols: dict[str, np.ndarray], position: np.ndarray | None) -> None:
        own = slice(a - lo, b - lo)
        t, valid, D = cols[TIME_COLUMN][own], cols["valid"][own].astype(bool), cols["D"][own]
        ok_D = valid & np.isfinite(D)
        self.peaks.add(cols["D"], start=lo, valid=cols["valid"].astype(bool) & np.isfinite(cols["D"]), own=(a, b))
        pos = position[own] if position is not None else None
        self.events["D"].add(t, D, start=a, valid=ok_D, position_m=pos)
        nan = np.full(t.size, np.nan)
        derail = np.fmax(np.abs(cols["QP_lee"][own] if "QP_lee" in cols else nan),
                         np.abs(cols["QP_wind"][own] if "QP_wind" in cols else nan))
        self.has_derail |= bool(np.isfinite(derail[valid]).any())
        self.events["derailment"].add(t, derail, start=a, valid=valid, position_m=pos)
        unload = cols["unloading"][own] if "unloading" in cols else None
        if unload is not None:
            self.events["unloading"].add(t, unload, start=a, valid=valid, position_m=pos)
        for key, x in (("D", D), ("derailment", derail), ("unloading", unload)):
            if x is None:
                continue
            x = np.abs(x[valid & np.isfinite(x)])
            if x.size:
                self.maxima[key] = max(self.maxima[key] or 0.0, float(x.max()))


def _collect(reader: TableReader, position: TableReader | None, params: FitParams, *, fs: float, block: int,
             keep: int) -> _Pass:
    """One pass over the filtered table, block by block, reading beyond each block what its edges need."""
    collected = _Pass(params, fs=fs, keep=keep)
    for lo, a, b, hi in carry_blocks(reader.n_rows, block, PEAK_OVERLAP):
        cols = reader.read(reader.columns, lo, hi)
        pos = position.read(["position_m"], lo, hi)["position_m"] if position is not None else None
        collected.add(lo, a, b, cols, pos)
    return collected


def run(ctx: RunContext, params: FitParams) -> StageOutput:
    reader = TableReader(ctx.store.path("filter", FILTERED))
    aligned = TableReader(ctx.store.path("sync", ALIGNED))
    fs = reader.meta["grid_rate_hz"]
    block = block_rows(ctx.memory_mb, len(reader.columns) + 4)
    step = max(1, int(round(fs / params.fit_rate_hz)))
    out = StageOutput()
    sync = read_json(ctx.store.path("sync", CLOCK))
    if sync.get("method") == "xcorr":
        out.warnings.append(
            f"clocks were aligned by cross-correlation (offset {sync.get('offset_s', float('nan')):.3f} s), not by a "
            "pulse: any lead of D over the posture is absorbed into that offset, so C and E describe D against the "
            "posture moved by it; how much that changes them depends on the vehicle, and only a run on true time (a "
            "shared sync pulse, or start stamps on a common GPS or PTP time) measures it (see its sync_effect)")
    lag = sync.get("physical_lag_s")
    lag = float(lag) if lag is not None and np.isfinite(lag) else None  # measured only on true time
    position = aligned if "position_m" in aligned.columns else None
    keep = 200 * params.n_peaks
    while True:
        collected = _collect(reader, position, params, fs=fs, block=block, keep=keep)
        peak_rows = collected.peaks.indices()
        if peak_rows is not None:
            break
        keep *= 8  # so many maxima near the largest ones that the separation rule needs more of them
    fits, warnings = fit_all(decimated(reader, block=block, step=step, fs=fs, rates=True), reader.columns, clock=sync)
    out.warnings.extend(warnings)
    if "D3" not in fits:
        raise StageError("D3 could not be fitted: " + "; ".join(warnings))
    text, warn = clock_note(fits["D3"], sync)
    (out.warnings if warn else out.notes).append(text)
    if lag is not None:
        effect = sync_effect(decimated(reader, block=block, step=step, fs=fs, lag_s=lag), fits["D3"])
        if effect is not None:
            out.results["sync_effect"] = {"lag_s": lag, **effect}
            out.notes.append(
                f"D leads the posture by {-lag:.3f} s (measured {_on_what(sync)}); aligned by cross-correlation "
                f"instead, this run's C would change by {effect['C_change']:+.1%} and E by {effect['E_change']:+.1%}")

    peaks = []
    for i in peak_rows:
        row_cols = reader.read(reader.columns, int(i), int(i) + 1)
        row = {"time_s": float(row_cols[TIME_COLUMN][0]), "D": float(row_cols["D"][0])}
        for name, f in fits.items():
            value = float(MODELS[name].predict(row_cols, f.coefficients)[0])
            row[name] = value
            row[f"cerr_{name}"] = float(cerr(value, row["D"]))
        peaks.append(row)
    events = collected.events["D"].events()
    if collected.has_derail:
        events += collected.events["derailment"].events()
    if "unloading" in reader.columns:
        events += collected.events["unloading"].events()

    out.results["fits"] = {name: f.to_dict() for name, f in fits.items()}
    out.results["peaks"] = peaks
    out.results["safety"] = {
        "D_max": collected.maxima["D"],
        "derailment_max": collected.maxima["derailment"],
        "unloading_max": collected.maxima["unloading"],
        "limits": {"D": params.limit_D, "derailment": params.limit_derailment, "unloading": params.limit_unloading},
        "exceedances": [e.to_dict() for e in sorted(events, key=lambda e: e.start_s)],
    }
    vehicle = run_vehicle(ctx)
    if vehicle is None:
        out.notes.append(NO_VEHICLE)
        out.results["analytic"] = None
    else:
        out.results["analytic"] = closed_form(vehicle).to_dict()
    out.warnings.extend(plausibility_warnings(out.results["fits"]["D3"], peaks, out.results["analytic"],
                                              ctx.config.leeward_side))
    out.results["quality"] = {"fit_decimation": step, "fit_note": DECIMATION_NOTE}
    meta = {"units": {TIME_COLUMN: "s", "valid": "bool", "D": "1", **{k: "1" for k in fits}},
            "provenance": {"stage": NAME, "stage_version": VERSION, "params": params.model_dump()}}
    with TableWriter(ctx.store.path(NAME, PREDICTED), meta) as writer:
        for a, b in spans(reader.n_rows, block):
            cols = reader.read(reader.columns, a, b)
            writer.write({TIME_COLUMN: cols[TIME_COLUMN], "valid": cols["valid"], "D": cols["D"],
                          **{name: MODELS[name].predict(cols, f.coefficients) for name, f in fits.items()}})
    return out


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=(f"filter/{FILTERED}", f"sync/{ALIGNED}", f"sync/{CLOCK}"),
    writes=(f"{NAME}/{PREDICTED}",),
    func=run,
    description="OLS fits of D3/D2/D1 with HAC and clock intervals, peaks and CerrD, exceedances, analytic "
                "coefficients",
)
