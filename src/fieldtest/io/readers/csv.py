"""CSV and text exports (catman, Dewesoft, DIAdem, imc, loggers' own): streamed into Parquet.

The layout is read first (:func:`open_csv`): metadata lines, the header, an optional units
row, the first data row and the kind of its time cell. Then :func:`stream` parses the file in
one pass of bounded memory straight into the ingest Parquet file, or, for logs whose columns
fit the hand-off between stages, :func:`parse` parses it into memory (the same parse, errors
and checks), and the store writes the table behind the stage. ``skip_rows`` counts
physical lines before the header, whatever they start with; comment lines elsewhere are
dropped, and so are blank lines.
"""

from __future__ import annotations

import codecs
import datetime as dt
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fieldtest.errors import IngestError
from fieldtest.io.readers.base import (
    EPOCH_MIN_S,
    TIME_UNITS,
    check_file,
    epoch,
    first_line,
    interruptibly,
    missing_column,
)
from fieldtest.io.runconfig import SourceSpec

#: A number as text exports write one (either decimal mark); ``fieldtest init`` sniffs with these too.
NUMBER = re.compile(r"^[+-]?(\d+([.,]\d*)?|[.,]\d+)([eE][+-]?\d+)?$")
_INTEGER = re.compile(r"^[+-]?\d+$")
_DECIMAL_COMMA = re.compile(r"^[+-]?\d*,\d+([eE][+-]?\d+)?$")
DELIMITERS = (",", ";", "\t", "|")


@dataclass
class CsvLayout:
    """What the head of a CSV file says: its columns, units row and the kind of its time column."""

    source: Path | io.BytesIO
    names: list[str]
    units: dict[str, str] = field(default_factory=dict)
    time_kind: str = "float"  # float, int, datetime (naive stamps) or datetime-aware
    first_time: str = ""
    start: dt.datetime | None = None
    lines: list[str] = field(default_factory=list)

    def reset(self) -> None:
        if isinstance(self.source, io.BytesIO):
            self.source.seek(0)


def _options(spec: SourceSpec) -> dict:
    return {
        "separator": spec.delimiter,
        "skip_lines": spec.skip_rows,
        "comment_prefix": spec.comment,
        "decimal_comma": spec.decimal == ",",
        "encoding": "utf8",
    }


def _encoding(spec: SourceSpec, head: bytes) -> str:
    enc = spec.encoding.lower().replace("_", "-")
    if enc in ("utf-8", "utf8") and head.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        return "utf-16"  # the byte-order mark says so: UTF-16 exports (DIAdem, Excel) need no key
    return spec.encoding


def _transcoded(path: Path, encoding: str) -> Path | io.BytesIO:
    """polars reads UTF-8 only; other encodings are transcoded in memory, never on disk."""
    enc = encoding.lower().replace("_", "-")
    if enc in ("utf-8", "utf8", "utf-8-sig", "ascii"):
        return path
    try:
        text = path.read_bytes().decode(encoding)
    except LookupError as exc:
        raise IngestError(f"encoding {encoding!r} is not one Python knows", hint="Check 'encoding'.") from exc
    except UnicodeDecodeError as exc:
        raise IngestError(f"is not valid {encoding} text (byte {exc.start})", hint="Check 'encoding'.") from exc
    return io.BytesIO(text.lstrip("\ufeff").encode("utf-8"))


