"""Readers for the raw formats a run.toml may name: csv, parquet, tdms and mdf4.

Each reader returns the time column and the requested columns as float64 arrays, exactly
as logged (no unit conversion; that happens once, in the ingest stage). Every failure is an
:class:`IngestError` that names the file and, where it applies, the column and the value.
"""

from __future__ import annotations

import datetime as dt
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldtest.errors import IngestError
from fieldtest.io.runconfig import SourceSpec
from fieldtest.io.suggest import did_you_mean


@dataclass
class RawSource:
    """A source file's time column and requested columns, as logged."""

    time: np.ndarray
    columns: dict[str, np.ndarray]
    start: dt.datetime | None = None


def read_source(path: Path, spec: SourceSpec, *, source: str) -> RawSource:
    """Read the columns ``spec`` names from a binary source (parquet, tdms, mdf4) at ``path``.

    CSV goes through :func:`stream_csv` instead, which never holds the whole file in memory.

    Raises
    ------
    IngestError
        Missing or unreadable file, missing column (with a 'did you mean'), or a
        format-specific corruption.
    """
    if spec.format == "csv":
        raise ValueError("read_source reads binary formats; CSV is streamed by stream_csv")
    check_file(path, source=source)
    wanted = list(dict.fromkeys(ch.column for ch in spec.channels.values()))
    reader = _READERS[spec.format]
    try:
        raw = reader(path, spec, wanted)
    except IngestError as exc:
        raise exc.within(file=str(path), source=source) from exc
    for column, values in raw.columns.items():
        if values.shape != raw.time.shape:
            raise IngestError(
                f"has {values.size} samples but the time base has {raw.time.size}",
                file=str(path), source=source, column=column,
            )
    return raw


def check_file(path: Path, *, source: str) -> None:
    """The source file exists and is not empty."""
    if not path.is_file():
        raise IngestError("file not found", file=str(path), source=source, hint="Check 'file' in run.toml.")
    if path.stat().st_size == 0:
        raise IngestError("file is empty (0 bytes)", file=str(path), source=source)


def _missing_column(column: str, available: list[str], what: str = "column") -> IngestError:
    return IngestError(f"has no {what} {column!r}. {did_you_mean(column, available)}", column=column)


# --- csv ---------------------------------------------------------------------------------


def _csv_bytes(path: Path, spec: SourceSpec):
    """polars reads UTF-8 only; other encodings are transcoded in memory, never on disk."""
    enc = spec.encoding.lower().replace("_", "-")
    if enc in ("utf-8", "utf8", "utf-8-sig", "ascii"):
        return path
    try:
        text = path.read_bytes().decode(spec.encoding)
    except LookupError as exc:
        raise IngestError(f"encoding {spec.encoding!r} is not one Python knows") from exc
    except UnicodeDecodeError as exc:
        raise IngestError(f"is not valid {spec.encoding} text (byte {exc.start})") from exc
    return io.BytesIO(text.encode("utf-8"))


def _csv_options(spec: SourceSpec) -> dict:
    return {
        "separator": spec.delimiter,
        "skip_rows": spec.skip_rows,
        "comment_prefix": spec.comment,
        "decimal_comma": spec.decimal == ",",
        "encoding": "utf8",
    }


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as fh:
        fh.seek(-1, 2)
        return fh.read(1) in (b"\n", b"\r")


def _diagnose_csv(path: Path, spec: SourceSpec, columns: list[str], exc: Exception) -> IngestError:
    """The fast parse failed: find the first cell that is not a number, to name it."""
    import polars as pl

    source = _csv_bytes(path, spec)
    try:
        text = pl.read_csv(
            source, columns=columns, infer_schema=False, truncate_ragged_lines=True, **_csv_options(spec),
        )
    except pl.exceptions.PolarsError:
        return IngestError(f"cannot be parsed as CSV: {_first_line(exc)}")
    for column in columns:
        cells = text[column].str.strip_chars()
        if spec.decimal == ",":
            cells = cells.str.replace(",", ".", literal=True)
        numbers = cells.cast(pl.Float64, strict=False)
        bad = numbers.is_null() & cells.is_not_null()
        if bad.any():
            row = int(bad.arg_max())
            value = text[column][row]
            return IngestError(
                f"has a cell that is not a number at data row {row + 1}: {value!r}",
                column=column, row=row + 1, value=value,
            )
    return IngestError(f"cannot be parsed as CSV: {_first_line(exc)}")


