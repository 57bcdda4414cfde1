"""Ingest: read each raw source, check its time base, convert units, write Parquet."""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldtest import __version__
from fieldtest.core.blocks import block_rows
from fieldtest.core.quality import channel_problems_blocks
from fieldtest.core.signals import SIGNALS, TIME_COLUMN, required_signals
from fieldtest.core.timebase import check_time_blocks
from fieldtest.errors import FieldtestError, IngestError
from fieldtest.io.blocks import TableReader
from fieldtest.io.digest import sha256_file
from fieldtest.io.readers import Wanted, check_file, csv, csv_parse, read_source
from fieldtest.io.readers.base import TIME_UNITS
from fieldtest.io.runconfig import SourceSpec, source_path
from fieldtest.io.store import dumps_json, scratch_folder
from fieldtest.io.tables import HELD, META_KEY, hold, remove_table, write_arrays
from fieldtest.io.units import resolve_unit, signal_conversion
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.params import IngestParams

NAME, VERSION = "ingest", 5


def _wanted(ctx: RunContext, source: str) -> list[Wanted]:
    """The columns to read, required signals first: the first one sets a time base the file does not name."""
    spec = ctx.config.sources[source]
    required = required_signals(source)
    order = sorted(spec.channels, key=lambda s: (s not in required, list(spec.channels).index(s)))
    return list(dict.fromkeys(Wanted(spec.channels[s].column, spec.channels[s].group) for s in order))


def _conversions(spec: SourceSpec, source: str, declared: dict[str, str], where: dict
                 ) -> tuple[list[Conversion], list[str]]:
    """A :class:`Conversion` for every channel, units resolved between run.toml and the file."""
    out, warnings = [], []
    for signal, channel in spec.channels.items():
        key = f"[sources.{source}.channels.{signal}]"
        try:
            unit, warning = resolve_unit(signal, channel.unit, _declared(declared, channel.column),
                                         scaled=channel.scaled, key=key)
            a, b = signal_conversion(signal, unit)
        except IngestError as exc:
            raise exc.within(**where, signal=signal, column=channel.column) from exc
        if warning:
            warnings.append(f"{source}: {signal} (column {channel.column!r}): {warning}")
        # physical = raw × scale + offset in `unit`; internal = a × physical + b
        out.append(Conversion(signal, channel.column, SIGNALS[signal].column, a * channel.scale,
                              a * channel.offset + b, unit))
    return out, warnings


def _declared(declared: dict[str, str], column: str) -> str | None:
    """The unit a file declares for ``column`` (CSV headers are matched with spaces stripped)."""
    return declared.get(column) or declared.get(column.strip()) or None


@dataclass(frozen=True)
class Conversion:
    """How one logged column becomes an internal one: ``internal = raw × scale + offset``."""

    signal: str
    column: str
    name: str
    scale: float
    offset: float
    unit: str

    def apply(self, raw: np.ndarray) -> np.ndarray:
        """``raw × scale + offset`` as float64, in one new array (the same numbers as that expression)."""
        out = np.multiply(raw, self.scale, dtype=np.float64)
        out += self.offset
        return out


@dataclass
class WrittenSource:
    """A source converted to ``ingest/<source>.parquet``, waiting for its checks."""

    source: str
    spec: SourceSpec
    path: Path
    target: Path
    conversions: list[Conversion]
    digest: str
    start: str | None
    warnings: list[str]
    dtypes: dict[str, str]


def _utc(start: dt.datetime | None, zone: dt.tzinfo) -> dt.datetime | None:
    """A start stamp as UTC: an aware one keeps its zone, a naive one is in ``zone`` (run.toml's timezone)."""
    if start is None:
        return None
    if start.tzinfo is None:
        start = start.replace(tzinfo=zone)
    return start.astimezone(dt.UTC)


