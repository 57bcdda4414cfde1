from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from synth import write_simple_run

from fieldtest.core.timebase import check_time
from fieldtest.errors import IngestError
from fieldtest.io.store import atomic_file, write_json
from fieldtest.io.tables import read_table, write_table
from fieldtest.runner.run import process_run


def test_interrupted_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "x.json"
    write_json(target, {"v": 1})
    with pytest.raises(RuntimeError, match="boom"), atomic_file(target) as fh:
        fh.write(b'{"v": 2, "half')
        raise RuntimeError("boom")
    assert json.loads(target.read_text()) == {"v": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_parquet_artefact_keeps_units_and_provenance(tmp_path):
    write_table(tmp_path / "t.parquet", {"time_s": np.arange(3.0), "roll_deg": np.ones(3)},
                {"units": {"roll_deg": "deg"}, "provenance": {"input_sha256": "sha256:ab"}})
    arrays, meta = read_table(tmp_path / "t.parquet")
    assert meta["units"]["roll_deg"] == "deg" and meta["provenance"]["input_sha256"] == "sha256:ab"
    np.testing.assert_array_equal(arrays["roll_deg"], 1.0)


def test_nan_is_written_as_null(tmp_path):
    write_json(tmp_path / "r.json", {"x": float("nan"), "y": [1.0, float("inf")]})
    assert json.loads((tmp_path / "r.json").read_text()) == {"x": None, "y": [1.0, None]}


def test_rate_and_gaps_are_measured():
    rate = 259.3
    t = np.arange(2000) / rate
    t = np.delete(t, np.r_[500:520, 1500:1503])  # tracking lost twice
    tb = check_time(t)
    assert tb.rate_hz == pytest.approx(rate, rel=1e-9)
    assert tb.rate_deviation == pytest.approx(rate / 260 - 1)
    assert [g.missing_samples for g in tb.gaps] == [20, 3]
    assert tb.gaps[0].start_s == pytest.approx(499 / rate)


@pytest.mark.parametrize(("rate", "resolution"), [(30.0, 1e-3), (29.97, 1e-3), (260.0, 1e-3), (260.0, 1e-4)])
def test_rate_of_stamps_rounded_to_a_coarse_resolution(rate, resolution):
    """A camera at 30 fps stamped in whole milliseconds steps 33, 33, 34 ms: the rate is 30 Hz, not 30.3 Hz
    (the median step's), and a 260 Hz log stamped in milliseconds is not 250 Hz."""
    t = np.round((1000.0 + np.arange(int(120 * rate)) / rate) / resolution) * resolution
    t = np.delete(t, np.r_[1000:1010])  # and a gap, which the rate leaves out
    tb = check_time(t)
    assert tb.rate_hz == pytest.approx(rate, rel=2e-4)
    assert [g.missing_samples for g in tb.gaps] == [10]


@pytest.mark.parametrize("t, match", [
    ([0.0], "at least 2"),
    ([0.0, np.nan, 1.0], "not a finite number at data row 2"),
    ([0.0, 1.0, 1.0, 2.0], "it repeats at data row 3"),
])
def test_bad_time_columns(t, match):
    with pytest.raises(IngestError, match=match):
        check_time(np.array(t))


def test_ingest_records_quality_and_warns(tmp_path):
    run = write_simple_run(tmp_path / "raw" / "R01", "csv", duration_s=4.0, rate_hz=250.0)
    outcome = process_run(run, tmp_path / "out")
    assert outcome.ok
    summary = json.loads((tmp_path / "out" / "R01" / "ingest" / "summary.json").read_text())
    assert summary["results"]["quality"]["posture"]["timebase"]["rate_hz"] == pytest.approx(250.0)
    assert any("measured sample rate 250.00 Hz is -3.8% off the nominal 260 Hz" in w for w in outcome.warnings)


def test_a_killed_writes_temporary_file_goes_with_the_next_write(tmp_path):
    from fieldtest.io.store import write_bytes

    target = tmp_path / "results.json"
    stale = tmp_path / ".results.json.k1ll3d.tmp.json"
    stale.write_bytes(b"half")
    other = tmp_path / ".report.pdf.abc.tmp.pdf"  # another file's: not this write's to remove
    other.write_bytes(b"x")
    write_bytes(target, b"{}")
    assert target.read_bytes() == b"{}"
    assert not stale.exists() and other.exists()


def test_remove_temporaries_takes_only_temporary_files(tmp_path):
    from fieldtest.io.store import remove_temporaries, write_bytes

    (tmp_path / "R01" / "sync").mkdir(parents=True)
    killed = [tmp_path / "R01" / ".results.json.k1ll3d.tmp.json",
              tmp_path / "R01" / "sync" / ".posture.parquet.x_9z.tmp.parquet"]
    kept = [tmp_path / ".fieldtest-out.lock", tmp_path / "R01" / "results.json",
            tmp_path / "R01" / "sync" / "posture.parquet"]
    for path in kept:
        write_bytes(path, b"whole")
    for path in killed:
        path.write_bytes(b"half")
    scratch = tmp_path / "R01" / ".report.pdf.q7w2.tmp"  # a PDF's typesetting folder, killed
    (scratch / "figures").mkdir(parents=True)
    (scratch / "figures" / "figure-0.svg").write_bytes(b"<svg/>")
    killed.append(scratch)
    assert sorted(remove_temporaries(tmp_path)) == sorted(killed)
    assert all(p.exists() for p in kept) and not any(p.exists() for p in killed)
    assert remove_temporaries(tmp_path / "not-there") == []


def test_a_written_table_is_handed_on_from_memory_exactly_as_the_file_reads(tmp_path):
    import os

    from fieldtest.io import tables

    path = tmp_path / "sync" / "aligned.parquet"
    cols = {"time_s": np.arange(1000) / 260.0, "valid": np.arange(1000) % 7 != 0,
            "roll_deg": np.float32(np.linspace(0, 1, 1000)), "n": np.arange(1000, dtype=np.int16)}
    tables.write_table(path, cols, {"grid_rate_hz": np.float64(260.0), "gap": float("nan"), "units": {"roll": "deg"}})
    held, held_meta = tables.read_table(path, ["valid", "roll_deg", "n"])
    assert tables.HELD.get(path, None) is not None  # from memory
    tables.read_table(path)[0].pop("valid")  # a caller's dict is its own
    assert "valid" in tables.read_table(path)[0]
    tables.HELD.entries.clear()
    disk, disk_meta = tables.read_table(path, ["valid", "roll_deg", "n"])
    assert held_meta == disk_meta == {"grid_rate_hz": 260.0, "gap": None, "units": {"roll": "deg"}}
    for name in disk:
        assert held[name].dtype == disk[name].dtype and np.array_equal(held[name], disk[name])
        assert not held[name].flags.writeable  # a stage cannot change what the next one reads
    # a file changed since (another process, or a re-run) is read from disk, never the stale copy
    tables.write_table(path, cols, {"a": 1})
    os.utime(path, ns=(1, 1))
    assert tables.HELD.get(path, None) is None
    tables.write_table(path, cols, {"a": 1})
    tables.HELD.forget(tmp_path)  # a finished run's tables go
    assert tables.HELD.get(path, None) is None
    # the hand-off holds no more than its budget
    small = tables._Held(budget_bytes=10_000)
    small.put(path, {"x": np.zeros(1000)}, {})
    assert small.get(path, None) is not None
    small.put(tmp_path / "sync" / "aligned.parquet", {"x": np.zeros(2000)}, {})
    assert small.entries == {}


def test_a_table_of_several_blocks_is_handed_on_while_it_fits_the_budget(tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    from fieldtest.io import tables
    from fieldtest.io.blocks import TableReader, TableWriter

    rng = np.random.default_rng(0)
    blocks = [{"time_s": np.arange(a, a + 500) / 260.0, "valid": rng.random(500) > 0.1,
               "D": rng.standard_normal(500)} for a in range(0, 1500, 500)]
    path = tmp_path / "filter" / "filtered.parquet"
    with TableWriter(path, {"grid_rate_hz": 260.0}) as writer:
        for block in blocks:
            writer.write(block)
    assert pq.ParquetFile(path).metadata.num_row_groups == 3
    assert tables.HELD.get(path, None) is not None
    reader = TableReader(path)
    from_memory = reader.read(["valid", "D"], 400, 1100)
    tables.HELD.entries.clear()
    from_file = reader.read(["valid", "D"], 400, 1100)
    for name in from_file:
        assert from_memory[name].dtype == from_file[name].dtype
        np.testing.assert_array_equal(from_memory[name], from_file[name])
    np.testing.assert_array_equal(from_file["D"], np.concatenate([b["D"] for b in blocks])[400:1100])
    # a table larger than the hand-off's budget is read back from its file
    monkeypatch.setattr(tables.HELD, "budget_bytes", 20_000)
    with TableWriter(path, {"grid_rate_hz": 260.0}) as writer:
        for block in blocks:
            writer.write(block)
    assert tables.HELD.get(path, None) is None
    assert reader.read(["D"], 0, 10)["D"].size == 10


def _blocks_of(rows: int, n: int):
    rng = np.random.default_rng(1)
    return [{"time_s": np.arange(k * rows, (k + 1) * rows) / 260.0, "D": rng.standard_normal(rows)} for k in range(n)]


def test_a_table_in_blocks_goes_to_the_disk_while_it_is_written_and_is_fsynced_whole_at_close(tmp_path, monkeypatch):
    """A table too long to hand on in memory goes to its file block by block: the blocks written so
    far are fsynced on the fsync thread as the next ones are computed, so the fsync that closes the
    table waits for its last blocks only; that one still comes, on the writing thread, of the
    complete file, before it takes the table's name."""
    import os
    import threading
    import time

    from fieldtest.io import tables
    from fieldtest.io.blocks import TableWriter

    monkeypatch.setattr(tables.HELD, "budget_bytes", 100_000)  # a day's log, at this test's scale

    fsyncs, real = [], os.fsync

    def fsync(fd):
        fsyncs.append((threading.current_thread().name, os.fstat(fd).st_size))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    path = tmp_path / "sync" / "aligned.parquet"
    with TableWriter(path, {}) as writer:
        for block in _blocks_of(50_000, 4):
            writer.write(block)
            time.sleep(0.05)  # the stage computing its next block
        assert not path.exists()
    behind = [size for name, size in fsyncs if name.startswith("fieldtest-fsync")]
    assert behind and 0 < behind[0] < path.stat().st_size
    assert fsyncs[-1] == (threading.main_thread().name, path.stat().st_size)


def test_a_disk_error_of_a_block_written_behind_fails_the_table_and_leaves_no_file(tmp_path, monkeypatch):
    import errno
    import os
    import threading

    from fieldtest.io import tables
    from fieldtest.io.blocks import TableWriter

    monkeypatch.setattr(tables.HELD, "budget_bytes", 100_000)  # written block by block
    real = os.fsync

    def fsync(fd):
        if threading.current_thread().name.startswith("fieldtest-fsync"):
            raise OSError(errno.EIO, "Input/output error")
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    path = tmp_path / "filter" / "filtered.parquet"
    with pytest.raises(OSError, match="Input/output error"), TableWriter(path, {}) as writer:
        for block in _blocks_of(20_000, 3):
            writer.write(block)
    assert list(path.parent.iterdir()) == []


def _parquet_reads(monkeypatch) -> list[tuple[str, str]]:
    """``(file name, how)`` of every Parquet data read from here on: ``whole`` or ``row groups``."""
    import pyarrow.parquet as pq

    reads: list[tuple[str, str]] = []
    init, read, read_row_groups = pq.ParquetFile.__init__, pq.ParquetFile.read, pq.ParquetFile.read_row_groups

    def tracked_init(self, source, *args, **kwargs):
        self._fieldtest_name = Path(str(source)).name
        init(self, source, *args, **kwargs)

    def tracked_read(self, *args, **kwargs):
        reads.append((self._fieldtest_name, "whole"))
        return read(self, *args, **kwargs)

    def tracked_row_groups(self, *args, **kwargs):
        reads.append((self._fieldtest_name, "row groups"))
        return read_row_groups(self, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetFile, "__init__", tracked_init)
    monkeypatch.setattr(pq.ParquetFile, "read", tracked_read)
    monkeypatch.setattr(pq.ParquetFile, "read_row_groups", tracked_row_groups)
    return reads


def test_csv_sources_that_fit_are_parsed_into_memory_and_longer_ones_are_streamed_and_read_back(tmp_path,
                                                                                                  monkeypatch):
    """CSV logs whose columns together fit the hand-off are parsed into memory: ingest's checks and
    sync read nothing of them from disk. Beyond the budget (both tables together) polars streams
    them into ingest's Parquet files, and the checks and sync read them back in blocks. The
    aligned table is the same byte for byte."""
    from fieldtest.io import tables

    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=30.0)
    ingested = {"wheelset.parquet", "posture.parquet"}
    reads = _parquet_reads(monkeypatch)
    assert not process_run(run, tmp_path / "held", stages=("ingest", "sync")).errors
    assert [r for r in reads if r[0] in ingested] == []

    # all or none: each table alone fits this budget, the two together do not
    sizes = [sum(a.nbytes for a in read_table(tmp_path / "held" / "R1" / "ingest" / n)[0].values()) for n in ingested]
    for folder, budget in (("apart", max(sizes)), ("spilled", 10_000)):
        reads.clear()
        monkeypatch.setattr(tables.HELD, "budget_bytes", budget)
        assert not process_run(run, tmp_path / folder, stages=("ingest", "sync")).errors
        assert {r for r in reads if r[0] in ingested} == {("posture.parquet", "row groups"),
                                                          ("wheelset.parquet", "row groups")}, folder
        for name in ("aligned.parquet", "clock.json"):
            held, other = (tmp_path / d / "R1" / "sync" / name for d in ("held", folder))
            assert held.read_bytes() == other.read_bytes(), (folder, name)  # the same result either way


def test_hold_takes_only_tables_it_can_size_within_the_budget(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from fieldtest.io import tables

    numbers, text = tmp_path / "numbers.parquet", tmp_path / "text.parquet"
    pq.write_table(pa.table({"time_s": np.arange(100.0), "ok": np.arange(100) % 2 == 0}), numbers)
    pq.write_table(pa.table({"time_s": np.arange(100.0), "note": ["x"] * 100}), text)
    tables.hold([numbers, text])  # a text column has no size in the metadata: neither is held
    assert tables.HELD.get(numbers, None) is None and tables.HELD.get(text, None) is None
    tables.hold([numbers])
    held, _ = tables.HELD.get(numbers, None)
    assert held["ok"].dtype == bool and not held["time_s"].flags.writeable
    tables.HELD.entries.clear()


@pytest.mark.parametrize("values", [np.linspace(0, 1, 7), np.float32([1.5, np.nan, -2]), np.arange(5, dtype=np.int16),
                                    np.array([True, False, True, True, False, False, True, True, True]),
                                    np.arange(10.0)[::2], np.arange(0, 5_000, 1000).astype("datetime64[us]"),
                                    np.array(["2026-12-23T10:00:00.000000001", "1969-12-31T23:59:59"],
                                             "datetime64[ns]")])
def test_arrow_tables_and_columns_round_trip_as_pyarrow_makes_them(values):
    import pyarrow as pa

    from fieldtest.io.arrow import arrow_table, column_array

    ours, theirs = arrow_table({"x": values}), pa.table({"x": values})
    assert ours.schema == theirs.schema and ours.column("x").null_count == theirs.column("x").null_count == 0
    np.testing.assert_array_equal(ours.column("x").to_numpy(), theirs.column("x").to_numpy())  # NaN is NaN
    chunk = ours.column("x").chunk(0)
    two_chunks = pa.chunked_array([chunk, chunk])
    sliced = pa.chunked_array([chunk.slice(1), chunk.slice(3, 2), chunk.slice(0, 0)])  # chunks that start mid-byte
    for column in (ours.column("x"), two_chunks, sliced):
        got, want = column_array(column), column.to_numpy()
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


def test_a_zoned_time_stamp_column_comes_out_as_its_utc_counts_as_pyarrow_gives_them():
    import pyarrow as pa

    from fieldtest.io.arrow import column_array

    stamps = np.array(["2026-03-29T00:30", "2026-03-29T01:30", "2026-03-29T02:30"], "datetime64[ms]")
    chunk = pa.array(stamps.astype(np.int64), pa.int64()).view(pa.timestamp("ms", tz="Europe/Berlin"))
    column = pa.chunked_array([chunk.slice(1), chunk.slice(0, 1)])
    got, want = column_array(column), column.to_numpy()
    assert got.dtype == want.dtype == np.dtype("datetime64[ms]")
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, stamps[[1, 2, 0]])


def test_a_unit_conversion_leaves_dask_unimported_and_importable():
    """Where dask is installed, importing pint imports it (0.3-0.4 s with jinja2, yaml and toolz);
    fieldtest's units import pint without it, and dask still imports afterwards. A process that
    has dask already (a Dask worker) gives pint dask as it is."""
    import subprocess
    import sys

    pytest.importorskip("dask")
    alone = ("import sys; from fieldtest.io.units import signal_conversion; "
             "print(round(signal_conversion('roll', 'rad')[0], 6), 'dask' in sys.modules); "
             "import dask, pint.compat; print(dask.__name__, pint.compat.HAS_DASK)")
    done = subprocess.run([sys.executable, "-c", alone], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["57.29578", "False", "dask", "False"], done.stderr
    worker = ("import dask; from fieldtest.io.units import registry; registry(); "
              "import pint.compat; print(pint.compat.HAS_DASK)")
    done = subprocess.run([sys.executable, "-c", worker], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["True"], done.stderr


@pytest.mark.parametrize("fmt", ["csv", "parquet", "tdms", "mdf4"])
def test_an_ingested_source_is_handed_on_exactly_as_its_file_reads(tmp_path, fmt):
    """Ingest hands its tables to sync from memory (a binary source's arrays as the stage made them,
    without a copy): the same dtypes and numbers as the file, read-only and contiguous."""
    from fieldtest.io import tables

    run = write_simple_run(tmp_path / "raw", fmt=fmt)
    outcome = process_run(run, tmp_path / "out", stages=("ingest",), keep_tables=True)
    assert outcome.status == "ok", outcome.errors
    paths = sorted((tmp_path / "out").glob("*/ingest/*.parquet"))
    assert [p.name for p in paths] == ["posture.parquet", "wheelset.parquet"]
    try:
        held = {p: tables.HELD.get(p, None) for p in paths}
        tables.HELD.entries.clear()
        for path in paths:
            assert held[path] is not None, path
            disk, meta = read_table(path)
            assert sorted(held[path][0]) == sorted(disk) and held[path][1] == meta
            for name, values in held[path][0].items():
                assert values.dtype == disk[name].dtype and np.array_equal(values, disk[name]), (path.name, name)
                assert not values.flags.writeable and values.flags.c_contiguous
    finally:
        tables.HELD.entries.clear()


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_a_run_imports_neither_pandas_nor_pyarrow_compute(tmp_path, fmt):
    """pyarrow's pa.table, pq.read_table and to_numpy import pandas (a quarter of a second), and a cast of
    its booleans pyarrow.compute (a tenth); fieldtest goes around them, for a CSV and a Parquet source."""
    import subprocess
    import sys

    run = write_simple_run(tmp_path / "raw", fmt=fmt)
    code = ("import sys; from pathlib import Path; from fieldtest.runner.run import process_run; "
            f"o = process_run(Path({str(run)!r}), Path({str(tmp_path / 'out')!r})); "
            "assert o.status == 'ok', o; print('pandas' in sys.modules, 'pyarrow.compute' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False False", done.stderr


def test_a_table_in_blocks_never_keeps_copies_beyond_the_hand_offs_budget(tmp_path, monkeypatch):
    """The block that would take the copies past the budget is not copied: the copies so far go to
    the file, and so does every block after them."""
    from fieldtest.io import blocks as blocks_module
    from fieldtest.io import tables
    from fieldtest.io.blocks import TableWriter

    blocks = _blocks_of(1000, 6)  # 16 kB per block
    monkeypatch.setattr(tables.HELD, "budget_bytes", 40_000)
    copied, as_read = [], blocks_module.as_read
    monkeypatch.setattr(blocks_module, "as_read", lambda t: copied.append(t.num_rows) or as_read(t))
    path = tmp_path / "fit" / "predicted.parquet"
    with TableWriter(path, {}) as writer:
        for block in blocks:
            writer.write(block)
    assert copied == [1000, 1000]  # 32 kB kept at most; the third block would have made it 48 kB
    assert tables.HELD.get(path, None) is None
    np.testing.assert_array_equal(read_table(path)[0]["D"], np.concatenate([b["D"] for b in blocks]))
