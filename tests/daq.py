"""Run folders in the layouts real acquisition systems write, for the reader tests."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import tomli_w

RATE_HZ = 260.0
START = dt.datetime(2016, 5, 12, 14, 3, 11, 250000)


def posture_signals(duration_s: float = 10.0, rate_hz: float = RATE_HZ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time in s, roll in deg, lateral in m): two sines with known values at every sample."""
    t = np.arange(int(round(duration_s * rate_hz))) / rate_hz
    return t, 1.5 * np.sin(2 * np.pi * 0.59 * t), 0.03 * np.sin(2 * np.pi * 0.59 * t + 0.4)


def write_run(folder: Path, sources: dict[str, dict], **run) -> Path:
    """A run folder with a run.toml holding ``sources`` (each a run.toml source table)."""
    folder.mkdir(parents=True, exist_ok=True)
    doc = {"run_id": folder.name, "leeward_side": "right", **run, "sources": sources}
    (folder / "run.toml").write_text(tomli_w.dumps(doc), encoding="utf-8")
    return folder


def ingest(run: Path, out: Path) -> tuple[object, dict]:
    """Run the ingest stage; the outcome and, when it is ok, every source's (columns, metadata)."""
    from fieldtest.io.tables import read_table
    from fieldtest.runner.run import process_run

    outcome = process_run(run, out, stages=("ingest",))
    tables = {}
    if outcome.ok:
        for path in sorted((out / run.name / "ingest").glob("*.parquet")):
            tables[path.stem] = read_table(path)
    return outcome, tables


def error_of(outcome) -> str:
    assert not outcome.ok, "the run should have failed"
    return outcome.errors[0]["message"]


def nptdms_data(name: str) -> Path:
    """One of the TDMS files npTDMS ships with its tests (written by LabVIEW, DAQmx, SignalExpress)."""
    import nptdms
    import pytest

    path = Path(nptdms.__file__).parent / "test" / "data" / name
    if not path.is_file():
        pytest.skip(f"this npTDMS build does not ship {name}")
    return path
