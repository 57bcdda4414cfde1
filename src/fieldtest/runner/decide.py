"""Whether a stage of a run must run, or what its lock record holds still stands.

A stage is skipped when its lock record holds: the same stage version and parameters, the
same inputs (for ingest, the raw files and run.toml; for the others, what the stages before
them wrote) and outputs that are still the files it wrote. :func:`decide` says why it must
run otherwise, and :func:`plan_run` says it for every stage of a run without running any
(``fieldtest status``).
Running them is :mod:`fieldtest.runner.run`.
"""

from __future__ import annotations

from pathlib import Path

from fieldtest.errors import ConfigError, FieldtestError
from fieldtest.io.runconfig import RunConfig, load_run_config, run_id_of, source_path
from fieldtest.io.store import RunStore
from fieldtest.runner import registry
from fieldtest.runner.lock import RunLock, digests, fingerprint, prefetch, why_run
from fieldtest.stages.base import RunContext, Stage
from fieldtest.stages.params import Params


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


def prefetch_raw(run_dir: Path, config: RunConfig, lock_entry: dict | None) -> None:
    """Start reading the digests of the raw files ingest's decision will need, on the hashing
    thread, while this process loads the stages' libraries."""
    previous = (lock_entry or {}).get("input_prints", {})
    for key, path in _raw_files(run_dir, config).items():
        prefetch(path, previous.get(key))


def stage_outputs(store: RunStore, stage: Stage) -> dict[str, dict] | None:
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


def stage_names(pipeline: tuple[Stage, ...] | None) -> tuple[str, ...]:
    """The stage names of ``pipeline`` (default: the calibration stages, named without importing them)."""
    return registry.STAGE_NAMES if pipeline is None else tuple(s.name for s in pipeline)


def pipeline_stages(pipeline: tuple[Stage, ...] | None) -> tuple[Stage, ...]:
    """``pipeline``, or by default the calibration stages (this imports their libraries)."""
    return registry.STAGES if pipeline is None else pipeline


def first_forced(names: tuple[str, ...], force_from: str | None) -> int:
    """Index of the first stage ``--from`` forces (past the end when there is none)."""
    if force_from is None:
        return len(names)
    if force_from not in names:
        raise ConfigError(f"--from {force_from!r} is not a stage; the stages are {', '.join(names)}")
    return names.index(force_from)


def upstream_inputs(upstream: dict[str, dict[str, str]]) -> dict[str, str]:
    """A stage's inputs: the digests of what the stages before it wrote."""
    return {f"{k}/{n}": h for k, v in upstream.items() for n, h in v.items()}


def decide(stage: Stage, entry: dict | None, ctx: RunContext, upstream: dict[str, dict[str, str]],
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
                     inputs=raw if raw is not None else upstream_inputs(upstream),
                     outputs=_current_outputs(ctx.store, entry))
    if reason is None and not ctx.store.has_summary(stage.name):
        reason = "its summary is missing"
    return reason, raw, prints


def plan_run(run_dir: Path, out: Path, *, params: Params | None = None, pipeline: tuple[Stage, ...] | None = None,
             force: bool = False, force_from: str | None = None) -> tuple[str, list[tuple[str, str | None]]]:
    """What :func:`process_run` would do, without doing it: each stage and why it would run
    (``None``: it would be skipped)."""
    params = params or Params()
    pipeline = pipeline_stages(pipeline)
    try:
        config = load_run_config(run_dir)
    except FieldtestError as exc:
        return run_dir.name, [("config", f"run.toml is invalid: {exc}")]
    store = RunStore(out, run_id_of(run_dir, config))
    ctx = RunContext(run_dir=run_dir, config=config, store=store)
    lock = RunLock(store.root)
    forced_from = first_forced(stage_names(pipeline), force_from)
    upstream: dict[str, dict[str, str]] = {}
    plan, earlier_runs = [], False
    for i, stage in enumerate(pipeline):
        entry = lock.entry(stage.name)
        section = getattr(params, stage.name, None)
        values = section.model_dump(mode="json") if section is not None else {}
        reason, _, _ = decide(stage, entry, ctx, upstream, values, forced=force or i >= forced_from)
        if reason is None and earlier_runs:
            reason = "an earlier stage runs"
        earlier_runs |= reason is not None
        if entry:
            upstream[stage.name] = digests(entry["outputs"])
        plan.append((stage.name, reason))
    return store.run_id, plan
