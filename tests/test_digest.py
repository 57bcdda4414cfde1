"""Digests of the files fieldtest writes: computed as they are written, equal to reading them back,
never of another file, and none left half-written by a failed write."""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import threading

import numpy as np
import pytest
from conftest import POOLS

from fieldtest.io import digest
from fieldtest.io.blocks import TableWriter
from fieldtest.io.digest import hash_soon, sha256_file
from fieldtest.io.store import write_json
from fieldtest.io.tables import write_table


def _read(path) -> str:
    return "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()


def test_sha256_is_remembered_only_while_the_file_is_unchanged(tmp_path):
    path = tmp_path / "log.csv"
    path.write_bytes(b"time_s,x\n0,1\n")
    assert sha256_file(path) == "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()
    stamp = path.stat().st_mtime_ns
    path.write_bytes(b"time_s,x\n0,2\n")  # same size: only the modification time tells
    os.utime(path, ns=(stamp + 1_000_000, stamp + 1_000_000))
    assert sha256_file(path) == "sha256:" + hashlib.sha256(b"time_s,x\n0,2\n").hexdigest()


@pytest.fixture
def no_reading_back(monkeypatch):
    """sha256_file may not read a file for its digest: what it gives must come from the writing.

    Small chunks and a small queue, so that a table goes to the hashing thread in many
    pieces and its writes wait for the thread.
    """
    def refuse(path):
        raise AssertionError(f"{path} was read back for its digest")

    monkeypatch.setattr(digest, "sha256_now", refuse)
    monkeypatch.setattr(digest, "_CHUNK", 4096)
    monkeypatch.setattr(digest, "_QUEUED", 64 * 1024)


def test_what_fieldtest_writes_has_its_digest_without_being_read_back(tmp_path, no_reading_back):
    rng = np.random.default_rng(0)
    write_json(tmp_path / "summary.json", {"C": 0.0213, "E": 1.9})
    write_table(tmp_path / "whole.parquet", {"time_s": np.arange(50_000.0), "x": rng.standard_normal(50_000)},
                {"units": {"x": "m"}})
    with TableWriter(tmp_path / "blocks.parquet", {"units": {"x": "m"}}) as writer:
        for k in range(6):
            writer.write({"time_s": np.arange(k * 30_000, (k + 1) * 30_000) / 260.0, "x": rng.standard_normal(30_000)})
    for name in ("summary.json", "whole.parquet", "blocks.parquet"):
        assert sha256_file(tmp_path / name) == _read(tmp_path / name), name


def test_a_file_a_library_wrote_is_hashed_as_it_was_when_the_digest_started(tmp_path):
    path = tmp_path / "posture.parquet"
    path.write_bytes(b"a" * 3_000_000)
    stamp = path.stat().st_mtime_ns
    hash_soon(path)
    newer = tmp_path / "newer"
    newer.write_bytes(b"b" * 3_000_000)  # same size and, below, the same mtime: only the inode differs
    os.utime(newer, ns=(stamp, stamp))
    os.replace(newer, path)
    assert sha256_file(path) == _read(path) == "sha256:" + hashlib.sha256(b"b" * 3_000_000).hexdigest()


def test_a_failed_table_write_leaves_the_old_table_and_no_temporary_file(tmp_path):
    target = tmp_path / "filtered.parquet"
    write_table(target, {"x": np.zeros(3)}, {})
    before = target.read_bytes()
    with pytest.raises(RuntimeError, match="cut short"), TableWriter(target, {}) as writer:
        writer.write({"x": np.ones(1000)})
        writer.write({"x": np.ones(1000)})  # two blocks: the Parquet writer is open on the temporary file
        raise RuntimeError("cut short")
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["filtered.parquet"]


def _child(path, out, done) -> None:
    write_json(out, {"child": True})
    done.put((sha256_file(path), sha256_file(out)))


