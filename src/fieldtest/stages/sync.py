"""Sync: align the posture clock to the wheelset clock, despike, resample to one grid, compute indices."""

from __future__ import annotations

import datetime as dt
from collections import Counter
from pathlib import Path

import numpy as np

from fieldtest.core import indices
from fieldtest.core.blocks import block_rows, median, spans
from fieldtest.core.clean import grid_span
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.core.sync import ClockMap, on_true_time, rising_edges, sync_by_pulse, sync_by_start, sync_shared
from fieldtest.core.xcorr import lag_from, lag_products, sync_by_xcorr
from fieldtest.errors import StageError, SyncError
from fieldtest.io.blocks import TableReader, TableWriter
from fieldtest.io.store import write_json
from fieldtest.io.tables import HELD
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.blocked import Resampler, Source, despike, lowpassed_blocks
from fieldtest.stages.params import SyncParams
from fieldtest.stages.vehicle import run_vehicle

NAME, VERSION = "sync", 6
ALIGNED = "aligned.parquet"
#: The clock map, with the physical lag measured on the aligned table (fit reads it).
CLOCK = "clock.json"

#: Index columns computed on the grid, and their units.
INDEX_UNITS = {"D": "1", "D_static": "1", "unloading": "1", "QP_lee": "1", "QP_wind": "1",
               "roll_from_deflections_deg": "deg", "lateral_from_deflections_m": "m"}


def _start(meta: dict) -> dt.datetime | None:
    """The source's start stamp as an aware datetime (ingest writes UTC)."""
    if not meta.get("start"):
        return None
    stamp = dt.datetime.fromisoformat(meta["start"])
    return stamp if stamp.tzinfo else stamp.replace(tzinfo=dt.UTC)


def zone_hint(offset_s: float | None) -> str | None:
    """A sentence when two start stamps differ by about a whole number of hours (a zone mix-up), else None."""
    if offset_s is None or abs(offset_s) < 1800:
        return None
    hours = round(offset_s / 3600)
    if abs(offset_s - 3600 * hours) > 120:
        return None
    return (f"the start stamps differ by {offset_s / 3600:+.2f} h, close to {hours:+d} h: is one of them in "
            "local time? Set 'timezone' in run.toml (for the run, or for one source)")


def _edges(src: Source, *, falling: bool = False) -> np.ndarray:
    """The pulse edges of a source's ``sync_V``, found block by block as in the whole record."""
    lo, hi = src.value_range("sync_V")
    if not hi - lo > 0:
        return np.empty(0)
    threshold, step = (lo + hi) / 2, src.median_step
    found = [rising_edges(c[TIME_COLUMN], c["sync_V"], threshold=threshold, falling=falling, median_step=step)
             for _, c in src.blocks([TIME_COLUMN, "sync_V"])]
    return np.concatenate(found)


