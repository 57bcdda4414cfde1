"""Run stages for one run and for a whole campaign, incrementally, in parallel if asked.

One bad run never stops the others: every problem with a run ends up in its results.json.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Callable
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path

from fieldtest.errors import CalibrationError, ConfigError, FieldtestError
from fieldtest.io.results import build_results
from fieldtest.io.runconfig import RunConfig, campaign_folder, find_run_dirs, load_run_config, run_id_of, source_path
from fieldtest.io.store import HELD, RunStore, dumps_json, remove_temporaries, write_bytes, write_json
from fieldtest.io.vehicles import search_path
from fieldtest.runner import pool, registry
from fieldtest.runner.lock import RunLock, digests, fingerprint, prefetch, why_run
from fieldtest.stages.base import RunContext, Stage
from fieldtest.stages.params import Params, PipelineParams, PredictParams, PredictPipelineParams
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


def _decide(stage: Stage, entry: dict | None, ctx: RunContext, upstream: dict[str, dict[str, str]],
            params: dict, *, forced: bool) -> tuple[str | None, dict[str, str], dict]:
    """Why ``stage`` must run (``None``: its lock record holds), and its input fingerprints."""
    if stage.name == "ingest":
        inputs, prints = _raw_inputs(ctx.run_dir, ctx.config, entry)
    else:
        inputs, prints = {f"{k}/{n}": h for k, v in upstream.items() for n, h in v.items()}, {}
    if forced:
        return "forced", inputs, prints
    reason = why_run(entry, version=stage.version, params=params, inputs=inputs,
                     outputs=_current_outputs(ctx.store, entry))
    if reason is None and not ctx.store.has_summary(stage.name):
        reason = "its summary is missing"
    return reason, inputs, prints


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
    how many columns a stage may work on at once (the cores the run has to itself). With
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
                     memory_mb=params.pipeline.memory_mb, threads=threads)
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

    for i, stage in enumerate(pipeline):
        entry = lock.entry(stage.name)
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
        reason, inputs, input_prints = _decide(stage, entry, ctx, upstream, section_values,
                                               forced=force or i >= forced_from)
        if reason is None and not (errors and stage.always):
            skipped.append(stage.name)
            upstream[stage.name] = digests(entry["outputs"])
            if progress:
                progress(store.run_id, stage.name, "skipped")
            continue
        if progress:
            progress(store.run_id, stage.name, "start")
        if not ran and store.results_path.is_file():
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
            errors.append(_failure(stage.name, exc))
            tb = traceback.format_exc()
            if progress:
                progress(store.run_id, stage.name, "failed")
            continue
        store.write_summary(stage.name, {
            "stage": stage.name,
            "version": stage.version,
            "params": section_values,
            "results": output.results,
            "warnings": output.warnings,
            "notes": output.notes,
            "inputs": output.inputs,
        })
        outputs = _outputs(store, stage)
        if not errors:  # a report drawn for a failed run is not a result to keep
            lock.record(stage.name, version=stage.version, params=section_values, inputs=inputs,
                        input_prints=input_prints, outputs=outputs, seconds=time.perf_counter() - t_stage)
        upstream[stage.name] = digests(outputs)
        ran.append(stage.name)
        lock.save()
        if progress:
            progress(store.run_id, stage.name, "ran")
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
    _edit_results(path, lambda doc: doc.update(status="running", running_since_stage=stage))


def _edit_results(path: Path, change: Callable[[dict], object]) -> None:
    """Read a run's results.json, apply ``change`` to it, write it back (atomically); no file, no change."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return
    change(doc)
    write_bytes(path, dumps_json(doc).encode("utf-8"))


def campaign_runs(raw: Path) -> list[Path]:
    """The run folders under ``raw``; a usage error when there are none."""
    if not raw.is_dir():
        raise ConfigError("is not a folder", file=str(raw))
    runs = find_run_dirs(raw)
    if not runs:
        raise ConfigError("holds no run folder (no run.toml was found at or below it)", file=str(raw))
    return runs


def check_out_dir(raw: Path, out: Path) -> None:
    """Outputs never land in, or above, a raw run folder, whatever the arguments (symlinks resolved).

    Refused: OUT inside RAW, and OUT that holds a raw run folder (``run camp/R01 --out camp``,
    where OUT/R01 would be the run folder itself). Together they keep every OUT/<run_id> out
    of, and off the top of, every raw run folder: a run id has no path separator.
    """
    out_r, raw_r = out.resolve(), raw.resolve()
    hint = "raw data is read-only. Choose an --out outside the raw folders."
    if out_r.is_relative_to(raw_r):
        raise ConfigError(f"--out {out} lies inside the raw folder {raw}; {hint}")
    for run_dir in find_run_dirs(raw):
        if run_dir.resolve().is_relative_to(out_r):
            raise ConfigError(f"--out {out} holds the raw run folder {run_dir}; {hint}")


