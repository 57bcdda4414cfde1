"""Run the stages of one run, incrementally: what its lock record still holds is skipped.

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

from fieldtest.errors import ConfigError, FieldtestError
from fieldtest.io.behind import settle, writing_behind
from fieldtest.io.results import build_results
from fieldtest.io.runconfig import RunConfig, load_run_config, run_id_of, source_path
from fieldtest.io.store import RunStore, dumps_json, write_bytes, write_json
from fieldtest.io.tables import HELD
from fieldtest.io.vehicles import search_path
from fieldtest.runner import registry
from fieldtest.runner.blas import one_blas_thread
from fieldtest.runner.lock import RunLock, digests, fingerprint, prefetch, why_run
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


def _raw_files(run_dir: Path, config: RunConfig) -> dict[str, Path]:
    """run.toml and every source file there is, under their names in ingest's lock record."""
    files = {"raw/run.toml": run_dir / "run.toml"}
    for name, spec in config.sources.items():
        try:
            path = source_path(run_dir, spec, name)
        except FieldtestError:
            continue  # ingest itself reports it
        if path.is_file():
            files[f"raw/{spec.file}"] = path
    return files


def _raw_inputs(run_dir: Path, config: RunConfig, lock_entry: dict | None) -> tuple[dict[str, str], dict]:
    """Fingerprints of run.toml and every source file (ingest's inputs)."""
    previous = (lock_entry or {}).get("input_prints", {})
    prints = {key: fingerprint(path, previous.get(key)) for key, path in _raw_files(run_dir, config).items()}
    return digests(prints), prints


def _prefetch_raw(run_dir: Path, config: RunConfig, lock_entry: dict | None) -> None:
    """Start reading the digests of the raw files ingest's decision will need, on the hashing
    thread, while this process loads the stages' libraries."""
    previous = (lock_entry or {}).get("input_prints", {})
    for key, path in _raw_files(run_dir, config).items():
        prefetch(path, previous.get(key))


def _outputs(store: RunStore, stage: Stage) -> dict[str, dict] | None:
    """Fingerprints of what a stage wrote: its folder, and any declared file at the run's root."""
    files = [p for p in sorted((store.root / stage.name).glob("*")) if p.is_file() and not p.name.startswith(".")]
    files += [store.root / w for w in stage.writes if "/" not in w and (store.root / w).is_file()]
    return {str(p.relative_to(store.root)): fingerprint(p) for p in files}


def _current_outputs(store: RunStore, entry: dict | None) -> dict[str, dict] | None:
    if not entry:
        return None
    out = {}
    for name, old in entry["outputs"].items():
        path = store.root / name
        if not path.is_file():
            return None
        out[name] = fingerprint(path, old)
    return out


def _names(pipeline: tuple[Stage, ...] | None) -> tuple[str, ...]:
    """The stage names of ``pipeline`` (default: the calibration stages, named without importing them)."""
    return registry.STAGE_NAMES if pipeline is None else tuple(s.name for s in pipeline)


def _stages(pipeline: tuple[Stage, ...] | None) -> tuple[Stage, ...]:
    """``pipeline``, or by default the calibration stages (this imports their libraries)."""
    return registry.STAGES if pipeline is None else pipeline


def _forced_from(names: tuple[str, ...], force_from: str | None) -> int:
    """Index of the first stage ``--from`` forces (past the end when there is none)."""
    if force_from is None:
        return len(names)
    if force_from not in names:
        raise ConfigError(f"--from {force_from!r} is not a stage; the stages are {', '.join(names)}")
    return names.index(force_from)


def _upstream_inputs(upstream: dict[str, dict[str, str]]) -> dict[str, str]:
    """A stage's inputs: the digests of what the stages before it wrote."""
    return {f"{k}/{n}": h for k, v in upstream.items() for n, h in v.items()}


def _decide(stage: Stage, entry: dict | None, ctx: RunContext, upstream: dict[str, dict[str, str]],
            params: dict, *, forced: bool) -> tuple[str | None, dict[str, str] | None, dict]:
    """Why ``stage`` must run (``None``: its lock record holds), and the fingerprints of its raw
    inputs (ingest's; ``None`` for a stage whose inputs are what the stages before it wrote)."""
    if stage.name == "ingest":
        raw, prints = _raw_inputs(ctx.run_dir, ctx.config, entry)
    else:
        raw, prints = None, {}
    if forced:
        return "forced", raw, prints
    reason = why_run(entry, version=stage.version, params=params,
                     inputs=raw if raw is not None else _upstream_inputs(upstream),
                     outputs=_current_outputs(ctx.store, entry))
    if reason is None and not ctx.store.has_summary(stage.name):
        reason = "its summary is missing"
    return reason, raw, prints


def plan_run(run_dir: Path, out: Path, *, params: Params | None = None, pipeline: tuple[Stage, ...] | None = None,
             force: bool = False, force_from: str | None = None) -> tuple[str, list[tuple[str, str | None]]]:
    """What :func:`process_run` would do, without doing it: each stage and why it would run
    (``None``: it would be skipped)."""
    params = params or Params()
    pipeline = _stages(pipeline)
    try:
        config = load_run_config(run_dir)
    except FieldtestError as exc:
        return run_dir.name, [("config", f"run.toml is invalid: {exc}")]
    store = RunStore(out, run_id_of(run_dir, config))
    ctx = RunContext(run_dir=run_dir, config=config, store=store)
    lock = RunLock(store.root)
    forced_from = _forced_from(_names(pipeline), force_from)
    upstream: dict[str, dict[str, str]] = {}
    plan, earlier_runs = [], False
    for i, stage in enumerate(pipeline):
        entry = lock.entry(stage.name)
        section = getattr(params, stage.name, None)
        values = section.model_dump(mode="json") if section is not None else {}
        reason, _, _ = _decide(stage, entry, ctx, upstream, values, forced=force or i >= forced_from)
        if reason is None and earlier_runs:
            reason = "an earlier stage runs"
        earlier_runs |= reason is not None
        if entry:
            upstream[stage.name] = digests(entry["outputs"])
        plan.append((stage.name, reason))
    return store.run_id, plan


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
    names = _names(pipeline)
    wanted = stages or names
    forced_from = _forced_from(names, force_from)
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
        _prefetch_raw(run_dir, config, lock.entry("ingest"))
    pipeline = _stages(pipeline)  # once the raw files are being hashed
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
            outputs = _outputs(store, done.stage)
        except Exception as exc:  # its files could not be written: it did not run
            store.clear_stage(done.stage.name)
            discard(done.stage)
            failed(done.stage, exc)
            return False
        # the outputs of the stages before it, the one written behind it included, once they are all recorded
        inputs = done.raw_inputs if done.raw_inputs is not None else _upstream_inputs(upstream)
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
    with writing_behind(), one_blas_thread():  # the libraries are loaded: _stages imported them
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
            reason, raw_inputs, input_prints = _decide(stage, entry, ctx, upstream, section_values, forced=forced)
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
