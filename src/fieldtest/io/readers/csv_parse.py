"""The parse of a CSV source whose layout :func:`~fieldtest.io.readers.csv.open_csv` has read.

:func:`stream` parses the file in one pass of bounded memory straight into the ingest Parquet
file; for logs whose columns fit the hand-off between stages, :func:`parse` parses it into
memory (the same parse, errors and checks), and the store writes the table behind the stage.
A failed parse is diagnosed by a second, slower pass that names the cell.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fieldtest.errors import IngestError
from fieldtest.io.readers.base import first_line, interruptibly
from fieldtest.io.readers.csv import (
    DECIMAL_COMMA,
    HEAD_BYTES,
    CsvLayout,
    parsed_stamps,
    polars_options,
    time_expression,
)
from fieldtest.io.runconfig import SourceSpec


def _frame(spec: SourceSpec, layout: CsvLayout, conversions: list[tuple[str, str, float, float]]):
    """The parse as a polars LazyFrame (``time_s``, then the converted columns), and the raw columns it reads."""
    import polars as pl

    stripped = {n.strip(): n for n in layout.names}
    time_name = spec.time.strip()
    columns = list(dict.fromkeys([time_name, *(c[0].strip() for c in conversions)]))
    schema = {c: pl.Float64 for c in columns}
    schema[time_name] = {"int": pl.Int64, "float": pl.Float64}.get(layout.time_kind, pl.String)
    time_expr, _ = time_expression(spec, layout)
    options = polars_options(spec)
    if spec.comment and spec.comment.isascii() and isinstance(layout.source, Path) \
            and not _holds(layout.source, spec.comment.encode()):
        options["comment_prefix"] = None  # no line can start with it: polars parses faster without
    layout.reset()
    lf = pl.scan_csv(layout.source, schema_overrides=schema, infer_schema=False,
                     new_columns=list(stripped), skip_rows_after_header=int(spec.units_row), **options)
    lf = (lf.filter(~pl.all_horizontal([pl.col(c).is_null() for c in columns]))  # blank lines
          .select(time_expr.alias("time_s"),
                  *[(pl.col(raw.strip()) * scale + offset).alias(name) for raw, name, scale, offset in conversions]))
    return lf, columns


def _holds(path: Path, byte: bytes) -> bool:
    """Whether a file holds ``byte`` anywhere.

    A search for one byte runs at memory speed (30 ms for the hour's 150 MB wheelset log), where
    polars' look for a comment character at the start of every line costs its parse 0.17 s.
    """
    buf = bytearray(8 << 20)
    with path.open("rb", buffering=0) as fh:
        while size := fh.readinto(buf):
            if buf.find(byte, 0, size) >= 0:
                return True
    return False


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
            raise _diagnose(path, spec, layout, columns, exc) from exc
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
        raise _diagnose(path, spec, layout, columns, exc) from exc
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
        head = fh.read(HEAD_BYTES)
    lines = max(head.count(b"\n"), 1)
    rows = path.stat().st_size * lines / max(len(head), 1)
    return int(rows * 8 * (1 + len(spec.channels)))


def _diagnose(path: Path, spec: SourceSpec, layout: CsvLayout, columns: list[str], exc: Exception) -> IngestError:
    """The fast parse failed: find the first cell that is not a number (or not a date-time), to name it."""
    import polars as pl

    layout.reset()
    try:
        text = pl.read_csv(layout.source, infer_schema=False, truncate_ragged_lines=True,
                           new_columns=[n.strip() for n in layout.names],
                           skip_rows_after_header=int(spec.units_row), **polars_options(spec)).select(columns)
    except pl.exceptions.PolarsError:
        return IngestError(f"cannot be parsed as CSV: {first_line(exc)}")
    for column in columns:
        cells = text[column].str.strip_chars()
        if column == spec.time.strip() and layout.time_kind.startswith("datetime"):
            parsed = text.select(parsed_stamps(pl.col(column), spec, layout.time_kind, strict=False)).to_series()
            what, hint = "a date-time", "Check time_format."
        else:
            parsed = (cells.str.replace(",", ".", literal=True) if spec.decimal == "," else cells).cast(
                pl.Int64 if column == spec.time.strip() and layout.time_kind == "int" else pl.Float64, strict=False)
            what, hint = "a number", None
        bad = parsed.is_null() & cells.is_not_null()
        if bad.any():
            row = int(bad.arg_max())
            value = text[column][row]
            cut = ""
            if row + 1 == text.height and not _ends_with_newline(path):
                cut, hint = f"; {TRUNCATED}", TRUNCATED_HINT
            elif what == "a number" and spec.decimal == "." and DECIMAL_COMMA.match(value.strip()):
                hint = "Set decimal = ','."
            return IngestError(f"has a cell that is not {what} at data row {row + 1}: {value!r}{cut}",
                               column=column, row=row + 1, value=value, hint=hint)
    return IngestError(f"cannot be parsed as CSV: {first_line(exc)}")


TRUNCATED = "the file ends in the middle of a line (it looks truncated)"
TRUNCATED_HINT = "Was it copied while the logger was still writing it? Copy the whole file again."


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
            cut = first + 1 == n and not _ends_with_newline(csv)
            raise IngestError(f"has no value at data row {first + 1}: {TRUNCATED if cut else 'the cell is empty'}",
                              column=raw, row=first + 1, hint=TRUNCATED_HINT if cut else None)
