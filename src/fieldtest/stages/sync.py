"""Sync: align the posture clock to the wheelset clock, despike, resample to one grid, compute indices."""

from __future__ import annotations

import datetime as dt

import numpy as np

from fieldtest.core import indices
from fieldtest.core.clean import bridge_limit_s, hampel, resample, uniform_grid
from fieldtest.core.dsp import lowpass_valid
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.core.sync import (
    ClockMap,
    physical_lag,
    rising_edges,
    sync_by_pulse,
    sync_by_start,
    sync_by_xcorr,
)
from fieldtest.errors import StageError, SyncError
from fieldtest.io.store import read_table, write_table
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.params import SyncParams
from fieldtest.stages.vehicle import run_vehicle

NAME, VERSION = "sync", 3
ALIGNED = "aligned.parquet"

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


def despike(posture: dict[str, np.ndarray], units: dict[str, str], p: SyncParams) -> tuple[dict, dict[str, int]]:
    """Hampel-despike every angle and length signal; returns the cleaned signals and spike counts."""
    out, counts = dict(posture), {}
    for name, values in posture.items():
        unit = units.get(name)
        if unit not in ("deg", "m"):
            continue
        floor = p.despike_min_deg if unit == "deg" else p.despike_min_m
        cleaned, spikes = hampel(values, half_window=p.despike_half_window, n_sigma=p.despike_n_sigma,
                                 min_deviation=floor)
        out[name] = cleaned
        if spikes.any():
            counts[name] = int(spikes.sum())
    return out, counts


def align(wheelset: dict, w_meta: dict, posture: dict, p_meta: dict, *, leeward_side: str, params: SyncParams
          ) -> tuple[ClockMap, dict, dict, dict[str, int]]:
    """Find the clock map. Returns it, both sources in the leeward frame (posture despiked), and the spike counts."""
    t_w, t_p = wheelset[TIME_COLUMN], posture[TIME_COLUMN]
    lee_w = indices.leeward_frame({k: v for k, v in wheelset.items() if k != TIME_COLUMN}, leeward_side)
    lee_p = indices.leeward_frame({k: v for k, v in posture.items() if k != TIME_COLUMN}, leeward_side)
    lee_p, spikes = despike(lee_p, p_meta["units"], params)
    start_w, start_p = _start(w_meta), _start(p_meta)
    warnings = []
    if start_w and start_p:
        coarse = (start_p - start_w).total_seconds()
        if hint := zone_hint(coarse):
            warnings.append(hint)
    else:
        coarse = None
        warnings.append("a start stamp is missing: searching around a zero offset")
    fs = params.grid_rate_hz
    clock, errors = None, []
    if "sync_V" in lee_w and "sync_V" in lee_p:
        try:
            clock = sync_by_pulse(rising_edges(t_w, lee_w["sync_V"]), rising_edges(t_p, lee_p["sync_V"]),
                                  coarse_offset_s=coarse or 0.0, search_s=params.search_s, sfreq_hz=fs,
                                  max_drift_ppm=params.max_drift_ppm,
                                  falling_w=rising_edges(t_w, lee_w["sync_V"], falling=True),
                                  falling_p=rising_edges(t_p, lee_p["sync_V"], falling=True))
        except SyncError as exc:
            errors.append(f"pulse: {exc.message}")
    if clock is None:
        D, ok = indices.overturning(lee_w["P_lee_N"], lee_w["P_wind_N"], min_load_fraction=params.min_load_fraction)
        motion = {k: lee_p[k] for k in ("roll_deg", "lateral_m") if k in lee_p}
        try:
            clock = sync_by_xcorr(t_w[ok], D[ok], t_p, motion, coarse_offset_s=coarse or 0.0, search_s=params.search_s,
                                  sfreq_hz=fs, window_s=params.xcorr_window_s, max_drift_ppm=params.max_drift_ppm)
        except SyncError as exc:
            errors.append(f"xcorr: {exc.message}")
    if clock is None:
        try:
            clock = sync_by_start(coarse)
        except SyncError as exc:
            raise SyncError("; ".join([*errors, exc.message]), hint=zone_hint(coarse)) from exc
    clock.warnings = warnings + [f"sync fell back past {e}" for e in errors] + clock.warnings
    return clock, lee_w, lee_p, spikes


