"""Parquet: a numeric or ``timestamp[*]`` time column and numeric channels."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from fieldtest.errors import IngestError
from fieldtest.io.arrow import column_array
from fieldtest.io.readers.base import (
    RawSource,
    Wanted,
    first_line,
    interruptibly,
    missing_column,
    numeric_time,
    seconds_from_stamps,
)
from fieldtest.io.runconfig import SourceSpec


def read(path: Path, spec: SourceSpec, wanted: list[Wanted], scratch: Path | None) -> RawSource:
    """Read the time column and ``wanted`` columns of a Parquet file (pyarrow needs no ``scratch``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except (pa.ArrowException, OSError) as exc:
        raise IngestError(f"is not a readable Parquet file: {first_line(exc)}") from exc
    columns = list(dict.fromkeys([spec.time, *(w.column for w in wanted)]))
    for column in columns:
        if column not in schema.names:
            raise missing_column(column, schema.names)

    def read_columns():
        # not pq.read_table, whose dataset layer imports pandas (a third of a second; so would to_numpy)
        with pq.ParquetFile(path) as file:
            return file.read(columns=columns)

    try:
        table = interruptibly(read_columns)
    except (pa.ArrowException, OSError) as exc:
        raise IngestError(f"is a corrupt Parquet file: {first_line(exc)}") from exc

    time_col = table.column(spec.time)
    start = None
    if pa.types.is_timestamp(time_col.type):
        if time_col.null_count:
            raise IngestError(f"time has {time_col.null_count} empty value(s)", column=spec.time)
        time, start = seconds_from_stamps(column_array(time_col), column=spec.time)
        if time_col.type.tz:  # stored as UTC instants, labelled with a zone
            start = start.replace(tzinfo=dt.UTC)
    elif pa.types.is_floating(time_col.type) or pa.types.is_integer(time_col.type):
        time, start = numeric_time(column_array(time_col), unit=spec.time_unit, column=spec.time)
    else:
        raise IngestError(f"holds {time_col.type}, neither numbers nor timestamps", column=spec.time,
                          hint="The time column must be seconds (or time_unit) or a timestamp.")

    arrays, dtypes = {}, {}
    for column in (c for c in columns if c != spec.time):
        col = table.column(column)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise IngestError(f"holds {col.type}, not numbers", column=column)
        arrays[column] = column_array(col).astype(np.float64)
        dtypes[column] = str(col.type)
        if np.isnan(arrays[column]).all():
            raise IngestError("holds no values (all null)", column=column)
    return RawSource(time=time, columns=arrays, start=start, dtypes=dtypes)