def find_clock(w: Source, w_meta: dict, p: Source, p_meta: dict, *, leeward_side: str, params: SyncParams,
               one_file: str | None = None) -> ClockMap:
    """The map from the posture clock to the wheelset clock: by the pulse, else cross-correlation, else stamps.

    ``one_file`` names the file both sources read with the same time column: one acquisition
    system, one clock, which ``auto`` takes as it is. The pulse is found block by block.
    Cross-correlation reads the loads, roll and lateral of the whole record (about 50 MB per
    hour of 260 Hz logs).
    """
    start_w, start_p = _start(w_meta), _start(p_meta)
    if params.method == "shared" or (params.method == "auto" and one_file):
        clock = sync_shared((start_p - start_w).total_seconds() if start_w and start_p else None)
        clock.details = {"file": one_file} if one_file else {}
        if params.method == "shared" and bool(start_w) != bool(start_p):
            clock.warnings.append("sync.method = 'shared', but only one source has a start stamp: both logs are "
                                  "taken to start together")
        return clock
    warnings = []
    if start_w and start_p:
        coarse = (start_p - start_w).total_seconds()
        if hint := zone_hint(coarse):
            warnings.append(hint)
    else:
        coarse = None
        warnings.append("a start stamp is missing: searching around a zero offset, as if both logs had started "
                        "together (set start in run.toml for the source without one)")
    fs = params.grid_rate_hz
    clock, errors = None, []
    tried = {"auto": ("pulse", "xcorr", "start")}.get(params.method, (params.method,))
    unpulsed = [name for name, source in (("wheelset", w), ("posture", p)) if "sync_V" not in source.reader.columns]
    if "pulse" in tried and unpulsed:
        if params.method == "pulse":  # auto goes on in silence: most runs have no pulse
            errors.append(f"pulse: no sync channel (sync_V) in the {' and the '.join(unpulsed)} log")
    elif "pulse" in tried:
        try:
            clock = sync_by_pulse(_edges(w), _edges(p), coarse_offset_s=coarse or 0.0, search_s=params.search_s,
                                  sfreq_hz=fs, max_drift_ppm=params.max_drift_ppm,
                                  falling_w=_edges(w, falling=True), falling_p=_edges(p, falling=True))
        except SyncError as exc:
            errors.append(f"pulse: {exc.message}")
    if clock is None and "xcorr" in tried:
        loads = [c for c in w.reader.columns if c.startswith("P_")]
        wheelset = w.read([TIME_COLUMN, *loads], 0, w.n)
        lee_w = indices.leeward_frame({k: v for k, v in wheelset.items() if k != TIME_COLUMN}, leeward_side)
        motion_cols = [c for c in ("roll_deg", "lateral_m") if c in p.reader.columns]
        posture = p.read([TIME_COLUMN, *motion_cols], 0, p.n)
        lee_p, _ = despike(indices.leeward_frame({k: posture[k] for k in motion_cols}, leeward_side),
                           p_meta["units"], params)
        D, ok = indices.overturning(lee_w["P_lee_N"], lee_w["P_wind_N"], min_load_fraction=params.min_load_fraction)
        t_w = wheelset[TIME_COLUMN]
        try:
            clock = sync_by_xcorr(t_w[ok], D[ok], posture[TIME_COLUMN], lee_p, coarse_offset_s=coarse or 0.0,
                                  search_s=params.search_s, sfreq_hz=fs, window_s=params.xcorr_window_s,
                                  max_drift_ppm=params.max_drift_ppm)
        except SyncError as exc:
            errors.append(f"xcorr: {exc.message}")
    if clock is None and "start" in tried:
        try:
            clock = sync_by_start(coarse, se_s=params.start_se_s)
        except SyncError as exc:
            errors.append(exc.message)
    if clock is None:
        hint = zone_hint(coarse) or (f"sync.method = '{params.method}' tries only that method; 'auto' tries the "
                                     "pulse, cross-correlation and the start stamps in turn"
                                     if params.method != "auto" else None)
        raise SyncError("; ".join(errors), hint=hint)
    clock.warnings = warnings + [f"sync fell back past {e}" for e in errors] + clock.warnings
    return clock


class _Grid:
    """The resampled grid between the two passes: held while it fits the hand-off's budget
    (:data:`~fieldtest.io.tables.HELD`, 256 MB: an hour's grid), else spilled to a temporary table."""

    def __init__(self, path) -> None:
        self.path = path
        self.blocks: list[dict[str, np.ndarray]] = []
        self._bytes = 0
        self._writer = self._reader = None

    def add(self, cols: dict[str, np.ndarray]) -> None:
        if self._writer is not None:
            self._writer.write(cols)
            return
        self.blocks.append(cols)
        self._bytes += sum(a.nbytes for a in cols.values())
        if self._bytes > HELD.budget_bytes:  # too long to hold: the blocks so far go to the table, and the rest
            self._writer = TableWriter(self.path, {}, hashed=False).__enter__()
            while self.blocks:  # each block let go as it is written: the peak stays that of the held grid
                self._writer.write(self.blocks.pop(0))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.__exit__(None, None, None)
            self._reader = TableReader(self.path)

    def read(self, columns: list[str] | None, spans_: list[tuple[int, int]]):
        if self._reader is None:
            yield from ({c: b[c] for c in (columns or b)} for b in self.blocks)
            return
        for a, b in spans_:
            yield self._reader.read(columns or self._reader.columns, a, b)

    def remove(self) -> None:
        self.blocks.clear()
        if self._writer is not None:
            self.path.unlink(missing_ok=True)


