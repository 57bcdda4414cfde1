"""The pipeline: every stage, in the order it runs.

The stage modules import scipy, matplotlib, polars and pint. They are imported when
``STAGES`` or ``PREDICT_STAGES`` is first used, not with this module, so a process that
only hands its runs to a pool of workers (``--jobs N``) never pays for those imports:
its workers do, once each.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fieldtest.stages.base import Stage

STAGE_NAMES: tuple[str, ...] = ("ingest", "sync", "filter", "spectrum", "fit", "report")

#: `fieldtest predict`: posture-only runs.
PREDICT_STAGE_NAMES: tuple[str, ...] = ("ingest", "predict")

STAGES: tuple[Stage, ...]
PREDICT_STAGES: tuple[Stage, ...]


def _load(names: tuple[str, ...]) -> tuple[Stage, ...]:
    stages = tuple(importlib.import_module(f"fieldtest.stages.{name}").STAGE for name in names)
    for name, stage in zip(names, stages, strict=True):
        if stage.name != name:
            raise RuntimeError(f"fieldtest.stages.{name} declares the stage {stage.name!r}")
    return stages


def __getattr__(name: str):
    """``STAGES`` and ``PREDICT_STAGES``, imported on first use (PEP 562)."""
    names = {"STAGES": STAGE_NAMES, "PREDICT_STAGES": PREDICT_STAGE_NAMES}.get(name)
    if names is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = globals()[name] = _load(names)
    return value