def open_csv(path: Path, spec: SourceSpec) -> CsvLayout:
    """Read the layout of a CSV source: header names (spaces stripped), units row, first time cell.

    Raises
    ------
    IngestError
        Not text, no header, a header that holds the wrong delimiter, replacement characters
        in a name, a data row where the header should be, or a missing time column: each
        with the run.toml key that fixes it.
    """
    import polars as pl

    check_file(path, source=None)
    with path.open("rb") as fh:
        head = fh.read(_HEAD_BYTES)
    encoding = _encoding(spec, head)
    try:
        text = head.decode(encoding, errors="replace")
    except LookupError as exc:
        raise IngestError(f"encoding {encoding!r} is not one Python knows", hint="Check 'encoding'.") from exc
    if "\x00" in text:
        raise IngestError("is not a text file (it holds NUL bytes)",
                          hint="Is 'format' right? A UTF-16 export needs encoding = 'utf-16'.")
    lines = text.lstrip("\ufeff").splitlines()
    source = _transcoded(path, encoding)
    options = {**_options(spec), "encoding": "utf8-lossy"}
    try:
        head_rows = _head_rows(head, source, spec, options)
    except pl.exceptions.NoDataError as exc:
        raise IngestError("has no header line (the file is empty after skip_rows and comments)",
                          hint=_header_elsewhere(spec.time, lines, spec) or "Check 'skip_rows'.") from exc
    except pl.exceptions.PolarsError as exc:
        raise IngestError(f"cannot be parsed as CSV: {first_line(exc)}",
                          hint=_header_elsewhere(spec.time, lines, spec)) from exc
    layout = CsvLayout(source=source, names=list(head_rows.columns), lines=lines)
    layout.reset()
    _check_header(layout, spec)
    stripped = [n.strip() for n in layout.names]
    if spec.units_row:
        if head_rows.height < 1:
            raise IngestError("has no units row after the header (units_row = true)",
                              hint="Set units_row = false if the file has none.")
        layout.units = {n: (head_rows[raw][0] or "").strip() for n, raw in zip(stripped, layout.names, strict=True)}
    for column in [spec.time, *(c.column for c in spec.channels.values())]:
        if column.strip() not in stripped:
            raise _not_in_header(column, stripped, layout, spec)
    if head_rows.height <= spec.units_row:
        raise IngestError("has a header but no data rows")
    cell = head_rows[layout.names[stripped.index(spec.time.strip())]][spec.units_row]
    layout.first_time = (cell or "").strip()
    layout.time_kind = _time_kind(layout.first_time, spec)
    _, layout.start = _time_expr(spec, layout)
    return layout


#: Bytes of a CSV file's head read for its layout: metadata lines, header, units row, first rows.
_HEAD_BYTES = 65536


def _head_rows(head: bytes, source: Path | io.BytesIO, spec: SourceSpec, options: dict):
    """The header, the units row (if any) and the first data row, parsed from the file's head when it holds them.

    polars reads the whole file to decode ``utf8-lossy`` even for two rows (20 ms for an
    hour's wheelset log against 1 ms from its head); the head is cut after its last whole
    line. When the head does not hold the rows, or does not parse, the file is read as before
    (and its error is the one reported).
    """
    import polars as pl

    rows = 1 + spec.units_row
    if isinstance(source, Path):
        cut = head if len(head) < _HEAD_BYTES else head[: head.rfind(b"\n") + 1]  # a short file is all head
        try:
            got = pl.read_csv(io.BytesIO(cut), n_rows=rows, infer_schema=False, **options)
            if got.height == rows:
                return got
        except pl.exceptions.PolarsError:
            pass
    return pl.read_csv(source, n_rows=rows, infer_schema=False, **options)


def _check_header(layout: CsvLayout, spec: SourceSpec) -> None:
    names = layout.names
    if any("\ufffd" in n for n in names):
        bad = next(n for n in names if "\ufffd" in n)
        raise IngestError(f"has a header name that is not valid {spec.encoding} text ({bad!r})",
                          hint="Set encoding, for example 'latin-1' or 'cp1252'.")
    if len(names) == 1:
        other = [d for d in DELIMITERS if d != spec.delimiter and d in names[0]]
        if other:
            raise IngestError(f"has one column in its header, which holds {other[0]!r} "
                              f"(the header is {names[0][:60]!r})", hint=f"Set delimiter = {other[0]!r}.")
    numeric = [re.sub(r"_duplicated_\d+$", "", n).strip() for n in names]  # polars renames repeated names
    if names and all(NUMBER.match(n) for n in numeric):
        raise IngestError(f"has a data row where the header should be (line {spec.skip_rows + 1}: "
                          f"{', '.join(numeric[:4])}…)",
                          hint=_header_elsewhere(spec.time, layout.lines, spec)
                          or "Set skip_rows to the number of lines before the header line.")


