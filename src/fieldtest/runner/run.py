"""Run stages for one run and for a whole campaign. One bad run never stops the others."""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from fieldtest.errors import ConfigError, FieldtestError
from fieldtest.io.results import build_results
from fieldtest.io.runconfig import find_run_dirs, load_run_config, run_id_of
from fieldtest.io.store import RunStore, write_json
from fieldtest.runner.registry import PREDICT_STAGES, STAGES
from fieldtest.stages.base import RunContext, Stage
from fieldtest.report.build import build_campaign_report
from fieldtest.stages.campaign import aggregate
from fieldtest.stages.params import Params, PredictParams, PredictPipelineParams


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

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def _failure(stage: str, exc: BaseException) -> dict[str, str]:
    if isinstance(exc, FieldtestError):
        return {"stage": stage, "message": str(exc)}
    return {"stage": stage, "message": f"internal error ({type(exc).__name__}): {exc}"}


def process_run(
    run_dir: Path,
    out: Path,
    *,
    stages: tuple[str, ...] | None = None,
    params: Params | PredictPipelineParams | None = None,
    vehicles_dirs: tuple[Path, ...] = (),
    pipeline: tuple[Stage, ...] = STAGES,
) -> RunOutcome:
    """Run ``stages`` (default: all of ``pipeline``) for ``run_dir`` and write its results.json.

    ``params`` has one section per stage, named after it. Never raises for a problem with
    the run: the problem goes into results.json as an error and the run's status is ``failed``.
    """
    params = params or Params()
    wanted = stages or tuple(s.name for s in pipeline)
    t0 = time.perf_counter()
    try:
        config = load_run_config(run_dir)
    except FieldtestError as exc:
        store = RunStore(out, run_dir.name)
        errors = [_failure("config", exc)]
        write_json(store.results_path, build_results(store.run_id, errors=errors, summaries={}))
        return RunOutcome(store.run_id, str(run_dir), "failed", errors, seconds=time.perf_counter() - t0)

    store = RunStore(out, run_id_of(run_dir, config))
    ctx = RunContext(run_dir=run_dir, config=config, store=store, vehicles_dirs=vehicles_dirs)
    errors: list[dict[str, str]] = []
    tb = None

    def results_now() -> dict:
        summaries = {s.name: store.read_summary(s.name) for s in pipeline if store.has_summary(s.name)}
        results = build_results(store.run_id, errors=errors, summaries=summaries)
        write_json(store.results_path, results)
        return results

    for stage in pipeline:
        if stage.name not in wanted:
            continue
        store.clear_stage(stage.name)  # a stage half rewritten never counts as done
        if errors and not stage.always:
            continue  # never leave results of older inputs behind a failure
        if stage.always:
            results_now()  # what a report stage reads
        section = getattr(params, stage.name, None)
        try:
            output = stage.func(ctx, section)
        except Exception as exc:  # one bad run must never stop a batch
            errors.append(_failure(stage.name, exc))
            tb = traceback.format_exc()
            continue
        store.write_summary(stage.name, {
            "stage": stage.name,
            "version": stage.version,
            "params": section.model_dump() if section is not None else {},
            "results": output.results,
            "warnings": output.warnings,
            "inputs": output.inputs,
        })
    results = results_now()
    return RunOutcome(
        run_id=store.run_id,
        run_dir=str(run_dir),
        status=results["status"],
        errors=errors,
        warnings=results["warnings"],
        seconds=time.perf_counter() - t0,
        traceback=tb,
    )


def campaign_runs(raw: Path) -> list[Path]:
    """The run folders under ``raw``; a usage error when there are none."""
    if not raw.is_dir():
        raise ConfigError("is not a folder", file=str(raw))
    runs = find_run_dirs(raw)
    if not runs:
        raise ConfigError("holds no run folder (no run.toml was found at or below it)", file=str(raw))
    return runs


def check_out_dir(raw: Path, out: Path) -> None:
    """Outputs are never written inside the raw folder."""
    if out.resolve().is_relative_to(raw.resolve()):
        raise ConfigError(f"--out {out} lies inside the raw folder {raw}; raw data is read-only. Choose another --out.")


def _run_id_or_folder(run_dir: Path) -> str:
    try:
        return run_id_of(run_dir, load_run_config(run_dir))
    except FieldtestError:
        return run_dir.name


def process_campaign(raw: Path, out: Path, *, campaign: bool = True, **kwargs) -> list[RunOutcome]:
    """:func:`process_run` for every run folder under ``raw``, in order, then the campaign files.

    Two run folders with the same run id would overwrite each other's outputs: the second
    is failed without being processed, and nothing of it is written. With ``campaign``,
    ``OUT/campaign.json`` and ``OUT/coefficients.json`` are written from the runs' results.
    """
    check_out_dir(raw, out)
    outcomes = []
    seen: dict[str, Path] = {}
    for run_dir in campaign_runs(raw):
        run_id = _run_id_or_folder(run_dir)
        if run_id in seen:
            message = f"run_id {run_id!r} is already used by {seen[run_id]}; give each run its own run_id"
            outcomes.append(RunOutcome(run_id, str(run_dir), "failed", [{"stage": "config", "message": message}]))
            continue
        seen[run_id] = run_dir
        outcomes.append(process_run(run_dir, out, **kwargs))
    if campaign:
        aggregate(out, [o.run_id for o in outcomes if o.run_dir in map(str, seen.values())])
        params = kwargs.get("params") or Params()
        build_campaign_report(out, pdf=params.report.pdf)
    return outcomes


def predict_campaign(raw: Path, out: Path, *, coefficients_file: Path, warning_level: float = 0.6,
                     limit: float = 0.8) -> list[RunOutcome]:
    """`fieldtest predict`: D̂ from posture alone for every run folder under ``raw``."""
    import json

    from fieldtest.stages.predict import check_coefficients

    try:
        doc = json.loads(coefficients_file.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot be read as JSON: {exc}", file=str(coefficients_file)) from exc
    check_coefficients(doc, file=str(coefficients_file))
    params = PredictPipelineParams(predict=PredictParams(coefficients=doc, warning_level=warning_level, limit=limit))
    return process_campaign(raw, out, campaign=False, params=params, pipeline=PREDICT_STAGES)
