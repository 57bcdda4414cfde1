"""Filter: zero-phase Butterworth low-passes, each valid stretch on its own."""

from __future__ import annotations

from fieldtest.core.blocks import block_rows
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.io.blocks import TableReader, TableWriter
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.blocked import lowpassed_blocks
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
    reader = TableReader(ctx.store.path("sync", ALIGNED))
    meta = reader.meta
    fs = meta["grid_rate_hz"]
    cutoffs = {name: cutoff for names, cutoff in ((SLOW, params.cutoff_hz), (ACCEL, params.accel_cutoff_hz))
               for name in names if name in meta["units"]}
    block = block_rows(ctx.memory_mb, len(cutoffs) + 2)
    lost = 0
    units = {k: meta["units"].get(k, "") for k in cutoffs}
    out_meta = {"units": {TIME_COLUMN: "s", "valid": "bool", **units}, "grid_rate_hz": fs, "cutoff_hz": cutoffs,
                "provenance": {"stage": NAME, "stage_version": VERSION, "params": params.model_dump()}}
    kept = 0
    with TableWriter(ctx.store.path(NAME, FILTERED), out_meta) as writer:
        for _, _, filtered, ok, plain in lowpassed_blocks(reader, cutoffs, block=block, sfreq_hz=fs,
                                                          order=params.order, edge_s=params.edge_s,
                                                          threads=ctx.threads):
            valid = plain["valid"].astype(bool)
            keep = valid.copy()
            for name in ("D", "roll_deg", "lateral_m"):
                if name in ok:
                    keep &= ok[name]  # the samples every fit needs
            lost += int(valid.sum() - keep.sum())
            kept += int(keep.sum())
            writer.write({TIME_COLUMN: plain[TIME_COLUMN], "valid": keep, **filtered})
    warnings = []
    if lost:
        warnings.append(f"filter: {lost} sample(s) at the edges of valid stretches ({params.edge_s:g} s each side) "
                        "are trimmed")
    return StageOutput(warnings=warnings, results={"quality": {"valid_after_filter": kept}})


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=(f"sync/{ALIGNED}",),
    writes=(f"{NAME}/{FILTERED}",),
    func=run,
    description="zero-phase Butterworth low-pass: 2 Hz for D, indices and posture, 1 Hz for accelerations",
)