def run(ctx: RunContext, params: SyncParams) -> StageOutput:
    store = ctx.store
    if "wheelset" not in ctx.config.sources:
        raise StageError("this run has no wheelset source; only `fieldtest predict` can process posture-only runs")
    w_reader = TableReader(store.path("ingest", "wheelset.parquet"))
    p_reader = TableReader(store.path("ingest", "posture.parquet"))
    w_meta, p_meta = w_reader.meta, p_reader.meta
    block = block_rows(ctx.memory_mb, len(w_reader.columns) + len(p_reader.columns) + len(INDEX_UNITS) + 2)
    lee = ctx.config.leeward_side
    w_src = Source(w_reader, block=block)
    w_spec, p_spec = ctx.config.sources["wheelset"], ctx.config.sources["posture"]
    same = Path(w_spec.file) == Path(p_spec.file) and w_spec.time == p_spec.time
    one_file = w_spec.file if same else None
    clock = find_clock(w_src, w_meta, Source(p_reader, block=block), p_meta, leeward_side=lee, params=params,
                       one_file=one_file)
    out = StageOutput(warnings=list(clock.warnings))

    fs = params.grid_rate_hz
    p_src = Source(p_reader, block=block, to_wheelset=clock.to_wheelset)
    start, end = max(w_src.first_s, p_src.first_s), min(w_src.last_s, p_src.last_s)
    if end - start < 1.0:
        raise SyncError(f"the posture log ({p_src.first_s:.1f}–{p_src.last_s:.1f} s on the wheelset clock) and the "
                        f"wheelset log ({w_src.first_s:.1f}–{w_src.last_s:.1f} s) do not overlap by at least 1 s "
                        f"after {clock.method} sync", hint=zone_hint(clock.offset_s))
    first, n_grid = grid_span(start, end, sfreq_hz=fs)
    blocks = spans(n_grid, block)
    # gaps are bridged up to max_gap_samples of each source's own samples, whatever its rate
    w_res = Resampler(w_src, w_meta["units"], leeward_side=lee, params=params, despiked=False)
    p_res = Resampler(p_src, p_meta["units"], leeward_side=lee, params=params, despiked=True)
    # named as a temporary file, so a run killed mid-sync leaves nothing the store takes for an artefact
    grid = _Grid(store.path(NAME, ".grid.parquet.tmp.parquet"))
    try:
        for a, b in blocks:
            g = np.arange(first + a, first + b) / fs
            w_grid, w_valid = w_res.onto(g)
            p_grid, p_valid = p_res.onto(g)
            grid.add({TIME_COLUMN: g, "valid": w_valid & p_valid, **w_grid, **p_grid})
        grid.close()
        HELD.forget(store.root / "ingest")  # read for the last time: the memory goes to the aligned table
        spikes = dict(p_res.spikes)
        if spikes:
            out.warnings.append("posture: removed " + ", ".join(f"{n} spike(s) in {k}" for k, n in spikes.items()))
        # the medians of the total load, over the whole record
        ref = median(lambda: (c["P_lee_N"] + c["P_wind_N"] for c in grid.read(["P_lee_N", "P_wind_N"], blocks)))

        def defined_loads():
            for c in grid.read(["valid", "P_lee_N", "P_wind_N"], blocks):
                total = c["P_lee_N"] + c["P_wind_N"]
                _, ok = indices.overturning(c["P_lee_N"], c["P_wind_N"], min_load_fraction=params.min_load_fraction,
                                            reference_load=ref)
                yield np.where(c["valid"].astype(bool) & ok, total, np.nan)

        static_load = median(defined_loads)
        names = indices.leeward_frame({c: np.empty(0) for c in (*w_res.columns, *p_res.columns)}, lee)
        vehicle = run_vehicle(ctx) if all(k in names for k in DEFLECTIONS) else None
        if vehicle is None and all(k in names for k in DEFLECTIONS):
            out.notes.append("deflections are logged but run.toml names no vehicle: the posture from deflections "
                             "is skipped")
        units = {**w_meta["units"], **p_meta["units"]}
        meta = {"sync_method": clock.method, "grid_rate_hz": fs, "leeward_side": lee,
                "provenance": {"stage": NAME, "stage_version": VERSION, "params": params.model_dump()}}
        counts = Counter()
        with TableWriter(store.path(NAME, ALIGNED), meta) as writer:
            for cols in grid.read(None, blocks):
                cols = dict(cols)
                cols["valid"] = cols["valid"].astype(bool)
                _indices(cols, ref=ref, static_load=static_load, vehicle=vehicle, params=params, counts=counts)
                writer.write(cols)
            writer.meta["units"] = {TIME_COLUMN: "s", "valid": "bool",
                                    **{k: _unit(k, units) for k in cols if k not in (TIME_COLUMN, "valid")}}
    finally:
        grid.remove()
    if counts["undefined"]:
        out.warnings.append(f"P_L + P_W is below {params.min_load_fraction:.0%} of its median at {counts['undefined']} "
                            "sample(s): D is undefined there and those samples are invalid")
    if on_true_time(clock.method, clock.offset_se_s) and counts["valid"] > 10 * fs:
        clock.physical_lag_s = _physical_lag(TableReader(store.path(NAME, ALIGNED)), block=block, sfreq_hz=fs,
                                             threads=ctx.threads)
    write_json(store.path(NAME, CLOCK), {**clock.to_dict(), "details": clock.details})

    n_invalid = n_grid - counts["valid"]
    if n_invalid:
        out.warnings.append(f"{n_invalid} of {n_grid} grid samples ({n_invalid / n_grid:.1%}) are invalid "
                            "(gaps, or outside a log) and are excluded from every later stage")
    out.results["sync"] = clock.to_dict()
    out.results["quality"] = {"spikes_removed": spikes, "invalid_samples": n_invalid, "grid_samples": n_grid,
                              "sync_details": clock.details, "static_load_N": static_load}
    return out


