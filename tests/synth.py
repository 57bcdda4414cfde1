"""Tiny synthetic runs with known answers, for tests that do not need the full simulator."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from fieldtest.io.writers import SourceData, write_run

P_STATIC_N = 70_000.0


def simple_sources(*, duration_s: float = 20.0, rate_hz: float = 260.0, C: float = 0.13, E: float = 1.8,
                   j: float = 0.01, f_hz: float = 0.59, seed: int = 0,
                   start: dt.datetime = dt.datetime(2016, 5, 12, 14, 3, 11, 250000)) -> dict[str, SourceData]:
    """A wheelset and a posture source sharing one clock, with D = C·roll + E·lateral + j exactly."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    roll = 1.5 * np.sin(2 * np.pi * f_hz * t) + 0.05 * rng.standard_normal(t.size)
    lateral = 0.03 * np.sin(2 * np.pi * f_hz * t + 0.4)
    D = C * roll + E * lateral + j
    wheelset = SourceData(t, {"P_left": P_STATIC_N * (1 - D), "P_right": P_STATIC_N * (1 + D)}, start=start)
    posture = SourceData(t.copy(), {"roll": roll, "lateral": lateral}, start=start)
    return {"wheelset": wheelset, "posture": posture}


def write_simple_run(folder: Path, fmt: str = "csv", **kwargs) -> Path:
    """Write :func:`simple_sources` as a run folder in ``fmt``."""
    return write_run(folder, simple_sources(**kwargs), fmt=fmt, vehicle="crh2-paper", run_id=folder.name)


def csv_to_table(path: Path, spec, conversions: list[tuple[str, str, float, float]] | None = None) -> dict:
    """Stream a CSV source into Parquet as ingest does (layout first, then the parse) and read it back."""
    from fieldtest.io.readers import csv, csv_parse
    from fieldtest.io.tables import read_table

    if conversions is None:
        conversions = [(c.column, c.column.strip(), 1.0, 0.0) for c in spec.channels.values()]
    target = path.with_suffix(".parquet")
    layout = csv.open_csv(path, spec)
    csv_parse.stream(path, spec, layout, conversions=conversions, target=target, metadata={})
    return read_table(target)[0]


def read_binary(path: Path, spec):
    """Read a binary source's channels as ingest does (every channel of the spec, in order)."""
    from fieldtest.io.readers import Wanted, read_source

    wanted = list(dict.fromkeys(Wanted(c.column, c.group) for c in spec.channels.values()))
    return read_source(path, spec, wanted, source="posture")