def _not_in_header(column: str, header: list[str], layout: CsvLayout, spec: SourceSpec) -> IngestError:
    """A column is not in the header: find out why (a commented header, skip_rows off by some lines)."""
    return missing_column(column, header).within(hint=_header_elsewhere(column, layout.lines, spec))


def _header_elsewhere(column: str, lines: list[str], spec: SourceSpec) -> str | None:
    """Where the line naming ``column`` really is, as a hint: a commented header, or another skip_rows."""
    target = column.strip()
    for number, line in enumerate(lines[:200]):
        cells = [c.strip().strip('"') for c in line.split(spec.delimiter)]
        if target not in cells and not (spec.comment and target in [c.lstrip(spec.comment).strip() for c in cells]):
            continue
        if number == spec.skip_rows and spec.comment and line.startswith(spec.comment):
            return (f"The header line starts with the comment character {spec.comment!r}, so it was read as a "
                    "comment: Set comment = \"\".")
        if number != spec.skip_rows:
            return f"The header with {target!r} is line {number + 1}: Set skip_rows = {number}."
        return None
    return None


def _time_kind(cell: str, spec: SourceSpec) -> str:
    if spec.time_format:
        return "datetime-aware" if "%z" in spec.time_format else "datetime"
    if NUMBER.match(cell):
        if spec.decimal == "." and _DECIMAL_COMMA.match(cell):
            raise IngestError(f"has a decimal comma in its first time cell {cell!r}", column=spec.time,
                              hint="Set decimal = ','.")
        return "int" if _INTEGER.match(cell) and spec.time_unit != "s" else "float"
    try:
        stamp = dt.datetime.fromisoformat(cell)
    except ValueError:
        raise IngestError(f"has a first time cell {cell!r} that is neither a number nor an ISO 8601 date-time",
                          column=spec.time, row=1, value=cell,
                          hint="Set time_format to its strftime pattern, for example '%d.%m.%Y %H:%M:%S.%f'.") from None
    return "datetime" if stamp.tzinfo is None else "datetime-aware"


def _stamps(col, spec: SourceSpec, kind: str, *, strict: bool = True):
    """The polars expression parsing date-time cells (``time_format`` in Python's strftime spelling)."""

    fmt = spec.time_format
    cells = col.str.strip_chars()
    if fmt is not None:
        if ",%f" in fmt:  # a decimal comma before the fraction: polars' fraction takes a dot
            cells = cells.str.replace(r",(\d+)$", ".$1")
        # Python's %f is the fraction's digits; polars' (chrono's) '%.f' is a dot and any number of digits
        fmt = fmt.replace(",%f", "%.f").replace(".%f", "%.f")
    aware = kind == "datetime-aware" or (fmt is not None and "%z" in fmt)
    return cells.str.to_datetime(format=fmt, time_unit="ns", strict=strict,
                                 time_zone="UTC" if aware else None)



def _time_expr(spec: SourceSpec, layout: CsvLayout):
    """The polars expression that turns the time column into seconds, and the source's start stamp."""
    import polars as pl

    col = pl.col(spec.time.strip())
    factor = TIME_UNITS[spec.time_unit]
    if layout.time_kind.startswith("datetime"):
        stamps = _stamps(col, spec, layout.time_kind)
        try:
            first = pl.DataFrame({spec.time.strip(): [layout.first_time]}).select(stamps).item()
        except pl.exceptions.PolarsError as exc:
            raise IngestError(f"has a first time cell {layout.first_time!r} that does not match "
                              f"{spec.time_format or 'ISO 8601'}: {first_line(exc)}", column=spec.time, row=1,
                              hint="Check time_format.") from exc
        epoch0 = pl.DataFrame({spec.time.strip(): [layout.first_time]}).select(stamps.dt.epoch("ns")).item()
        start = first if first.tzinfo is None else first.astimezone(dt.UTC)
        return ((stamps.dt.epoch("ns") - epoch0).cast(pl.Float64) * 1e-9), start
    if layout.time_kind == "int":
        t0 = int(layout.first_time)
        if t0 * factor >= EPOCH_MIN_S:
            return (col - t0).cast(pl.Float64) * factor, epoch(t0, spec.time_unit, column=spec.time)
        return col.cast(pl.Float64) * factor, None
    t0 = float(layout.first_time.replace(",", "."))
    if t0 * factor >= EPOCH_MIN_S:
        return col * factor - t0 * factor, epoch(t0, spec.time_unit, column=spec.time)
    return (col * factor if factor != 1.0 else col), None