#: Suspension deflections in the leeward frame, from which the posture is also computed.
DEFLECTIONS = ("dz_sec_lee_m", "dz_sec_wind_m", "dz_pri_lee_m", "dz_pri_wind_m", "dy_sec_m", "dy_pri_m")


def _indices(cols: dict[str, np.ndarray], *, ref: float, static_load: float, vehicle, params: SyncParams,
             counts: Counter) -> None:
    """The safety indices of one grid block, in place; ``valid`` loses the samples where D is undefined."""
    D, ok = indices.overturning(cols["P_lee_N"], cols["P_wind_N"], min_load_fraction=params.min_load_fraction,
                                reference_load=ref)
    valid = cols["valid"]
    counts["undefined"] += int(np.count_nonzero(valid & ~ok))
    valid &= ok
    counts["valid"] += int(np.count_nonzero(valid))
    n = valid.size
    cols["D"] = D
    cols["D_static"] = indices.overturning_static(cols["P_lee_N"], cols["P_wind_N"], static_load=static_load) \
        if np.isfinite(static_load) and static_load > 0 else np.full(n, np.nan)
    cols["unloading"] = indices.unloading(cols["P_lee_N"], cols["P_wind_N"])
    for side in ("lee", "wind"):
        if f"Q_{side}_N" in cols:
            cols[f"QP_{side}"] = indices.derailment(cols[f"Q_{side}_N"], cols[f"P_{side}_N"],
                                                    min_load=params.min_load_fraction * static_load / 2)
    if vehicle is not None and all(k in cols for k in DEFLECTIONS):
        g = vehicle.geometry
        cols["roll_from_deflections_deg"], cols["lateral_from_deflections_m"] = indices.posture_from_deflections(
            *(cols[k] for k in DEFLECTIONS), b_S_m=g.secondary_semi_spacing_m, b_P_m=g.primary_semi_spacing_m)


def _physical_lag(aligned: TableReader, *, block: int, sfreq_hz: float, threads: int = 1) -> float:
    """The lag of D behind roll, both low-passed at 2 Hz, over the samples where both are valid."""
    products = lag_products(sfreq_hz=sfreq_hz)
    for _, _, filtered, ok, _ in lowpassed_blocks(aligned, {"D": 2.0, "roll_deg": 2.0}, block=block,
                                                  sfreq_hz=sfreq_hz, threads=threads):
        both = ok["D"] & ok["roll_deg"]
        products.add(filtered["D"][both], filtered["roll_deg"][both])
    return lag_from(products, sfreq_hz=sfreq_hz)


def _unit(name: str, units: dict[str, str]) -> str:
    """Unit of an aligned column; leeward/windward names share the unit of their left/right source."""
    return INDEX_UNITS.get(name) or units.get(name) or units.get(name.replace("_lee", "_right").replace("_wind", "_left"), "")


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=("ingest/wheelset.parquet", "ingest/posture.parquet"),
    writes=(f"{NAME}/{ALIGNED}", f"{NAME}/{CLOCK}"),
    func=run,
    description="clock sync (one clock, pulse, xcorr or stamps), Hampel despike, uniform grid with gaps marked, "
                "indices",
)
