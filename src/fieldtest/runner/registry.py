"""The pipeline: every stage, in the order it runs."""

from __future__ import annotations

from fieldtest.stages import filter as filter_stage
from fieldtest.stages import fit, ingest, spectrum, sync
from fieldtest.stages.base import Stage

STAGES: tuple[Stage, ...] = (ingest.STAGE, sync.STAGE, filter_stage.STAGE, spectrum.STAGE, fit.STAGE)
STAGE_NAMES = tuple(s.name for s in STAGES)


def stage(name: str) -> Stage:
    """The stage called ``name``."""
    return STAGES[STAGE_NAMES.index(name)]