def _run_id_or_folder(run_dir: Path) -> str:
    try:
        return run_id_of(run_dir, load_run_config(run_dir))
    except FieldtestError:
        return run_dir.name


def _in_pool(todo: list[Path], out: Path, jobs: int, scheduler: str | None, finish, kwargs: dict,
             campaign_step: tuple | None = None) -> tuple[list[Path], bool]:
    """Process ``todo`` in a pool; the runs lost to a dead worker (a broken pool) are returned, not failed.

    ``campaign_step``, :func:`_finish_campaign`'s arguments, is queued behind the runs of a
    local pool (with a scheduler, the caller takes it): the first worker to run out of runs
    loads the step's libraries while the others finish, then waits for the parent, which lets
    it go on once every run is back and none was lost.
    Returns the lost runs and whether the step ran there (if it raised, or was called off,
    the caller runs it itself and sees any error).
    """
    from concurrent.futures.process import BrokenProcessPool

    lost = []
    gate = pool.Gate() if campaign_step is not None and scheduler is None else None
    executor, close = pool.executor(jobs, scheduler, threads=kwargs.get("threads", 1), gate=gate)
    interrupted, step_ran = False, False
    try:
        futures = {executor.submit(process_run, run_dir, out, **kwargs): run_dir for run_dir in _longest_first(todo)}
        after = executor.submit(_campaign_when_released, *campaign_step) if gate is not None else None
        for fut in as_completed(futures):
            run_dir = futures[fut]
            try:
                outcome = fut.result()
            except BrokenProcessPool:
                lost.append(run_dir)
                continue
            except Exception as exc:  # the task could not run (a Dask worker lost, a pickling error)
                outcome = RunOutcome(_run_id_or_folder(run_dir), str(run_dir), "failed",
                                     [{"stage": "worker", "message": f"{type(exc).__name__}: {exc}"}])
            finish(str(run_dir), outcome)
        if after is not None:
            if lost:  # they are run again first, one by one, and then the caller takes the step
                gate.shut()
            else:
                gate.open()
            try:
                step_ran = after.result()
            except Exception:  # the caller runs it again in its own process, where its error is reported
                pass
    except BaseException:
        interrupted = True
        raise
    finally:
        if interrupted and scheduler is None:
            close(interrupted=True)
            # the terminated workers could not clean up their half-written files; the OUT lock is
            # still held, so nothing else writes there
            for run_dir in todo:
                remove_temporaries(out / _run_id_or_folder(run_dir))
            if campaign_step is not None:  # and those of the campaign step's files
                remove_temporaries(out, recursive=False)
        else:
            close()
    return sorted(lost), step_ran


def _longest_first(todo: list[Path]) -> list[Path]:
    """The runs in the order a pool starts them: the most raw data first (the files in each run
    folder), so that a long run does not start last and keep one worker busy while the others
    wait. Runs of the same size keep their order."""
    def size(run_dir: Path) -> int:
        try:
            return sum(p.stat().st_size for p in run_dir.iterdir() if p.is_file())
        except OSError:  # gone or unreadable: the run itself reports it
            return 0

    return sorted(todo, key=lambda run_dir: -size(run_dir))


def _finish_campaign(out: Path, run_ids: list[str], params: Params, force: bool) -> None:
    """The campaign step, imported where it runs (a pool worker has its libraries loaded)."""
    from fieldtest.runner.campaign import finish_campaign

    finish_campaign(out, run_ids, params=params, force=force)


def _campaign_when_released(*step) -> bool:
    """In a pool worker, queued behind the runs: load the campaign step's libraries (about a
    second: statsmodels and pandas for the pooling) while the last runs finish, then run the
    step once the parent says every run is back. Returns whether it ran."""
    from fieldtest.runner.campaign import load_libraries

    load_libraries()
    if not pool.released():
        return False
    _finish_campaign(*step)
    return True


def _add_warning(out: Path, outcome: RunOutcome, text: str) -> None:
    """Add a warning to a finished run's outcome and its results.json."""
    outcome.warnings.append(text)
    _edit_results(out / outcome.run_id / "results.json", lambda doc: doc.setdefault("warnings", []).append(text))