def _idle() -> None:
    """Until the hashing thread has done everything queued before this call."""
    digest._HASHING.submit(lambda: None).result(timeout=60)


def test_abandoned_digests_stop_reading_and_are_read_afresh_when_asked_for(tmp_path, monkeypatch):
    """A queued whole-file digest never starts; the one under way stops at its next read."""
    monkeypatch.setattr(digest, "_READ", 4096)
    running, queued = tmp_path / "wheelset.csv", tmp_path / "posture.csv"
    running.write_bytes(os.urandom(64 * 4096))
    queued.write_bytes(os.urandom(8 * 4096))
    real, updates, first, go = hashlib.sha256, [], threading.Event(), threading.Event()

    class Counted:  # every read of a whole-file digest is one update
        def __init__(self):
            self._h = real()

        def update(self, data):
            updates.append(len(data))
            first.set()
            go.wait(timeout=60)  # the first read waits here until abandon() has been called
            self._h.update(data)

        def hexdigest(self):
            return self._h.hexdigest()

    monkeypatch.setattr(hashlib, "sha256", Counted)
    hash_soon(running)
    hash_soon(queued)
    assert first.wait(timeout=60)  # the digest of `running` is under way, `queued` waits behind it
    digest.abandon()
    go.set()
    _idle()
    assert len(updates) == 1, f"{len(updates)} reads after abandon(): the digests went on"
    monkeypatch.setattr(hashlib, "sha256", real)
    assert sha256_file(running) == _read(running)  # read now, not the abandoned half
    assert sha256_file(queued) == _read(queued)


def test_the_command_line_abandons_the_digests_on_its_way_out(monkeypatch):
    from fieldtest.cli.main import cli

    calls = []
    monkeypatch.setattr(digest, "abandon", lambda: calls.append(1))
    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert stop.value.code == 0 and calls == [1]


@POOLS
def test_a_forked_child_hashes_on_its_own_thread(tmp_path):
    """A digest under way in the parent never finishes in a forked child: the child must not wait for it."""
    path = tmp_path / "raw.csv"
    path.write_bytes(b"time_s,x\n" * 100_000)
    gate = threading.Event()
    digest._HASHING.submit(gate.wait)  # the parent's hashing thread is busy ...
    hash_soon(path)  # ... so this digest is still queued when the child is forked
    ctx = multiprocessing.get_context("fork")
    done = ctx.Queue()
    child = ctx.Process(target=_child, args=(path, tmp_path / "child.json", done))
    try:
        child.start()
        child.join(timeout=60)
        assert child.exitcode == 0, "the child hung or failed on a digest its parent had under way"
        assert done.get(timeout=5) == (_read(path), _read(tmp_path / "child.json"))
    finally:
        gate.set()
        if child.is_alive():
            child.kill()
    assert sha256_file(path) == _read(path)


def test_raw_files_are_hashed_ahead_only_when_their_stat_changed(tmp_path, monkeypatch):
    from synth import write_simple_run

    from fieldtest.runner import lock
    from fieldtest.runner.run import process_run
    from fieldtest.stages.params import Params, ReportParams

    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=5.0)
    params = Params(report=ReportParams(pdf=False))
    assert process_run(run, tmp_path / "out", params=params).ok
    ahead, read = [], []
    monkeypatch.setattr(lock, "hash_soon", lambda path: ahead.append(path.name))
    monkeypatch.setattr(lock, "sha256_file", lambda path: read.append(path.name) or _read(path))
    again = process_run(run, tmp_path / "out", params=params)
    assert again.ok and not again.ran and ahead == [] and read == []  # nothing changed: no raw byte is read
    st = (run / "posture.csv").stat()
    os.utime(run / "posture.csv", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # touched, not changed
    touched = process_run(run, tmp_path / "out", params=params)
    assert ahead == ["posture.csv"] and read == ["posture.csv"]  # hashed ahead, then its digest taken
    assert touched.ok and touched.ran == []  # same bytes: the stages' records still hold
