"""What a stage is, and what it is given to run on."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fieldtest.io.runconfig import RunConfig
from fieldtest.io.store import RunStore


@dataclass
class RunContext:
    """One run: where its raw folder is, its parsed run.toml, and its store."""

    run_dir: Path
    config: RunConfig
    store: RunStore
    vehicles_dirs: tuple[Path, ...] = ()
    #: the memory budget of a stage (``pipeline.memory_mb``): it sets the block size, never a result
    memory_mb: float = 1024.0
    #: the threads a stage may use on independent columns (the cores this run has to itself):
    #: they set the speed, never a result
    threads: int = 1

    @property
    def run_id(self) -> str:
        return self.store.run_id


@dataclass
class StageOutput:
    """What a stage hands back for results.json, besides the artefacts it wrote."""

    results: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    inputs: dict[str, str] = field(default_factory=dict)
    #: information a user should see that is not a problem (e.g. a step skipped by choice)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Stage:
    """A stage, declared once: its name and version, what it reads and writes, its parameters.

    ``reads`` and ``writes`` are artefact paths relative to the run's store, e.g.
    ``ingest/posture.parquet``; ``params`` are the keys of its section in the parameters.
    Bump ``version`` whenever the stage's output for the same inputs changes.
    """

    name: str
    version: int
    reads: tuple[str, ...]
    writes: tuple[str, ...]
    func: Callable[[RunContext, Any], StageOutput]
    description: str = ""
    #: runs even when an earlier stage failed (the report shows what there is, and the error)
    always: bool = False