def write_source(ctx: RunContext, source: str, params: IngestParams, *, in_memory: bool = False) -> WrittenSource:
    """Read one source, convert its units and write ``ingest/<source>.parquet``.

    CSV is parsed in one streaming pass straight into the Parquet file, so memory stays far
    below the size of the data; or, ``in_memory``, into memory, and the table is written from
    there (and handed to the next stage). Binary formats are read whole by their libraries.
    """
    spec = ctx.config.sources[source]
    path = source_path(ctx.run_dir, spec, source)
    where = {"file": str(path), "source": source}
    missing = ctx.config.missing_required(source)
    if missing:
        raise IngestError(f"required signal {missing[0]!r} has no entry in [sources.{source}.channels]",
                          file=str(ctx.run_dir / "run.toml"), source=source, signal=missing[0])
    check_file(path, source=source)
    digest = sha256_file(path)
    target = ctx.store.path(NAME, f"{source}.parquet")
    zone = ctx.config.timezone_of(source)
    meta = {
        "source": source,
        "channels": {s: c.model_dump(exclude_defaults=True) for s, c in spec.channels.items()},
        "provenance": {"stage": NAME, "stage_version": VERSION, "fieldtest_version": __version__,
                       "input": spec.file, "input_sha256": digest, "format": spec.format,
                       "params": params.model_dump(mode="json")},
    }
    if spec.format == "csv":
        try:
            layout = csv.open_csv(path, spec)
        except IngestError as exc:
            raise exc.within(**where) from exc
        conversions, warnings = _conversions(spec, source, layout.units, where)
        start = _utc(spec.start or layout.start, zone)
        _describe(meta, conversions, start, declared=layout.units, resampled={})
        steps = [(c.column, c.name, c.scale, c.offset) for c in conversions]
        try:
            if in_memory:
                write_arrays(target, csv_parse.parse(path, spec, layout, conversions=steps), meta)
            else:
                csv_parse.stream(path, spec, layout, conversions=steps, target=target,
                                 metadata={META_KEY.decode(): dumps_json(meta)})
        except IngestError as exc:
            raise exc.within(**where) from exc
        dtypes = {}
    else:
        # the reader's scratch files (asammdf's copy of an unfinalized MDF4, as large as the file)
        # go beside the target: a run killed meanwhile leaves them where its next run removes them
        with scratch_folder(target) as scratch:
            raw = read_source(path, spec, _wanted(ctx, source), source=source, scratch=scratch)
        conversions, warnings = _conversions(spec, source, raw.units, where)
        start = _utc(spec.start or raw.start, zone)
        _describe(meta, conversions, start, declared=raw.units, resampled=raw.resampled)
        # arrays of the stage's own, handed to the store as they are (write_table would copy them):
        # the time base may be a view of the reader's memory, the channels are made here
        columns = {TIME_COLUMN: np.require(raw.time, np.float64, ["C", "O"]),
                   **{c.name: c.apply(raw.columns[c.column]) for c in conversions}}
        for values in columns.values():
            values.flags.writeable = False
        write_arrays(target, columns, meta)
        dtypes = raw.dtypes
        warnings += [f"{source}: {c} was logged at {r['rate_hz']:.4g} Hz in group {r['group']} and is interpolated "
                     "onto the source's time base" for c, r in raw.resampled.items()]
    return WrittenSource(source, spec, path, target, conversions, digest, meta["start"], warnings, dtypes)


def _csv_fits(ctx: RunContext, sources: list[str]) -> bool:
    """Whether the columns of these CSV sources together fit the hand-off between stages (estimated)."""
    try:
        size = sum(csv_parse.in_memory_bytes(source_path(ctx.run_dir, ctx.config.sources[s], s), ctx.config.sources[s])
                   for s in sources)
    except (OSError, FieldtestError):
        return False  # write_source names the problem
    return bool(sources) and size <= HELD.budget_bytes


def _describe(meta: dict, conversions: list[Conversion], start: dt.datetime | None, *, declared: dict,
              resampled: dict) -> None:
    """What the ingest Parquet file's metadata says of its columns, units and start."""
    meta["units"] = {TIME_COLUMN: "s", **{c.name: SIGNALS[c.signal].unit for c in conversions}}
    meta["logged_units"] = {c.signal: c.unit for c in conversions}
    meta["declared_units"] = {c.signal: _declared(declared, c.column) for c in conversions
                              if _declared(declared, c.column)}
    meta["resampled"] = resampled
    meta["start"] = start.isoformat() if start else None


