"""Ingest: read each raw source, check its time base, convert units, write Parquet."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fieldtest import __version__
from fieldtest.core.signals import SIGNALS, TIME_COLUMN
from fieldtest.core.timebase import check_time
from fieldtest.errors import IngestError
from fieldtest.io.readers import read_source
from fieldtest.io.runconfig import SourceSpec
from fieldtest.io.store import sha256_file, write_table
from fieldtest.io.units import signal_conversion
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.params import IngestParams

NAME, VERSION = "ingest", 1


def source_path(run_dir: Path, spec: SourceSpec, source: str) -> Path:
    """The source file's path, which must stay inside the run folder (symlinks resolved)."""
    path = (run_dir / spec.file).resolve()
    if not path.is_relative_to(run_dir.resolve()):
        raise IngestError("file lies outside the run folder; 'file' must name a file inside it",
                          file=spec.file, source=source)
    return path


def ingest_source(ctx: RunContext, source: str, params: IngestParams) -> tuple[dict, list[str]]:
    """Read one source and write ``ingest/<source>.parquet``; return its metadata and warnings."""
    spec = ctx.config.sources[source]
    path = source_path(ctx.run_dir, spec, source)
    where = {"file": str(path), "source": source}
    missing = ctx.config.missing_required(source)
    if missing:
        raise IngestError(f"required signal {missing[0]!r} has no entry in [sources.{source}.channels]",
                          file=str(ctx.run_dir / "run.toml"), source=source, signal=missing[0])
    raw = read_source(path, spec, source=source)
    try:
        timebase = check_time(raw.time, nominal_rate_hz=params.nominal_rate_hz, gap_factor=params.gap_factor)
    except IngestError as exc:
        raise exc.within(**where, column=spec.time or "(waveform timing)") from exc

    columns = {TIME_COLUMN: raw.time}
    units = {TIME_COLUMN: "s"}
    warnings = []
    for signal, channel in spec.channels.items():
        try:
            scale, offset = signal_conversion(signal, channel.unit)
        except IngestError as exc:
            raise exc.within(**where, signal=signal, column=channel.column) from exc
        values = raw.columns[channel.column] * scale + offset
        name = SIGNALS[signal].column
        columns[name] = values
        units[name] = SIGNALS[signal].unit
        bad = int(np.count_nonzero(~np.isfinite(values)))
        if bad:
            warnings.append(f"{source}: {bad} sample(s) of {signal} (column {channel.column!r}) are not finite")

    if abs(timebase.rate_deviation) > params.rate_tolerance:
        warnings.append(
            f"{source}: measured sample rate {timebase.rate_hz:.2f} Hz is {timebase.rate_deviation:+.1%} "
            f"off the nominal {params.nominal_rate_hz:g} Hz"
        )
    if timebase.gaps:
        longest = max(timebase.gaps, key=lambda g: g.end_s - g.start_s)
        warnings.append(
            f"{source}: {len(timebase.gaps)} gap(s) in the time column, {timebase.missing_samples} sample(s) "
            f"missing; the longest is {longest.end_s - longest.start_s:.3f} s at {longest.start_s:.3f} s"
        )
    start = spec.start or raw.start
    digest = sha256_file(path)
    meta = {
        "source": source,
        "units": units,
        "channels": {s: c.model_dump() for s, c in spec.channels.items()},
        "start": start.isoformat() if start else None,
        "timebase": timebase.to_dict(),
        "provenance": {
            "stage": NAME,
            "stage_version": VERSION,
            "fieldtest_version": __version__,
            "input": spec.file,
            "input_sha256": digest,
            "format": spec.format,
            "params": params.model_dump(),
        },
    }
    write_table(ctx.store.path(NAME, f"{source}.parquet"), columns, meta)
    return {"file": spec.file, "sha256": digest, "start": meta["start"], "timebase": meta["timebase"]}, warnings


def run(ctx: RunContext, params: IngestParams) -> StageOutput:
    out = StageOutput()
    quality = {}
    for source in ctx.config.sources:
        if params.only is not None and source not in params.only:
            continue
        info, warnings = ingest_source(ctx, source, params)
        quality[source] = info
        out.inputs[info["file"]] = info["sha256"]
        out.warnings.extend(warnings)
    out.results["quality"] = quality
    cfg = ctx.config
    out.results["run"] = {"run_id": ctx.run_id, "run_dir": str(ctx.run_dir), "vehicle": cfg.vehicle,
                          "train_speed_kmh": cfg.train_speed_kmh, "leeward_side": cfg.leeward_side,
                          "description": cfg.description, "sources": {k: v.format for k, v in cfg.sources.items()}}
    return out


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=("raw/run.toml", "raw/<sources>"),
    writes=("ingest/<source>.parquet",),
    func=run,
    description="read raw sources, check time, convert units to SI (angles in degrees), write Parquet",
)
