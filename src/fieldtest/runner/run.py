"""Run the stages of one run, incrementally: what its lock record still holds is skipped
(:mod:`fieldtest.runner.decide` says which).

A problem with the run never raises: it ends up in its results.json (a campaign's runs, in
one process or in parallel, are :mod:`fieldtest.runner.campaign_runs`).
"""

from __future__ import annotations

import contextlib
import json
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fieldtest.errors import FieldtestError
from fieldtest.io.behind import settle, writing_behind
from fieldtest.io.results import build_results
from fieldtest.io.runconfig import load_run_config, run_id_of
from fieldtest.io.store import RunStore, dumps_json, write_bytes, write_json
from fieldtest.io.tables import HELD
from fieldtest.io.vehicles import search_path
from fieldtest.runner.blas import one_blas_thread
from fieldtest.runner.decide import (
    decide,
    first_forced,
    pipeline_stages,
    prefetch_raw,
    stage_names,
    stage_outputs,
    upstream_inputs,
)
from fieldtest.runner.lock import RunLock, digests
from fieldtest.stages.base import RunContext, Stage
from fieldtest.stages.params import Params, PredictPipelineParams
from fieldtest.stages.vehicle import run_vehicle

#: Called as ``progress(run_id, stage, status)``, status one of "start", "ran", "skipped", "failed".
Progress = Callable[[str, str, str], None]


