from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest
from synth import write_simple_run

from fieldtest.core.timebase import check_time
from fieldtest.errors import IngestError
from fieldtest.io.store import atomic_file, read_table, sha256_file, write_json, write_table
from fieldtest.runner.run import process_run


def test_interrupted_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "x.json"
    write_json(target, {"v": 1})
    with pytest.raises(RuntimeError, match="boom"), atomic_file(target) as fh:
        fh.write(b'{"v": 2, "half')
        raise RuntimeError("boom")
    assert json.loads(target.read_text()) == {"v": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_sha256_is_remembered_only_while_the_file_is_unchanged(tmp_path):
    path = tmp_path / "log.csv"
    path.write_bytes(b"time_s,x\n0,1\n")
    assert sha256_file(path) == "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()
    stamp = path.stat().st_mtime_ns
    path.write_bytes(b"time_s,x\n0,2\n")  # same size: only the modification time tells
    os.utime(path, ns=(stamp + 1_000_000, stamp + 1_000_000))
    assert sha256_file(path) == "sha256:" + hashlib.sha256(b"time_s,x\n0,2\n").hexdigest()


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
    assert sorted(remove_temporaries(tmp_path)) == sorted(killed)
    assert all(p.exists() for p in kept) and not any(p.exists() for p in killed)
    assert remove_temporaries(tmp_path / "not-there") == []


def test_a_written_table_is_handed_on_from_memory_exactly_as_the_file_reads(tmp_path):
    import os

    from fieldtest.io import store

    path = tmp_path / "sync" / "aligned.parquet"
    cols = {"time_s": np.arange(1000) / 260.0, "valid": np.arange(1000) % 7 != 0,
            "roll_deg": np.float32(np.linspace(0, 1, 1000)), "n": np.arange(1000, dtype=np.int16)}
    store.write_table(path, cols, {"grid_rate_hz": np.float64(260.0), "gap": float("nan"), "units": {"roll": "deg"}})
    held, held_meta = store.read_table(path, ["valid", "roll_deg", "n"])
    assert store.HELD.get(path, None) is not None  # from memory
    store.read_table(path)[0].pop("valid")  # a caller's dict is its own
    assert "valid" in store.read_table(path)[0]
    store.HELD.entries.clear()
    disk, disk_meta = store.read_table(path, ["valid", "roll_deg", "n"])
    assert held_meta == disk_meta == {"grid_rate_hz": 260.0, "gap": None, "units": {"roll": "deg"}}
    for name in disk:
        assert held[name].dtype == disk[name].dtype and np.array_equal(held[name], disk[name])
        assert not held[name].flags.writeable  # a stage cannot change what the next one reads
    # a file changed since (another process, or a re-run) is read from disk, never the stale copy
    store.write_table(path, cols, {"a": 1})
    os.utime(path, ns=(1, 1))
    assert store.HELD.get(path, None) is None
    store.write_table(path, cols, {"a": 1})
    store.HELD.forget(tmp_path)  # a finished run's tables go
    assert store.HELD.get(path, None) is None
    # the hand-off holds no more than its budget
    small = store._Held(budget_bytes=10_000)
    small.put(path, {"x": np.zeros(1000)}, {})
    assert small.get(path, None) is not None
    small.put(tmp_path / "sync" / "aligned.parquet", {"x": np.zeros(2000)}, {})
    assert small.entries == {}