def _first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


# --- parquet -----------------------------------------------------------------------------


def _read_parquet(path: Path, spec: SourceSpec, wanted: list[str]) -> RawSource:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except (pa.ArrowException, OSError) as exc:
        raise IngestError(f"is not a readable Parquet file: {_first_line(exc)}") from exc
    columns = [spec.time, *wanted]
    for column in columns:
        if column not in schema.names:
            raise _missing_column(column, schema.names)
    try:
        table = pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError) as exc:
        raise IngestError(f"is a corrupt Parquet file: {_first_line(exc)}") from exc
    arrays = {}
    for column in columns:
        col = table.column(column)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise IngestError(f"holds {col.type}, not numbers", column=column)
        arrays[column] = col.to_numpy().astype(float)
        if np.isnan(arrays[column]).all():
            raise IngestError("holds no values (all null)", column=column)
    return RawSource(time=arrays.pop(spec.time), columns=arrays)


# --- tdms --------------------------------------------------------------------------------


def _read_tdms(path: Path, spec: SourceSpec, wanted: list[str]) -> RawSource:
    from nptdms import TdmsFile

    try:
        tdms = TdmsFile.read(path)
    except Exception as exc:  # npTDMS raises bare ValueError/KeyError/struct.error on corruption
        raise IngestError(f"is not a readable TDMS file: {_first_line(exc)}") from exc
    groups = [g.name for g in tdms.groups()]
    if spec.group is not None:
        if spec.group not in groups:
            raise IngestError(f"has no channel group {spec.group!r}. {did_you_mean(spec.group, groups)}")
        group = tdms[spec.group]
    elif len(groups) == 1:
        group = tdms[groups[0]]
    else:
        raise IngestError(f"has {len(groups)} channel groups; set 'group' in run.toml to one of {groups}")
    names = [c.name for c in group.channels()]
    for column in wanted + ([spec.time] if spec.time else []):
        if column not in names:
            raise _missing_column(column, names, "channel")
    columns = {c: np.asarray(group[c][:], dtype=float) for c in wanted}
    start = None
    if spec.time:
        time = np.asarray(group[spec.time][:], dtype=float)
    else:
        first = group[wanted[0]]
        if "wf_increment" not in first.properties:
            raise IngestError(
                "has no waveform timing (wf_increment) and run.toml names no 'time' channel",
                column=wanted[0], hint="Set 'time' to the channel that holds time in seconds.",
            )
        time = np.asarray(first.time_track(), dtype=float)
        stamp = first.properties.get("wf_start_time")
        if stamp is not None and not first.properties.get("NI_ExpIsRelativeTime", False):
            start = np.datetime64(stamp, "us").astype(dt.datetime)
    return RawSource(time=time, columns=columns, start=start)


# --- mdf4 --------------------------------------------------------------------------------


def _read_mdf4(path: Path, spec: SourceSpec, wanted: list[str]) -> RawSource:
    from asammdf import MDF

    try:
        mdf = MDF(path)
    except Exception as exc:  # asammdf raises bare Exception subclasses on corruption
        raise IngestError(f"is not a readable MDF4 file: {_first_line(exc)}") from exc
    try:
        names = sorted(mdf.channels_db)
        columns, time = {}, None
        for column in wanted:
            if column not in mdf.channels_db:
                raise _missing_column(column, names, "channel")
            signal = mdf.get(column)
            if time is None:
                time = np.asarray(signal.timestamps, dtype=float)
            elif signal.timestamps.shape != time.shape or not np.array_equal(signal.timestamps, time):
                raise IngestError(
                    "lies in a channel group with another master (time) channel than "
                    f"{wanted[0]!r}; every channel of a source must share one time base",
                    column=column,
                )
            columns[column] = np.asarray(signal.samples, dtype=float)
        start = mdf.header.start_time
        if start is not None and start.tzinfo is not None:
            start = start.astimezone(dt.UTC).replace(tzinfo=None)
    finally:
        mdf.close()
    return RawSource(time=time, columns=columns, start=start)


