"""Ingest: read each raw source, check its time base, convert units, write Parquet."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldtest import __version__
from fieldtest.core.quality import channel_problems
from fieldtest.core.signals import SIGNALS, TIME_COLUMN
from fieldtest.core.timebase import check_time
from fieldtest.errors import IngestError
from fieldtest.io.readers import check_file, read_source, stream_csv
from fieldtest.io.runconfig import SourceSpec
from fieldtest.io.store import META_KEY, column_reader, dumps_json, sha256_file, write_table
from fieldtest.io.units import signal_conversion
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.params import IngestParams

NAME, VERSION = "ingest", 3


def source_path(run_dir: Path, spec: SourceSpec, source: str) -> Path:
    """The source file's path, which must stay inside the run folder (symlinks resolved)."""
    path = (run_dir / spec.file).resolve()
    if not path.is_relative_to(run_dir.resolve()):
        raise IngestError("file lies outside the run folder; 'file' must name a file inside it",
                          file=spec.file, source=source)
    return path


def _conversions(spec: SourceSpec, where: dict) -> list[tuple[str, str, str, float, float]]:
    """(signal, raw column, internal column, scale, offset) for every channel, units checked."""
    out = []
    for signal, channel in spec.channels.items():
        try:
            scale, offset = signal_conversion(signal, channel.unit)
        except IngestError as exc:
            raise exc.within(**where, signal=signal, column=channel.column) from exc
        out.append((signal, channel.column, SIGNALS[signal].column, scale, offset))
    return out


@dataclass
class WrittenSource:
    """A source converted to ``ingest/<source>.parquet``, waiting for its checks."""

    source: str
    spec: SourceSpec
    path: Path
    target: Path
    conversions: list[tuple[str, str, str, float, float]]
    digest: str
    start: str | None


def write_source(ctx: RunContext, source: str, params: IngestParams) -> WrittenSource:
    """Read one source, convert its units and write ``ingest/<source>.parquet``.

    CSV is parsed in one streaming pass straight into the Parquet file, so memory stays far
    below the size of the data. Binary formats are read whole by their libraries.
    """
    spec = ctx.config.sources[source]
    path = source_path(ctx.run_dir, spec, source)
    where = {"file": str(path), "source": source}
    missing = ctx.config.missing_required(source)
    if missing:
        raise IngestError(f"required signal {missing[0]!r} has no entry in [sources.{source}.channels]",
                          file=str(ctx.run_dir / "run.toml"), source=source, signal=missing[0])
    check_file(path, source=source)
    conversions = _conversions(spec, where)
    units = {TIME_COLUMN: "s", **{name: SIGNALS[signal].unit for signal, _, name, _, _ in conversions}}
    digest = sha256_file(path)
    target = ctx.store.path(NAME, f"{source}.parquet")
    meta = {
        "source": source,
        "units": units,
        "channels": {s: c.model_dump() for s, c in spec.channels.items()},
        "start": None,
        "provenance": {"stage": NAME, "stage_version": VERSION, "fieldtest_version": __version__,
                       "input": spec.file, "input_sha256": digest, "format": spec.format,
                       "params": params.model_dump(mode="json")},
    }
    if spec.format == "csv":
        meta["start"] = spec.start.isoformat() if spec.start else None
        stream_csv(path, spec, source=source, conversions=[c[1:] for c in conversions], target=target,
                   metadata={META_KEY.decode(): dumps_json(meta)})
    else:
        raw = read_source(path, spec, source=source)
        start = spec.start or raw.start
        meta["start"] = start.isoformat() if start else None
        columns = {TIME_COLUMN: raw.time,
                   **{name: raw.columns[col] * scale + offset for _, col, name, scale, offset in conversions}}
        write_table(target, columns, meta)
    return WrittenSource(source, spec, path, target, conversions, digest, meta["start"])


def check_source(written: WrittenSource, params: IngestParams) -> tuple[dict, list[str]]:
    """Check a written source one column at a time: its time base, then each channel.

    Returns the source's quality record and its warnings. A bad time column removes the
    Parquet file again and raises.
    """
    source, spec = written.source, written.spec
    column = column_reader(written.target)
    try:
        timebase = check_time(column(TIME_COLUMN), nominal_rate_hz=params.nominal_rate_hz, gap_factor=params.gap_factor)
    except IngestError as exc:
        written.target.unlink(missing_ok=True)
        raise exc.within(file=str(written.path), source=source, column=spec.time or "(waveform timing)") from exc

    warnings = []
    for signal, col, name, _, _ in written.conversions:
        values = column(name)
        bad = int(np.count_nonzero(~np.isfinite(values)))
        if bad:
            warnings.append(f"{source}: {bad} sample(s) of {signal} (column {col!r}) are not finite "
                            "(NaN or empty); they are invalid in every later stage")
        if signal != "sync":  # a pulse channel is two-valued by design
            warnings.extend(f"{source}: {w}" for w in channel_problems(signal, values,
                                                                       unit_label=spec.channels[signal].unit))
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
    info = {"file": spec.file, "sha256": written.digest, "start": written.start, "timebase": timebase.to_dict()}
    return info, warnings


def run(ctx: RunContext, params: IngestParams) -> StageOutput:
    out = StageOutput()
    quality = {}
    # every source is written before any is checked: the parser's buffers and the checks'
    # arrays are then never held at the same time, which keeps the peak memory of long logs down
    written = [write_source(ctx, source, params) for source in ctx.config.sources
               if params.only is None or source in params.only]
    for item in written:
        info, warnings = check_source(item, params)
        quality[item.source] = info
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