def run(ctx: RunContext, params: SyncParams) -> StageOutput:
    store = ctx.store
    if "wheelset" not in ctx.config.sources:
        raise StageError("this run has no wheelset source; only `fieldtest predict` can process posture-only runs")
    wheelset, w_meta = read_table(store.path("ingest", "wheelset.parquet"))
    posture, p_meta = read_table(store.path("ingest", "posture.parquet"))
    clock, lee_w, lee_p, spikes = align(wheelset, w_meta, posture, p_meta, leeward_side=ctx.config.leeward_side,
                                        params=params)
    out = StageOutput(warnings=list(clock.warnings))
    if spikes:
        out.warnings.append("posture: removed " + ", ".join(f"{n} spike(s) in {k}" for k, n in spikes.items()))

    fs = params.grid_rate_hz
    t_w = wheelset[TIME_COLUMN]
    t_pw = clock.to_wheelset(posture[TIME_COLUMN])
    start, end = max(t_w[0], t_pw[0]), min(t_w[-1], t_pw[-1])
    if end - start < 1.0:
        raise SyncError(f"the posture log ({t_pw[0]:.1f}–{t_pw[-1]:.1f} s on the wheelset clock) and the wheelset log "
                        f"({t_w[0]:.1f}–{t_w[-1]:.1f} s) do not overlap by at least 1 s after {clock.method} sync",
                        hint=zone_hint(clock.offset_s))
    grid = uniform_grid(start, end, sfreq_hz=fs)
    # gaps are bridged up to max_gap_samples of each source's own samples, whatever its rate
    w_grid, w_valid = resample(t_w, lee_w, grid, max_gap_s=bridge_limit_s(t_w, params.max_gap_samples))
    p_grid, p_valid = resample(t_pw, lee_p, grid, max_gap_s=bridge_limit_s(t_pw, params.max_gap_samples))
    valid = w_valid & p_valid
    cols = {**w_grid, **p_grid}

    D, ok = indices.overturning(cols["P_lee_N"], cols["P_wind_N"], min_load_fraction=params.min_load_fraction)
    undefined = int(np.count_nonzero(valid & ~ok))
    if undefined:
        out.warnings.append(f"P_L + P_W is below {params.min_load_fraction:.0%} of its median at {undefined} sample(s): "
                            "D is undefined there and those samples are invalid")
    valid &= ok
    static_load = float(np.nanmedian(cols["P_lee_N"][valid] + cols["P_wind_N"][valid])) if valid.any() else np.nan
    cols["D"] = D
    cols["D_static"] = indices.overturning_static(cols["P_lee_N"], cols["P_wind_N"], static_load=static_load) \
        if np.isfinite(static_load) and static_load > 0 else np.full(grid.size, np.nan)
    cols["unloading"] = indices.unloading(cols["P_lee_N"], cols["P_wind_N"])
    for side in ("lee", "wind"):
        if f"Q_{side}_N" in cols:
            cols[f"QP_{side}"] = indices.derailment(cols[f"Q_{side}_N"], cols[f"P_{side}_N"],
                                                    min_load=params.min_load_fraction * static_load / 2)
    defl = ("dz_sec_lee_m", "dz_sec_wind_m", "dz_pri_lee_m", "dz_pri_wind_m", "dy_sec_m", "dy_pri_m")
    if all(k in cols for k in defl):
        vehicle = run_vehicle(ctx)
        if vehicle is None:
            out.notes.append("deflections are logged but run.toml names no vehicle: the posture from deflections "
                             "is skipped")
        else:
            g = vehicle.geometry
            cols["roll_from_deflections_deg"], cols["lateral_from_deflections_m"] = indices.posture_from_deflections(
                *(cols[k] for k in defl), b_S_m=g.secondary_semi_spacing_m, b_P_m=g.primary_semi_spacing_m)

    if clock.method == "pulse" and valid.sum() > 10 * fs:
        d_f, v1 = lowpass_valid(D, valid, sfreq_hz=fs, cutoff_hz=2.0)
        r_f, v2 = lowpass_valid(cols["roll_deg"], valid, sfreq_hz=fs, cutoff_hz=2.0)
        both = v1 & v2
        clock.physical_lag_s = physical_lag(grid[both], d_f[both], r_f[both], sfreq_hz=fs)

    n_invalid = int(grid.size - valid.sum())
    if n_invalid:
        out.warnings.append(f"{n_invalid} of {grid.size} grid samples ({n_invalid / grid.size:.1%}) are invalid "
                            "(gaps, or outside a log) and are excluded from every later stage")
    units = {**w_meta["units"], **p_meta["units"]}
    col_units = {TIME_COLUMN: "s", "valid": "bool", **{k: _unit(k, units) for k in cols}}
    meta = {"units": col_units,
            "sync": clock.to_dict(), "sync_details": clock.details, "grid_rate_hz": fs,
            "leeward_side": ctx.config.leeward_side,
            "provenance": {"stage": NAME, "stage_version": VERSION, "params": params.model_dump()}}
    write_table(store.path(NAME, ALIGNED), {TIME_COLUMN: grid, "valid": valid, **cols}, meta)
    out.results["sync"] = clock.to_dict()
    out.results["quality"] = {"spikes_removed": spikes, "invalid_samples": n_invalid, "grid_samples": int(grid.size),
                              "sync_details": clock.details, "static_load_N": static_load}
    return out


def _unit(name: str, units: dict[str, str]) -> str:
    """Unit of an aligned column; leeward/windward names share the unit of their left/right source."""
    return INDEX_UNITS.get(name) or units.get(name) or units.get(name.replace("_lee", "_right").replace("_wind", "_left"), "")


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=("ingest/wheelset.parquet", "ingest/posture.parquet"),
    writes=(f"{NAME}/{ALIGNED}",),
    func=run,
    description="clock sync (pulse, xcorr or stamps), Hampel despike, uniform grid with gaps marked, indices",
)
