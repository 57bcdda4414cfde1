"""Tables written behind the stages (fieldtest.io.behind): the next stage computes while a
stage's tables go to the disk, and a stage counts as done only once they are all there."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import threading

import numpy as np
import pytest
from synth import write_simple_run

from fieldtest.io import behind, tables
from fieldtest.io.blocks import TableReader, TableWriter
from fieldtest.io.digest import sha256_file, sha256_now
from fieldtest.runner import registry
from fieldtest.runner.lock import RunLock, verify
from fieldtest.runner.run import process_run


def _columns(n: int = 5000) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    return {"time_s": np.arange(n) / 260.0, "valid": rng.random(n) > 0.1, "D": rng.standard_normal(n)}


@pytest.fixture
def held_back(monkeypatch):
    """The writer thread waits at the start of every table write (of the file named ``gate.only``,
    if set) until ``gate`` is set; ``gate.reached`` is set once a write waits there."""
    gate = threading.Event()
    gate.reached = threading.Event()
    gate.only = None
    real = tables.atomic_file

    def atomic_file(path, **kwargs):
        if threading.current_thread().name.startswith("fieldtest-write") and gate.only in (None, path.name):
            gate.reached.set()
            assert gate.wait(30), "the test never let the write go"
        return real(path, **kwargs)

    monkeypatch.setattr(tables, "atomic_file", atomic_file)
    yield gate
    gate.set()


def test_a_table_written_behind_is_read_before_its_file_is_there_and_is_the_same_file(tmp_path, held_back):
    cols, meta = _columns(), {"grid_rate_hz": 260.0}
    plain = tmp_path / "plain" / "filtered.parquet"
    tables.write_table(plain, cols, meta)  # outside writing_behind: written before the call returns
    path = tmp_path / "behind" / "filtered.parquet"
    with behind.writing_behind():
        tables.write_table(path, cols, meta)
    assert not path.exists() and behind.pending(path)
    arrays, got = tables.read_table(path)  # the next stage reads it from memory meanwhile
    assert got == meta and np.array_equal(arrays["D"], cols["D"]) and np.array_equal(arrays["valid"], cols["valid"])
    reader = TableReader(path)
    assert reader.n_rows == 5000 and reader.meta == meta
    np.testing.assert_array_equal(reader.read(["D"], 100, 200)["D"], cols["D"][100:200])
    held_back.set()
    behind.settle(path)
    assert not behind.pending(path)
    assert path.read_bytes() == plain.read_bytes()
    assert sha256_file(path) == sha256_now(path)  # hashed on the way out, as a write in the stage is
    assert tables.HELD.get(path, None) is not None  # held from now on as the file written


def test_a_reader_that_does_not_hold_a_table_waits_for_its_write(tmp_path, held_back):
    cols = _columns()
    path = tmp_path / "sync" / "aligned.parquet"
    with behind.writing_behind():
        tables.write_table(path, cols, {})
    tables.HELD.forget(tmp_path)  # not held (beyond the budget, say): only the file can answer
    released = []
    timer = threading.Timer(0.3, lambda: (released.append(True), held_back.set()))
    timer.start()
    arrays, _ = tables.read_table(path)
    assert released == [True]
    np.testing.assert_array_equal(arrays["D"], cols["D"])
    timer.join()


def test_a_table_in_blocks_is_written_behind_with_the_row_groups_of_its_blocks(tmp_path, held_back):
    import pyarrow.parquet as pq

    blocks = [{k: v[a:a + 2000] for k, v in _columns().items()} for a in range(0, 5000, 2000)]
    plain, path = tmp_path / "plain.parquet", tmp_path / "behind.parquet"
    for target, behind_ in ((plain, False), (path, True)):
        with behind.writing_behind() if behind_ else contextlib.nullcontext(), TableWriter(target, {}) as w:
            for block in blocks:
                w.write(block)
    assert not path.exists()
    held_back.set()
    behind.settle(path)
    assert [pq.ParquetFile(path).metadata.row_group(i).num_rows for i in range(3)] == [2000, 2000, 1000]
    assert path.read_bytes() == plain.read_bytes()


def test_a_write_behind_that_fails_raises_where_it_is_waited_for_and_leaves_nothing(tmp_path, monkeypatch):
    real = tables.parquet_writer

    def parquet_writer(fh, schema):
        if threading.current_thread().name.startswith("fieldtest-write"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fh, schema)

    monkeypatch.setattr(tables, "parquet_writer", parquet_writer)
    path = tmp_path / "filter" / "filtered.parquet"
    with behind.writing_behind():
        tables.write_table(path, _columns(), {})
    with pytest.raises(OSError, match="No space left"):
        behind.settle(path)
    behind.settle(path)  # raised once, to the stage that wrote it
    assert list(path.parent.iterdir()) == []  # no file, and no temporary file


def _pipeline(**funcs):
    """The calibration stages, with ``funcs`` wrapped around the named stages' functions."""
    return tuple(dataclasses.replace(s, func=funcs[s.name](s.func)) if s.name in funcs else s
                 for s in registry.STAGES)


