"""The pipeline: every stage, in the order it runs."""

from __future__ import annotations

from fieldtest.stages import filter as filter_stage
from fieldtest.stages import fit, ingest, predict, report, spectrum, sync
from fieldtest.stages.base import Stage

STAGES: tuple[Stage, ...] = (ingest.STAGE, sync.STAGE, filter_stage.STAGE, spectrum.STAGE, fit.STAGE, report.STAGE)
STAGE_NAMES = tuple(s.name for s in STAGES)

#: `fieldtest predict`: posture-only runs.
PREDICT_STAGES: tuple[Stage, ...] = (ingest.STAGE, predict.STAGE)


def stage(name: str) -> Stage:
    """The stage called ``name``."""
    return STAGES[STAGE_NAMES.index(name)]