@dataclass
class RunOutcome:
    """What happened to one run."""

    run_id: str
    run_dir: str
    status: str
    errors: list[dict[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    traceback: str | None = None
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class _Ran:
    """A stage that ran, before its lock record is written: what the record will hold."""

    stage: Stage
    params: dict
    raw_inputs: dict[str, str] | None
    input_prints: dict
    seconds: float


def _failure(stage: str, exc: BaseException) -> dict[str, str]:
    if isinstance(exc, FieldtestError):
        return {"stage": stage, "message": str(exc)}
    return {"stage": stage, "message": f"internal error ({type(exc).__name__}): {exc}"}


def _write_if_changed(path: Path, obj: dict) -> None:
    data = dumps_json(obj).encode("utf-8")
    if not (path.is_file() and path.read_bytes() == data):
        write_bytes(path, data)


def process_run(
    run_dir: Path,
    out: Path,
    *,
    stages: tuple[str, ...] | None = None,
    params: Params | PredictPipelineParams | None = None,
    vehicles_dirs: tuple[Path, ...] = (),
    campaign_dir: Path | None = None,
    pipeline: tuple[Stage, ...] | None = None,
    force: bool = False,
    force_from: str | None = None,
    progress: Progress | None = None,
    threads: int = 1,
    keep_tables: bool = False,
) -> RunOutcome:
    """Run ``stages`` (default: all of ``pipeline``, by default the calibration stages) for ``run_dir`` and
    write its results.json.

    Vehicles are looked up in ``vehicles_dirs``, then in the ``vehicles/`` folder of
    ``campaign_dir`` (default: the folder that holds the run folder), then in the folders of
    ``FIELDTEST_VEHICLES``, then among the vehicles that ship with fieldtest.

    A stage whose lock record still holds is skipped, unless ``force`` or it comes at or
    after ``force_from``. ``params`` has one section per stage, named after it. ``threads``:
    the cores the run has to itself; a stage works on that many independent columns at once, but
    one: the writer thread that writes the tables behind the stages takes a core too. With
    ``keep_tables`` the tables the stages handed each other stay in memory after the run, for a
    campaign step that follows in this process; the caller then forgets them
    (``HELD.forget``). Never raises for a problem with the run: it goes into results.json and
    the run's status is ``failed``.
    """
    params = params or Params()
    names = stage_names(pipeline)
    wanted = stages or names
    forced_from = first_forced(names, force_from)
    t0 = time.perf_counter()
    try:
        config = load_run_config(run_dir)
    except FieldtestError as exc:
        store = RunStore(out, run_dir.name)
        errors = [_failure("config", exc)]
        write_json(store.results_path, build_results(store.run_id, errors=errors, summaries={}))
        return RunOutcome(store.run_id, str(run_dir), "failed", errors, seconds=time.perf_counter() - t0)

    store = RunStore(out, run_id_of(run_dir, config))
    lock = RunLock(store.root)
    if names[0] == "ingest" and "ingest" in wanted:
        prefetch_raw(run_dir, config, lock.entry("ingest"))
    pipeline = pipeline_stages(pipeline)  # once the raw files are being hashed
    ctx = RunContext(run_dir=run_dir, config=config, store=store,
                     vehicles_dirs=search_path(vehicles_dirs, campaign=campaign_dir or run_dir.parent),
                     memory_mb=params.pipeline.memory_mb, threads=max(1, threads - 1))
    if config.vehicle:  # a vehicle that is named but not found fails the run before any work
        try:
            run_vehicle(ctx)
        except FieldtestError as exc:
            errors = [_failure("config", exc)]
            write_json(store.results_path, build_results(store.run_id, errors=errors, summaries={}))
            return RunOutcome(store.run_id, str(run_dir), "failed", errors, seconds=time.perf_counter() - t0)
    errors: list[dict[str, str]] = []
    tb = None
    ran, skipped = [], []
    upstream: dict[str, dict[str, str]] = {}

    def results_now() -> dict:
        summaries = {s.name: store.read_summary(s.name) for s in pipeline if store.has_summary(s.name)}
        results = build_results(store.run_id, errors=errors, summaries=summaries)
        _write_if_changed(store.results_path, results)
        return results

    def failed(stage: Stage, exc: Exception) -> None:
        nonlocal tb
        errors.append(_failure(stage.name, exc))
        tb = traceback.format_exc()
        if progress:
            progress(store.run_id, stage.name, "failed")

    def discard(stage: Stage) -> None:
        """What a stage that is not kept wrote, or is writing behind it: waited for, and let go."""
        with contextlib.suppress(Exception):  # no artefact: its errors are not the run's
            settle(store.root / stage.name)
        HELD.forget(store.root / stage.name)

    def commit(done: _Ran) -> bool:
        """Wait for what a stage that ran writes behind it, then record it in the lock record; whether it could."""
        t = time.perf_counter()
        try:
            settle(store.root / done.stage.name)
            outputs = stage_outputs(store, done.stage)
        except Exception as exc:  # its files could not be written: it did not run
            store.clear_stage(done.stage.name)
            discard(done.stage)
            failed(done.stage, exc)
            return False
        # the outputs of the stages before it, the one written behind it included, once they are all recorded
        inputs = done.raw_inputs if done.raw_inputs is not None else upstream_inputs(upstream)
        if not errors:  # a report drawn for a failed run is not a result to keep
            lock.record(done.stage.name, version=done.stage.version, params=done.params, inputs=inputs,
                        input_prints=done.input_prints, outputs=outputs,
                        seconds=done.seconds + time.perf_counter() - t)
        upstream[done.stage.name] = digests(outputs)
        ran.append(done.stage.name)
        lock.save()
        if progress:
            progress(store.run_id, done.stage.name, "ran")
        return True

    # The stage that ran last, while its tables are still being written behind it: the next
    # stage runs meanwhile when its lock record cannot hold anyway (it has none, or it is forced).
    behind_us: _Ran | None = None
    with writing_behind(), one_blas_thread():  # the libraries are loaded: pipeline_stages imported them
        for i, stage in enumerate(pipeline):
            entry = lock.entry(stage.name)
            forced = force or i >= forced_from
            if behind_us is not None and (stage.name not in wanted or errors or stage.always
                                          or (entry is not None and not forced)):
                commit(behind_us)  # this stage's decision, or what it reads, needs the stage before done
                behind_us = None
            if stage.name not in wanted:
                if entry:
                    upstream[stage.name] = digests(entry["outputs"])
                continue
            if errors and not stage.always:
                store.clear_stage(stage.name)  # never leave results of older inputs behind a failure
                lock.forget(stage.name)
                continue
            section = getattr(params, stage.name, None)
            section_values = section.model_dump(mode="json") if section is not None else {}
            reason, raw_inputs, input_prints = decide(stage, entry, ctx, upstream, section_values, forced=forced)
            if reason is None and not (errors and stage.always):
                skipped.append(stage.name)
                upstream[stage.name] = digests(entry["outputs"])
                if progress:
                    progress(store.run_id, stage.name, "skipped")
                continue
            if progress:
                progress(store.run_id, stage.name, "start")
            if not ran and behind_us is None and store.results_path.is_file():
                mark_running(store.results_path, stage.name)  # no stale truth while the run's outputs change
            store.clear_stage(stage.name)  # a stage half rewritten never counts as done
            lock.forget(stage.name)
            lock.save()
            if stage.always:
                results_now()  # what a report stage reads
            t_stage = time.perf_counter()
            try:
                output = stage.func(ctx, section)
            except Exception as exc:  # one bad run must never stop a batch
                # unless the stage before could not write its tables: then this one ran on what never
                # reached the store, and its failure is not its own
                if behind_us is None or commit(behind_us):
                    failed(stage, exc)
                behind_us = None
                discard(stage)
                continue
            seconds = time.perf_counter() - t_stage
            if behind_us is not None:
                ok = commit(behind_us)
                behind_us = None
                if not ok:  # it ran on tables that never reached the store
                    discard(stage)
                    continue
            t_stage = time.perf_counter()
            store.write_summary(stage.name, {
                "stage": stage.name,
                "version": stage.version,
                "params": section_values,
                "results": output.results,
                "warnings": output.warnings,
                "notes": output.notes,
                "inputs": output.inputs,
            })
            behind_us = _Ran(stage, section_values, raw_inputs, input_prints, seconds + time.perf_counter() - t_stage)
        if behind_us is not None:
            commit(behind_us)
    if not keep_tables:
        HELD.forget(store.root)  # the hand-off between this run's stages is over: its memory goes back
    results = results_now()
    return RunOutcome(
        run_id=store.run_id,
        run_dir=str(run_dir),
        status=results["status"],
        errors=errors,
        warnings=results["warnings"],
        seconds=time.perf_counter() - t0,
        traceback=tb,
        ran=ran,
        skipped=skipped,
    )


def mark_running(path: Path, stage: str) -> None:
    """Mark a run's results.json as out of date before its first re-run stage changes what it describes.

    The old numbers stay for reference, but ``status`` is ``running`` (and stays so if the re-run
    is cut short) until the run ends and the file is rewritten from the new stage outputs.
    """
    edit_results(path, lambda doc: doc.update(status="running", running_since_stage=stage))


def edit_results(path: Path, change: Callable[[dict], object]) -> None:
    """Read a run's results.json, apply ``change`` to it, write it back (atomically); no file, no change."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return
    change(doc)
    write_bytes(path, dumps_json(doc).encode("utf-8"))
