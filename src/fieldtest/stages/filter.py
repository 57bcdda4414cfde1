"""Filter: zero-phase Butterworth low-passes, each valid stretch on its own."""

from __future__ import annotations

import numpy as np

from fieldtest.core.dsp import lowpass_valid
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.io.store import read_table, read_table_meta, write_table
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.params import FilterParams
from fieldtest.stages.sync import ALIGNED

NAME, VERSION = "filter", 2
FILTERED = "filtered.parquet"

#: Columns low-passed at ``cutoff_hz`` (D, indices, posture) and at ``accel_cutoff_hz``: the
#: ones that fits, safety events and reports use. Forces stay in sync/aligned.parquet.
SLOW = ("D", "D_static", "unloading", "QP_lee", "QP_wind", "roll_deg", "lateral_m",
        "roll_from_deflections_deg", "lateral_from_deflections_m")
ACCEL = ("ay_bogie_mps2", "ay_wheelset_mps2")


def run(ctx: RunContext, params: FilterParams) -> StageOutput:
    path = ctx.store.path("sync", ALIGNED)
    meta = read_table_meta(path)
    wanted = [c for c in (*SLOW, *ACCEL) if c in meta["units"]]
    aligned, _ = read_table(path, [TIME_COLUMN, "valid", *wanted])  # only what is filtered
    fs = meta["grid_rate_hz"]
    valid = aligned["valid"].astype(bool)
    out_cols: dict[str, np.ndarray] = {}
    keep = valid.copy()
    cutoffs = {}
    for names, cutoff in ((SLOW, params.cutoff_hz), (ACCEL, params.accel_cutoff_hz)):
        for name in names:
            if name not in aligned:
                continue
            col_valid = valid & np.isfinite(aligned[name])
            y, ok = lowpass_valid(aligned[name], col_valid, sfreq_hz=fs, cutoff_hz=cutoff, order=params.order,
                                  edge_s=params.edge_s)
            out_cols[name] = y
            cutoffs[name] = cutoff
            if name in ("D", "roll_deg", "lateral_m"):
                keep &= ok  # the samples every fit needs
    lost = int(valid.sum() - keep.sum())
    warnings = []
    if lost:
        warnings.append(f"filter: {lost} sample(s) at the edges of valid stretches ({params.edge_s:g} s each side) "
                        "are trimmed")
    units = {k: meta["units"].get(k, "") for k in out_cols}
    write_table(ctx.store.path(NAME, FILTERED), {TIME_COLUMN: aligned[TIME_COLUMN], "valid": keep, **out_cols},
                {"units": {TIME_COLUMN: "s", "valid": "bool", **units}, "grid_rate_hz": fs, "cutoff_hz": cutoffs,
                 "provenance": {"stage": NAME, "stage_version": VERSION, "params": params.model_dump()}})
    return StageOutput(warnings=warnings, results={"quality": {"valid_after_filter": int(keep.sum())}})


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=(f"sync/{ALIGNED}",),
    writes=(f"{NAME}/{FILTERED}",),
    func=run,
    description="zero-phase Butterworth low-pass: 2 Hz for D, indices and posture, 1 Hz for accelerations",
)
