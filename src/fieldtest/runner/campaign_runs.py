"""A campaign's runs: each processed (:func:`~fieldtest.runner.run.process_run`) in this process, in
a local process pool or on a Dask cluster, then the campaign step.

One bad run never stops the others: every problem with a run ends up in its results.json,
and a run whose worker dies is run again once, alone.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import as_completed
from pathlib import Path

from fieldtest.errors import CalibrationError, ConfigError, FieldtestError
from fieldtest.io.runconfig import campaign_folder, find_run_dirs, load_run_config, run_id_of
from fieldtest.io.store import remove_temporaries
from fieldtest.io.tables import HELD
from fieldtest.runner import pool, registry
from fieldtest.runner.run import Progress, RunOutcome, edit_results, process_run
from fieldtest.stages.params import Params, PipelineParams, PredictParams, PredictPipelineParams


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
    edit_results(out / outcome.run_id / "results.json", lambda doc: doc.setdefault("warnings", []).append(text))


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


def predict_params(coefficients: dict, *, warning_level: float = 0.6, limit: float = 0.8,
                   memory_mb: float = 1024.0) -> PredictPipelineParams:
    """The parameters of `fieldtest predict`: the coefficients :func:`load_coefficients` read, the
    two levels of |D̂|, and the memory each run may take.

    Raises
    ------
    ConfigError
        A level is not positive, or the warning level is not below the limit.
    """
    from fieldtest.io.validation import validated

    return PredictPipelineParams(
        pipeline=validated(PipelineParams, {"memory_mb": memory_mb}),
        predict=validated(PredictParams, {"coefficients": coefficients, "warning_level": warning_level,
                                          "limit": limit}))


def predict_campaign(raw: Path, out: Path, *, params: PredictPipelineParams, **kwargs) -> list[RunOutcome]:
    """`fieldtest predict`: D̂ from posture alone for every run folder under ``raw``, with
    :func:`predict_params`."""
    return process_campaign(raw, out, campaign=False, params=params, pipeline=registry.PREDICT_STAGES, **kwargs)