_READERS = {"parquet": _read_parquet, "tdms": _read_tdms, "mdf4": _read_mdf4}  # csv: stream_csv


def stream_csv(path: Path, spec: SourceSpec, *, source: str, conversions: list[tuple[str, str, float, float]],
               target: Path, metadata: dict[str, str]) -> None:
    """Parse a CSV source straight into a Parquet file, in a streaming pass of bounded memory.

    ``conversions`` lists ``(raw column, output name, scale, offset)``; the time column
    is written as ``time_s``. The file appears at ``target`` only when the whole parse
    succeeded (written beside it, then renamed). Errors are the same as :func:`read_source`'s:
    a failed streaming parse is diagnosed by a second, slower pass that names the cell.

    Raises
    ------
    IngestError
    """
    import polars as pl

    from fieldtest.io.store import atomic_path

    where = {"file": str(path), "source": source}
    check_file(path, source=source)
    with path.open("rb") as fh:
        if b"\x00" in fh.read(4096):
            raise IngestError("is not a text file (it holds NUL bytes); is 'format' right?", **where)
    options = _csv_options(spec)
    src = _csv_bytes(path, spec)
    try:
        try:
            header = pl.read_csv(src, n_rows=0, infer_schema=False, **options).columns
        except pl.exceptions.NoDataError as exc:
            raise IngestError("has no header line (the file is empty after skip_rows and comments)") from exc
        except pl.exceptions.PolarsError as exc:
            raise IngestError(f"cannot be parsed as CSV: {_first_line(exc)}") from exc
        columns = list(dict.fromkeys([spec.time, *(c[0] for c in conversions)]))
        for column in columns:
            if column not in header:
                raise _missing_column(column, header)
        if isinstance(src, io.BytesIO):
            src.seek(0)
        lf = pl.scan_csv(src, schema_overrides={c: pl.Float64 for c in columns}, infer_schema=False, **options)
        lf = lf.select(pl.col(spec.time).alias("time_s"),
                       *[(pl.col(raw) * scale + offset).alias(name) for raw, name, scale, offset in conversions])
        with atomic_path(target) as tmp:
            try:
                lf.sink_parquet(tmp, compression="lz4", metadata=metadata)
            except pl.exceptions.PolarsError as exc:
                raise _diagnose_csv(path, spec, columns, exc) from exc
            _check_nulls(tmp, path, columns, conversions, spec)
    except IngestError as exc:
        raise exc.within(**where) from exc


def _check_nulls(parquet: Path, csv: Path, columns: list[str], conversions: list, spec: SourceSpec) -> None:
    """Empty cells and a cut-off last line come out of the parse as nulls: name the first."""
    import polars as pl

    counts = pl.scan_parquet(parquet).select(pl.all().null_count()).collect().row(0, named=True)
    if counts.get("time_s", 0) == 0 and not any(counts.values()):
        n = pl.scan_parquet(parquet).select(pl.len()).collect().item()
        if n == 0:
            raise IngestError("has a header but no data rows")
        return
    names = {"time_s": spec.time, **{name: raw for raw, name, _, _ in conversions}}
    for name, raw in names.items():
        if counts.get(name):
            first = (pl.scan_parquet(parquet).with_row_index("row").filter(pl.col(name).is_null())
                     .select("row").head(1).collect().item())
            n = pl.scan_parquet(parquet).select(pl.len()).collect().item()
            last = first + 1 == n
            why = ("the file ends in the middle of a line (it looks truncated)" if last and not _ends_with_newline(csv)
                   else "the cell is empty")
            raise IngestError(f"has no value at data row {first + 1}: {why}", column=raw, row=first + 1)
