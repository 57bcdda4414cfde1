"""CSV and text exports (catman, Dewesoft, DIAdem, imc, loggers' own): their layout.

The layout is read first (:func:`open_csv`): metadata lines, the header, an optional units
row, the first data row and the kind of its time cell. Then :mod:`~fieldtest.io.readers.csv_parse`
parses the file. ``skip_rows`` counts physical lines before the header, whatever they start
with; comment lines elsewhere are dropped, and so are blank lines.
"""

from __future__ import annotations

import codecs
import datetime as dt
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

from fieldtest.errors import IngestError
from fieldtest.io.readers.base import (
    EPOCH_MIN_S,
    TIME_UNITS,
    check_file,
    epoch,
    first_line,
    missing_column,
)
from fieldtest.io.runconfig import SourceSpec

#: A number as text exports write one (either decimal mark); ``fieldtest init`` sniffs with these too.
NUMBER = re.compile(r"^[+-]?(\d+([.,]\d*)?|[.,]\d+)([eE][+-]?\d+)?$")
INTEGER = re.compile(r"^[+-]?\d+$")
DECIMAL_COMMA = re.compile(r"^[+-]?\d*,\d+([eE][+-]?\d+)?$")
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


def polars_options(spec: SourceSpec) -> dict:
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
        head = fh.read(HEAD_BYTES)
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
    options = {**polars_options(spec), "encoding": "utf8-lossy"}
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
    _, layout.start = time_expression(spec, layout)
    return layout


#: Bytes of a CSV file's head read for its layout: metadata lines, header, units row, first rows.
HEAD_BYTES = 65536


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
        cut = head if len(head) < HEAD_BYTES else head[: head.rfind(b"\n") + 1]  # a short file is all head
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
        if spec.decimal == "." and DECIMAL_COMMA.match(cell):
            raise IngestError(f"has a decimal comma in its first time cell {cell!r}", column=spec.time,
                              hint="Set decimal = ','.")
        return "int" if INTEGER.match(cell) and spec.time_unit != "s" else "float"
    try:
        stamp = dt.datetime.fromisoformat(cell)
    except ValueError:
        raise IngestError(f"has a first time cell {cell!r} that is neither a number nor an ISO 8601 date-time",
                          column=spec.time, row=1, value=cell,
                          hint="Set time_format to its strftime pattern, for example '%d.%m.%Y %H:%M:%S.%f'.") from None
    return "datetime" if stamp.tzinfo is None else "datetime-aware"


def parsed_stamps(col, spec: SourceSpec, kind: str, *, strict: bool = True):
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



def time_expression(spec: SourceSpec, layout: CsvLayout):
    """The polars expression that turns the time column into seconds, and the source's start stamp."""
    import polars as pl

    col = pl.col(spec.time.strip())
    factor = TIME_UNITS[spec.time_unit]
    if layout.time_kind.startswith("datetime"):
        stamps = parsed_stamps(col, spec, layout.time_kind)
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
