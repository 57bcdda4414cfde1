"""The pipeline: every stage, in the order it runs.

The stage modules import scipy; polars, pint and matplotlib are imported where they are
first used (ingest's readers and unit conversions, the report). The stage modules are
imported when ``STAGES`` or ``PREDICT_STAGES`` is first used, not with this module, so a
process that only hands its runs to a pool of workers (``--jobs N``) never pays for those
imports: its workers do, once each.

In fieldtest's own processes (the command, its pool workers: :func:`freeze_after_load`),
the objects the stage imports made are then frozen (:func:`gc.freeze`): scipy's and
fieldtest's modules, classes, functions and tables, which live as long as the process
anyway (what polars, pint and matplotlib make later is not frozen). The garbage
collector's full collections no longer go through them: the four of the one-hour run took
0.41-0.65 s, and 0.12-0.23 s with the freeze. A notebook's session is never frozen.
"""

from __future__ import annotations

import gc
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


_freeze = False


def freeze_after_load() -> None:
    """In a process of fieldtest's own: freeze what the stage imports made once they are loaded (now, if they are)."""
    global _freeze
    _freeze = True
    if "STAGES" in globals() or "PREDICT_STAGES" in globals():
        gc.freeze()


def __getattr__(name: str):
    """``STAGES`` and ``PREDICT_STAGES``, imported on first use (PEP 562)."""
    names = {"STAGES": STAGE_NAMES, "PREDICT_STAGES": PREDICT_STAGE_NAMES}.get(name)
    if names is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = globals()[name] = _load(names)
    if _freeze:
        gc.freeze()
    return value