def process_campaign(raw: Path, out: Path, *, campaign: bool = True, jobs: int = 1, scheduler: str | None = None,
                     progress: Progress | None = None, on_done: Callable[[RunOutcome], None] | None = None,
                     **kwargs) -> list[RunOutcome]:
    """:func:`process_run` for every run folder under ``raw``, then the campaign files.

    Two run folders with the same run id would overwrite each other's outputs: the second
    is failed without being processed, and nothing of it is written. With ``jobs`` > 1 the
    runs go to a process pool, with ``scheduler`` to a Dask cluster; a run that crashes its
    worker comes back as a failed run. With ``campaign``, ``OUT/campaign.json``,
    ``OUT/coefficients.json`` and the campaign report are written from the runs' results
    (in one of the pool's workers, when there is a local pool and no run was lost).
    """
    check_out_dir(raw, out)
    kwargs.setdefault("campaign_dir", campaign_folder(raw))
    # the cores are shared among a local pool's runs; a Dask worker's runs get one thread each
    kwargs.setdefault("threads", 1 if scheduler else max(1, pool.cores() // max(1, jobs)))
    seen: dict[str, Path] = {}
    todo: list[Path] = []
    outcomes: dict[str, RunOutcome] = {}
    order = []
    for run_dir in campaign_runs(raw):
        run_id = _run_id_or_folder(run_dir)
        if run_id in seen:
            message = f"run_id {run_id!r} is already used by {seen[run_id]}; give each run its own run_id"
            key = f"{run_id}@{run_dir}"
            outcomes[key] = RunOutcome(run_id, str(run_dir), "failed", [{"stage": "config", "message": message}])
            order.append(key)
            if on_done:
                on_done(outcomes[key])
            continue
        seen[run_id] = run_dir
        todo.append(run_dir)
        order.append(str(run_dir))

    def finish(key: str, outcome: RunOutcome) -> None:
        outcomes[key] = outcome
        if on_done:
            on_done(outcome)

    # the campaign step goes to a local pool's workers too: the libraries it needs are loaded there
    campaign_step = (out, list(seen), kwargs.get("params") or Params(), kwargs.get("force", False))
    campaign_done = False
    if jobs <= 1 and scheduler is None:
        for run_dir in todo:
            # the campaign step, next in this process, reads the last run's tables from memory
            last = campaign and run_dir == todo[-1]
            finish(str(run_dir), process_run(run_dir, out, progress=progress, keep_tables=last, **kwargs))
    else:
        lost, campaign_done = _in_pool(todo, out, jobs, scheduler, finish, kwargs,
                                       campaign_step=campaign_step if campaign else None)
        # A worker that dies breaks the pool, and every run it still held fails with it. Each of
        # those runs gets one retry, alone in a fresh worker, so that a run that kills its worker
        # again fails by itself and takes no other run with it.
        for run_dir in lost:
            again, _ = _in_pool([run_dir], out, 1, None, finish, kwargs)
            if again:
                finish(str(run_dir), RunOutcome(_run_id_or_folder(run_dir), str(run_dir), "failed", [
                    {"stage": "worker", "message": "its worker process died twice (killed, or out of memory?)"}]))
            else:
                _add_warning(out, outcomes[str(run_dir)], "re-run once in a fresh worker: a worker of the "
                                                         "process pool died while this run was queued or running")
    result = [outcomes[k] for k in order]
    try:
        if campaign and not campaign_done:
            _finish_campaign(*campaign_step)
    finally:
        HELD.forget(out)
    return result


def load_coefficients(path: Path, *, strict: bool = False) -> dict:
    """A coefficients.json, checked. Coefficients from calibration runs that disagree are
    refused with ``strict`` (:class:`CalibrationError`); without it, predict warns in every run.

    Raises
    ------
    ConfigError
        Not JSON, or not a fieldtest coefficients file.
    """
    from fieldtest.stages.predict import check_coefficients, disagreement

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot be read as JSON: {exc}", file=str(path)) from exc
    check_coefficients(doc, file=str(path))
    if strict and (why := disagreement(doc)):
        raise CalibrationError(f"refused (--strict): {why}", file=str(path),
                               hint="Calibrate on runs that agree, or drop --strict to use them with a warning.")
    return doc


def predict_campaign(raw: Path, out: Path, *, coefficients: dict, warning_level: float = 0.6,
                     limit: float = 0.8, memory_mb: float = 1024.0, **kwargs) -> list[RunOutcome]:
    """`fieldtest predict`: D̂ from posture alone for every run folder under ``raw``,
    with the coefficients :func:`load_coefficients` read, each run within ``memory_mb``."""
    doc = coefficients
    params = PredictPipelineParams(pipeline=PipelineParams(memory_mb=memory_mb),
                                   predict=PredictParams(coefficients=doc, warning_level=warning_level, limit=limit))
    return process_campaign(raw, out, campaign=False, params=params, pipeline=registry.PREDICT_STAGES, **kwargs)