def test_the_next_stage_computes_while_a_stage_is_written_and_the_stage_is_done_once_it_is(tmp_path, held_back):
    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=20.0)
    root = tmp_path / "out" / "R1"
    seen = {}
    held_back.only = "aligned.parquet"

    def filter_(func):
        def run_filter(ctx, params):
            seen["aligned on disk"] = (root / "sync" / "aligned.parquet").exists()
            seen["stages done"] = sorted(RunLock(root).stages)
            held_back.set()  # from here on the writes go on
            return func(ctx, params)
        return run_filter

    outcome = process_run(run, tmp_path / "out", pipeline=_pipeline(filter=filter_),
                          stages=("ingest", "sync", "filter", "spectrum", "fit"))
    assert outcome.ok, outcome.errors
    # filter ran on the aligned table in memory, before its file was written and before sync counted as done
    assert seen == {"aligned on disk": False, "stages done": ["ingest"]}
    assert sorted(RunLock(root).stages) == ["filter", "fit", "ingest", "spectrum", "sync"]
    assert verify(root) == []  # every artefact is the one its lock record lists
    assert outcome.ran == ["ingest", "sync", "filter", "spectrum", "fit"]
    again = process_run(run, tmp_path / "out", stages=("ingest", "sync", "filter", "spectrum", "fit"))
    assert again.ran == [] and again.skipped == ["ingest", "sync", "filter", "spectrum", "fit"]


def test_a_stage_whose_write_behind_fails_fails_and_the_stage_that_ran_meanwhile_is_not_kept(tmp_path, monkeypatch):
    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=20.0)
    real = tables.parquet_writer

    def parquet_writer(fh, schema):
        if threading.current_thread().name.startswith("fieldtest-write") and "D" in schema.names:
            raise OSError(errno.ENOSPC, "No space left on device")  # the aligned table
        return real(fh, schema)

    monkeypatch.setattr(tables, "parquet_writer", parquet_writer)
    out = tmp_path / "out"
    outcome = process_run(run, out, stages=("ingest", "sync", "filter"))
    assert [e["stage"] for e in outcome.errors] == ["sync"]
    assert "No space left on device" in outcome.errors[0]["message"]
    assert outcome.ran == ["ingest"]
    root = out / "R1"
    assert sorted(RunLock(root).stages) == ["ingest"]
    assert not (root / "sync" / "summary.json").exists() and not (root / "filter" / "summary.json").exists()
    assert not list(root.rglob(".*.tmp*"))
    monkeypatch.setattr(tables, "parquet_writer", real)
    again = process_run(run, out, stages=("ingest", "sync", "filter"))
    assert again.ok and again.ran == ["sync", "filter"]


def test_an_interrupted_command_drops_the_writes_not_started_and_finishes_the_one_under_way(tmp_path, held_back):
    first, second = tmp_path / "sync" / "aligned.parquet", tmp_path / "filter" / "filtered.parquet"
    with behind.writing_behind():
        tables.write_table(first, _columns(), {})  # under way: held back at its start
        tables.write_table(second, _columns(), {})  # queued behind it
    assert held_back.reached.wait(30)
    behind.abandon()
    held_back.set()
    behind.wait(first)
    behind.wait(second)
    assert tables.read_table_meta(first) == {} and not second.exists()
    assert not list(tmp_path.rglob(".*.tmp*"))


def test_a_source_ingest_finds_bad_leaves_no_table_once_its_write_behind_is_over(tmp_path, held_back):
    import tomllib

    import tomli_w

    run = write_simple_run(tmp_path / "raw" / "R1", fmt="parquet", duration_s=20.0)
    doc = tomllib.loads((run / "run.toml").read_text())
    doc["sources"]["posture"]["channels"]["roll"]["scale"] = 1000.0  # far beyond any roll angle
    (run / "run.toml").write_text(tomli_w.dumps(doc))
    threading.Timer(0.3, held_back.set).start()  # the check fails while the table is still being written
    outcome = process_run(run, tmp_path / "out", stages=("ingest",))
    assert [e["stage"] for e in outcome.errors] == ["ingest"] and "roll" in outcome.errors[0]["message"]
    assert not (tmp_path / "out" / "R1" / "ingest" / "posture.parquet").exists()
    assert not list((tmp_path / "out").rglob(".*.tmp*"))