def _frame(spec: SourceSpec, layout: CsvLayout, conversions: list[tuple[str, str, float, float]]):
    """The parse as a polars LazyFrame (``time_s``, then the converted columns), and the raw columns it reads."""
    import polars as pl

    stripped = {n.strip(): n for n in layout.names}
    time_name = spec.time.strip()
    columns = list(dict.fromkeys([time_name, *(c[0].strip() for c in conversions)]))
    schema = {c: pl.Float64 for c in columns}
    schema[time_name] = {"int": pl.Int64, "float": pl.Float64}.get(layout.time_kind, pl.String)
    time_expr, _ = _time_expr(spec, layout)
    layout.reset()
    lf = pl.scan_csv(layout.source, schema_overrides=schema, infer_schema=False,
                     new_columns=list(stripped), skip_rows_after_header=int(spec.units_row), **_options(spec))
    lf = (lf.filter(~pl.all_horizontal([pl.col(c).is_null() for c in columns]))  # blank lines
          .select(time_expr.alias("time_s"),
                  *[(pl.col(raw.strip()) * scale + offset).alias(name) for raw, name, scale, offset in conversions]))
    return lf, columns


def stream(path: Path, spec: SourceSpec, layout: CsvLayout, *, conversions: list[tuple[str, str, float, float]],
           target: Path, metadata: dict[str, str]) -> None:
    """Parse a CSV source straight into a Parquet file, in a streaming pass of bounded memory.

    ``conversions`` lists ``(raw column, output name, scale, offset)``; the time column
    is written as ``time_s``. The file appears at ``target`` only when the whole parse
    succeeded (written beside it, then renamed). A failed streaming parse is diagnosed by a
    second, slower pass that names the cell.

    Raises
    ------
    IngestError
    """
    import polars as pl
    import pyarrow.parquet as pq

    from fieldtest.io.digest import hash_soon
    from fieldtest.io.store import atomic_path

    lf, columns = _frame(spec, layout, conversions)
    with atomic_path(target) as tmp:
        try:
            interruptibly(lambda: lf.sink_parquet(tmp, compression="lz4", metadata=metadata))
        except pl.exceptions.PolarsError as exc:
            raise _diagnose(spec, layout, columns, exc) from exc
        # the file's footer counts the rows and, per row group, each column's nulls (polars writes
        # these statistics): a file with none is not read again
        footer = pq.read_metadata(tmp)
        stats = [footer.row_group(g).column(c).statistics for g in range(footer.num_row_groups)
                 for c in range(footer.num_columns)]
        none = all(st is not None and st.has_null_count and st.null_count == 0 for st in stats)
        _check_nulls(lambda: pl.scan_parquet(tmp), footer.num_rows, path, conversions, spec, none=none)
    hash_soon(target)  # polars wrote it by name: its digest is read while the stage goes on