def check_source(written: WrittenSource, params: IngestParams, *, memory_mb: float = 1024.0
                 ) -> tuple[dict, list[str]]:
    """Check a written source one column at a time: its time base, then each channel.

    Returns the source's quality record and its warnings. A bad time column, or a channel
    whose values are implausible for its signal (unless ``plausibility = "warn"``), removes
    the Parquet file again and raises.
    """
    source, spec = written.source, written.spec
    reader = TableReader(written.target)
    block = block_rows(memory_mb, 6)
    nominal = spec.nominal_rate_hz or params.nominal_rate_hz
    time_label = spec.time or "(waveform timing)"

    def column(name: str, overlap: int = 0):
        """The column in blocks, for the checks' passes (each block with ``overlap`` rows of the next).

        A column that is one block is read once and held for all the passes.
        """
        if reader.n_rows <= block:
            whole = reader.read([name])[name]
            return lambda: iter([(0, whole)])
        return lambda: reader.column_blocks(name, block, overlap=overlap)

    try:
        try:
            timebase = check_time_blocks(column(TIME_COLUMN, overlap=1), n=reader.n_rows, nominal_rate_hz=nominal,
                                         gap_factor=params.gap_factor)
        except IngestError as exc:
            raise exc.within(column=time_label) from exc
        _check_rate(timebase.rate_hz, nominal, spec, time_label)
        warnings = list(written.warnings)
        for c in written.conversions:
            blocks = column(c.name)
            bad = sum(int(np.count_nonzero(~np.isfinite(x))) for _, x in blocks())
            if bad == reader.n_rows:  # nothing to work with: a dead or unconnected channel, or the wrong column
                raise IngestError(f"has no finite value in any of its {bad} samples (NaN or empty throughout): "
                                  "a dead or unconnected sensor, or the wrong column?", signal=c.signal,
                                  column=c.column, hint=f"Check column in [sources.{source}.channels.{c.signal}].")
            if bad:
                warnings.append(f"{source}: {bad} sample(s) of {c.signal} (column {c.column!r}) are not finite "
                                "(NaN or empty); they are invalid in every later stage")
            if c.signal == "sync":  # a pulse channel is two-valued by design
                continue
            problems, implausible = channel_problems_blocks(c.signal, lambda b=blocks: (x for _, x in b()),
                                                            unit_label=c.unit)
            warnings.extend(f"{source}: {w}" for w in problems)
            if implausible and params.plausibility == "error":
                dtype = written.dtypes.get(c.column, "")
                counts = (f" The column holds {dtype} integers: raw counts? Set scale and offset in "
                          f"[sources.{source}.channels.{c.signal}]." if dtype.startswith(("int", "uint")) else "")
                raise IngestError(implausible[0] + "." + counts, signal=c.signal, column=c.column,
                                  hint="Check unit, scale and offset; ingest.plausibility = 'warn' accepts the "
                                       "values with a warning.")
            warnings.extend(f"{source}: {w}" for w in implausible)
    except IngestError as exc:
        remove_table(written.target)
        raise exc.within(file=str(written.path), source=source) from exc

    if abs(timebase.rate_deviation) > params.rate_tolerance:
        key = "nominal_rate_hz of this source" if spec.nominal_rate_hz is None else "its nominal_rate_hz"
        warnings.append(
            f"{source}: measured sample rate {timebase.rate_hz:.2f} Hz is {timebase.rate_deviation:+.1%} "
            f"off the nominal {nominal:g} Hz (set {key} if the system runs at its own rate)"
        )
    if timebase.gaps:
        longest = max(timebase.gaps, key=lambda g: g.end_s - g.start_s)
        warnings.append(
            f"{source}: {len(timebase.gaps)} gap(s) in the time column, {timebase.missing_samples} sample(s) "
            f"missing; the longest is {longest.end_s - longest.start_s:.3f} s at {longest.start_s:.3f} s"
        )
    info = {"file": spec.file, "sha256": written.digest, "start": written.start, "timebase": timebase.to_dict(),
            "nominal_rate_hz": nominal}
    return info, warnings


def _check_rate(rate_hz: float, nominal_hz: float, spec: SourceSpec, time_label: str) -> None:
    """A measured rate a power of 1000 off the nominal one is a time column read in the wrong unit."""
    decades = math.log10(nominal_hz / rate_hz)
    if abs(decades) < 2.5:
        return
    factor = TIME_UNITS[spec.time_unit] * rate_hz / nominal_hz
    fits = [u for u, f in TIME_UNITS.items() if abs(math.log10(f / factor)) < 0.3]
    guess = f"is the time column in {fits[0]}? Set time_unit = {fits[0]!r}" if fits else "check time_unit"
    raise IngestError(f"measured sample rate {rate_hz:.4g} Hz is {10 ** abs(decades):.0f}× "
                      f"{'below' if decades > 0 else 'above'} the nominal {nominal_hz:g} Hz", column=time_label,
                      hint=guess[0].upper() + guess[1:] + ".")


def run(ctx: RunContext, params: IngestParams) -> StageOutput:
    out = StageOutput()
    quality = {}
    sources = [s for s in ctx.config.sources if params.only is None or s in params.only]
    # CSV sources whose columns together fit the hand-off are parsed into memory, and their tables
    # written from there (behind the stage, in the runner); longer logs are streamed to disk
    texts = [s for s in sources if ctx.config.sources[s].format == "csv"]
    in_memory = _csv_fits(ctx, texts)
    # every source is written before any is checked: the parser's buffers and the checks'
    # arrays are then never held at the same time, which keeps the peak memory of long logs down
    written = [write_source(ctx, source, params, in_memory=in_memory) for source in sources]
    if not in_memory:  # the parser streamed the CSV sources to disk: read back once, here, if they fit after all
        hold([item.target for item in written if item.spec.format == "csv"])
    for item in written:
        info, warnings = check_source(item, params, memory_mb=ctx.memory_mb)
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