def parse(path: Path, spec: SourceSpec, layout: CsvLayout, *,
          conversions: list[tuple[str, str, float, float]]) -> dict[str, np.ndarray]:
    """Parse a CSV source into memory: ``time_s`` and each converted column, as read-only arrays.

    The same parse, errors and checks as :func:`stream`, for a source whose columns fit in
    memory (:func:`in_memory_bytes`); the caller writes them to the store.

    Raises
    ------
    IngestError
    """
    import polars as pl

    lf, columns = _frame(spec, layout, conversions)
    try:
        frame = interruptibly(lambda: lf.collect())
    except pl.exceptions.PolarsError as exc:
        raise _diagnose(spec, layout, columns, exc) from exc
    _check_nulls(frame.lazy, frame.height, path, conversions, spec, none=not any(frame.null_count().row(0)))
    arrays = {}
    for name in list(frame.columns):  # one column at a time, each let go by polars once NumPy has it
        a = frame.drop_in_place(name).to_numpy()  # a copy when the parse came in chunks, else a view
        a.flags.writeable = False
        arrays[name] = a
    return arrays


def in_memory_bytes(path: Path, spec: SourceSpec) -> int:
    """What a CSV source's columns take in memory, estimated from its size and the length of its first lines."""
    with path.open("rb") as fh:
        head = fh.read(_HEAD_BYTES)
    lines = max(head.count(b"\n"), 1)
    rows = path.stat().st_size * lines / max(len(head), 1)
    return int(rows * 8 * (1 + len(spec.channels)))


def _diagnose(spec: SourceSpec, layout: CsvLayout, columns: list[str], exc: Exception) -> IngestError:
    """The fast parse failed: find the first cell that is not a number (or not a date-time), to name it."""
    import polars as pl

    layout.reset()
    try:
        text = pl.read_csv(layout.source, infer_schema=False, truncate_ragged_lines=True,
                           new_columns=[n.strip() for n in layout.names],
                           skip_rows_after_header=int(spec.units_row), **_options(spec)).select(columns)
    except pl.exceptions.PolarsError:
        return IngestError(f"cannot be parsed as CSV: {first_line(exc)}")
    for column in columns:
        cells = text[column].str.strip_chars()
        if column == spec.time.strip() and layout.time_kind.startswith("datetime"):
            parsed = text.select(_stamps(pl.col(column), spec, layout.time_kind, strict=False)).to_series()
            what, hint = "a date-time", "Check time_format."
        else:
            parsed = (cells.str.replace(",", ".", literal=True) if spec.decimal == "," else cells).cast(
                pl.Int64 if column == spec.time.strip() and layout.time_kind == "int" else pl.Float64, strict=False)
            what, hint = "a number", None
        bad = parsed.is_null() & cells.is_not_null()
        if bad.any():
            row = int(bad.arg_max())
            value = text[column][row]
            if what == "a number" and spec.decimal == "." and _DECIMAL_COMMA.match(value.strip()):
                hint = "Set decimal = ','."
            return IngestError(f"has a cell that is not {what} at data row {row + 1}: {value!r}",
                               column=column, row=row + 1, value=value, hint=hint)
    return IngestError(f"cannot be parsed as CSV: {first_line(exc)}")


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as fh:
        fh.seek(-1, 2)
        return fh.read(1) in (b"\n", b"\r")


def _check_nulls(scan, n: int, csv: Path, conversions: list, spec: SourceSpec, *, none: bool) -> None:
    """Empty cells and a cut-off last line come out of the parse as nulls: name the first.

    ``scan()`` gives the parse of ``n`` rows (a polars LazyFrame), which is looked at only when
    ``none`` (it is known to hold no null) is false.
    """
    import polars as pl

    if n == 0:
        raise IngestError("has a header but no data rows")
    if none:
        return
    frame = scan()
    counts = frame.select(pl.all().null_count()).collect().row(0, named=True)
    if not any(counts.values()):
        return
    names = {"time_s": spec.time, **{name: raw for raw, name, _, _ in conversions}}
    for name, raw in names.items():
        if counts.get(name):
            first = (frame.with_row_index("row").filter(pl.col(name).is_null())
                     .select("row").head(1).collect().item())
            last = first + 1 == n
            why = ("the file ends in the middle of a line (it looks truncated)" if last and not _ends_with_newline(csv)
                   else "the cell is empty")
            raise IngestError(f"has no value at data row {first + 1}: {why}", column=raw, row=first + 1)
