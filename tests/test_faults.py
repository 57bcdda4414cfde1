"""The raw side stays read-only whatever the arguments, and a batch reports an unwritable output in one line."""

from __future__ import annotations

import os

import pytest
from click.testing import CliRunner
from conftest import POOLS, tree_hashes
from synth import write_simple_run

from fieldtest.cli.main import cli


@pytest.fixture
def camp(tmp_path):
    write_simple_run(tmp_path / "camp" / "R01", duration_s=10.0)
    write_simple_run(tmp_path / "camp" / "R02", duration_s=10.0)
    return tmp_path / "camp"


def _refused(args, raw_root):
    before = tree_hashes(raw_root)
    result = CliRunner().invoke(cli, ["run", *args, "--set", "report.pdf=false"])
    assert result.exit_code == 2, result.output
    assert "raw data is read-only" in result.output and "Traceback" not in result.output
    assert tree_hashes(raw_root) == before  # nothing was written, not even a log
    return result.output


def test_a_run_folder_with_its_campaign_as_out_is_refused(camp):
    # OUT/R01 would be the raw run folder itself
    assert "holds the raw run folder" in _refused([str(camp / "R01"), "--out", str(camp)], camp)


def test_out_equal_to_the_campaign_or_inside_it_is_refused(camp):
    _refused([str(camp), "--out", str(camp)], camp)
    _refused([str(camp), "--out", str(camp / "R01" / "out")], camp)


def test_out_above_the_raw_folder_that_holds_it_is_refused(camp, tmp_path):
    assert "holds the raw run folder" in _refused([str(camp), "--out", str(tmp_path)], camp)


def test_a_symlink_into_the_raw_folder_is_refused(camp, tmp_path):
    link = tmp_path / "out-link"
    os.symlink(camp / "R02", link)
    _refused([str(camp), "--out", str(link)], camp)


def test_a_run_id_that_would_put_a_store_over_a_run_folder_is_refused(tmp_path):
    raw = tmp_path / "data" / "camp"
    run = write_simple_run(raw / "R01", duration_s=10.0)
    text = (run / "run.toml").read_text()
    (run / "run.toml").write_text(text.replace('run_id = "R01"', 'run_id = "camp"'))
    # OUT/camp would be the campaign folder, which holds R01
    assert "holds the raw run folder" in _refused([str(raw), "--out", str(tmp_path / "data")], raw)


def test_a_sibling_out_is_fine(camp, tmp_path):
    result = CliRunner().invoke(cli, ["run", str(camp / "R01"), "--out", str(tmp_path / "out"),
                                      "--set", "report.pdf=false"])
    assert result.exit_code == 0, result.output


def test_batch_with_an_unwritable_out_prints_one_line(camp, tmp_path):
    (tmp_path / "afile").write_text("not a folder")
    batch = tmp_path / "b.toml"
    batch.write_text(f'[[campaigns]]\nraw = "{camp}"\nout = "{tmp_path / "afile" / "out"}"\n')
    result = CliRunner().invoke(cli, ["batch", str(batch)])
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if "cannot be written" in line]
    assert len(lines) == 1 and "Not a directory" in lines[0]


@pytest.mark.parametrize(("sig", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_stops_cleanly_with_its_exit_code(tmp_path, sig, code):
    import json
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    raw = tmp_path / "raw"
    simulate_to(Scenario(run_id="S", case="field", duration_s=300.0, seed=5, artefacts={"pulse": True}), raw, fmt="csv")
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    cmd = [sys.executable, "-m", "fieldtest", "run", str(raw), "--set", "report.pdf=false", "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "S" / "sync" / "summary.json").is_file() and time.time() < deadline:  # ingest is recorded
        time.sleep(0.02)
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    said = {"SIGINT": "interrupted (Ctrl-C)", "SIGTERM": "stopped (SIGTERM)"}[sig]
    assert err.strip().splitlines()[-1] == (f"fieldtest: {said}; the runs that finished are complete, the rest run "
                                            "again on the next invocation") and "Traceback" not in err
    assert not list(out.rglob(".*.tmp*"))  # the interrupted write removed its temporary file
    again = subprocess.run([*cmd, "--json"], env=env, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert "ingest" not in json.loads(again.stdout)[0]["ran"]  # finished stages were kept


#: On PYTHONPATH as sitecustomize: reading a raw source blocks in C, where no signal handler
#: can run, as polars' parse of a day's CSV does for a minute or more (a mutex locked twice
#: waits in the kernel, which restarts the wait after a signal). Both calls that read a whole
#: raw file: polars' CSV sink and pyarrow's Parquet read (of the raw folder's files only).
STUCK_READ = """
import ctypes, os, pathlib
import polars
import pyarrow.parquet

_libc = ctypes.CDLL(None)
_mutex = ctypes.create_string_buffer(64)
_libc.pthread_mutex_init(_mutex, None)
_libc.pthread_mutex_lock(_mutex)

def _stuck():
    pathlib.Path(os.environ["FIELDTEST_READ_STARTED"]).touch()
    _libc.pthread_mutex_lock(_mutex)  # never returns

def sink_parquet(self, path, *args, **kwargs):
    _stuck()

_collect = polars.LazyFrame.collect

def collect(self, *args, **kwargs):
    import threading
    if threading.current_thread() is not threading.main_thread():  # the parse of a CSV log into memory
        _stuck()
    return _collect(self, *args, **kwargs)

_open = pyarrow.parquet.ParquetFile.__init__
_read = pyarrow.parquet.ParquetFile.read

def open_parquet(self, source, *args, **kwargs):
    self.fieldtest_source = str(source)
    _open(self, source, *args, **kwargs)

def read(self, *args, **kwargs):  # the read of a Parquet source's columns
    if self.fieldtest_source.startswith(os.environ["FIELDTEST_RAW"]):
        _stuck()
    return _read(self, *args, **kwargs)

polars.LazyFrame.sink_parquet = sink_parquet
polars.LazyFrame.collect = collect
pyarrow.parquet.ParquetFile.__init__ = open_parquet
pyarrow.parquet.ParquetFile.read = read
"""


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
@pytest.mark.parametrize(("sig", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_while_a_raw_file_is_read_stops_the_command_at_once(tmp_path, sig, code, fmt):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    raw = tmp_path / "raw"
    write_simple_run(raw / "R1", fmt=fmt, duration_s=20.0)
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(STUCK_READ)
    started = tmp_path / "read-started"
    env = {**os.environ, "FIELDTEST_READ_STARTED": str(started), "FIELDTEST_RAW": str(raw),
           "PYTHONPATH": os.pathsep.join([str(hook), str(Path(__file__).parents[1] / "src")])}
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "fieldtest", "run", str(raw), "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not started.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert started.exists(), proc.stderr.read() if proc.poll() is not None else "the read never began"
    proc.send_signal(getattr(signal, sig))
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"{sig} while the {fmt} source was read did not stop the command: it waited for the read")
    assert proc.returncode == code, err
    assert err.strip().splitlines()[-1].startswith("fieldtest: ") and "Traceback" not in err
    assert not list(out.rglob(".*.tmp*"))


def test_a_cut_short_rerun_leaves_results_marked_running(tmp_path):
    import json

    from fieldtest.runner import registry
    from fieldtest.runner.run import process_run
    from fieldtest.stages.params import FilterParams, Params, ReportParams

    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=20.0)
    out = tmp_path / "out"
    params = Params(report=ReportParams(pdf=False))
    assert process_run(run, out, params=params).ok
    assert json.loads((out / "R1" / "results.json").read_text())["status"] == "ok"

    import dataclasses

    def cut(ctx, section):  # the process dies while fit re-runs
        raise KeyboardInterrupt

    stages = tuple(dataclasses.replace(s, func=cut) if s.name == "fit" else s for s in registry.STAGES)
    changed = params.model_copy(update={"filter": FilterParams(cutoff_hz=1.5)})
    with pytest.raises(KeyboardInterrupt):
        process_run(run, out, params=changed, pipeline=stages)
    doc = json.loads((out / "R1" / "results.json").read_text())
    assert doc["status"] == "running" and doc["running_since_stage"] == "filter"
    assert process_run(run, out, params=changed).ok  # the next run rewrites it
    doc = json.loads((out / "R1" / "results.json").read_text())
    assert doc["status"] == "ok" and "running_since_stage" not in doc


def _flip_one_byte_keeping_size_and_mtime(path):
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01  # one flipped byte, the same size
    path.write_bytes(bytes(data))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # and the same mtime


def test_verify_finds_an_artefact_corrupted_with_its_size_and_mtime_kept(tmp_path):
    from fieldtest.runner.run import process_run
    from fieldtest.stages.params import Params, ReportParams

    run = write_simple_run(tmp_path / "raw" / "R1", duration_s=20.0)
    out = tmp_path / "out"
    assert process_run(run, out, params=Params(report=ReportParams(pdf=False))).ok
    assert CliRunner().invoke(cli, ["verify", str(out)]).exit_code == 0
    _flip_one_byte_keeping_size_and_mtime(out / "R1" / "filter" / "filtered.parquet")
    result = CliRunner().invoke(cli, ["verify", str(out)])
    assert result.exit_code == 1
    assert "R1: filter/filtered.parquet: differs from what filter wrote (sha256)" in result.output


def test_verify_checks_the_campaigns_coefficients_and_never_passes_a_folder_without_lock_records(tmp_path):
    """coefficients.json is what `fieldtest monitor` applies: verify re-reads the campaign step's
    artefacts too (it used to check the runs only). A folder with no lock record, such as a
    mistyped OUT, is exit 2, never "every artefact matches"; one run's folder is that run."""
    import json

    raw, out = tmp_path / "raw", tmp_path / "out"
    write_simple_run(raw / "R1", duration_s=20.0)
    assert CliRunner().invoke(cli, ["run", str(raw), "--out", str(out), "--set", "report.pdf=false"]).exit_code == 0
    result = CliRunner().invoke(cli, ["verify", str(out)])
    assert result.exit_code == 0
    assert "1 run(s) and the campaign checked: every artefact matches" in result.output
    _flip_one_byte_keeping_size_and_mtime(out / "coefficients.json")
    result = CliRunner().invoke(cli, ["verify", str(out)])
    assert result.exit_code == 1
    assert "campaign: coefficients.json: differs from what campaign wrote (sha256)" in result.output
    doc = json.loads(CliRunner().invoke(cli, ["verify", str(out), "--json"]).output)
    assert doc["differ"] == {} and [d["artefact"] for d in doc["campaign_differs"]] == ["coefficients.json"]
    # one run's folder: that run alone, whose artefacts are whole
    result = CliRunner().invoke(cli, ["verify", str(out / "R1")])
    assert result.exit_code == 0 and result.output.startswith("1 run(s) checked")
    empty = tmp_path / "empty"
    empty.mkdir()
    result = CliRunner().invoke(cli, ["verify", str(empty)])
    assert result.exit_code == 2 and "holds no lock record" in result.output


HOLD = """
import sys, time
from pathlib import Path
from fieldtest.runner.outlock import out_lock
with out_lock(Path(sys.argv[1])):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def test_a_second_writer_exits_75_naming_the_holder_or_waits(camp, tmp_path):
    import json
    import socket
    import subprocess
    import sys
    import time
    from pathlib import Path

    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out), "4"], env=env, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    cmd = [sys.executable, "-m", "fieldtest", "run", str(camp), "--out", str(out), "--set", "report.pdf=false"]
    busy = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert busy.returncode == 75, busy.stderr
    assert f"PID {holder.pid} on {socket.gethostname()}" in busy.stderr and "--wait" in busy.stderr
    assert not (out / "R01").exists()  # it wrote nothing
    t0 = time.time()
    waited = subprocess.run([*cmd, "--wait", "--json"], env=env, capture_output=True, text=True)
    assert waited.returncode == 0, waited.stderr
    assert holder.wait(timeout=30) == 0 and time.time() - t0 > 1.0  # it queued behind the holder
    assert all(o["status"] == "ok" for o in json.loads(waited.stdout))


def test_a_lock_left_by_a_killed_writer_never_blocks(camp, tmp_path):
    import json
    import signal
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out), "60"], env=env, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (out / ".fieldtest-out.holder.json").is_file()  # the killed holder left its files behind
    result = CliRunner().invoke(cli, ["run", str(camp), "--out", str(out), "--set", "report.pdf=false", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)[0]["status"] == "ok"


def _workers_of(pid: int) -> list[int]:
    """The process-pool workers a fieldtest process spawned (not its resource tracker)."""
    from pathlib import Path

    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            status = (proc / "status").read_text()
            cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        ppid = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("PPid:")), None)
        if ppid == pid and "spawn_main" in cmdline:
            found.append(int(proc.name))
    return found


def _pool_at_work(tmp_path):
    """`fieldtest run --jobs 2 --json` on four runs, once a pool worker is inside a run: (process, OUT, workers)."""
    import subprocess
    import sys
    import time
    from pathlib import Path

    raw = tmp_path / "raw"
    for i in range(4):
        write_simple_run(raw / f"R{i}", duration_s=60.0, seed=i)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    cmd = [sys.executable, "-m", "fieldtest", "run", str(raw), "--out", str(out), "--jobs", "2",
           "--set", "report.pdf=false", "--json"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline, workers = time.time() + 60, []
    while not (workers and list(out.glob("*/fieldtest.lock.json"))) and time.time() < deadline:
        workers = _workers_of(proc.pid)
        time.sleep(0.02)
    assert workers, "no worker was seen at work"
    return proc, out, workers


@POOLS
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the pool's workers through /proc")
def test_a_killed_pool_worker_fails_no_run(tmp_path):
    import json
    import signal

    proc, out, workers = _pool_at_work(tmp_path)
    os.kill(workers[0], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr
    outcomes = json.loads(stdout)
    assert [o["status"] for o in outcomes] == ["ok"] * 4  # before: every run still queued failed
    retried = [o for o in outcomes if any("fresh worker" in w for w in o["warnings"])]
    assert retried  # recorded as such, in the outcome and in results.json
    for o in retried:
        assert any("fresh worker" in w for w in json.loads((out / o["run_id"] / "results.json").read_text())["warnings"])
    # the campaign step, queued in the broken pool, was called off and taken after the runs run again
    campaign = json.loads((out / "campaign.json").read_text())
    assert [(r["run_id"], r["status"]) for r in campaign["runs"]] == [(o["run_id"], "ok") for o in outcomes]


@POOLS
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the pool's workers through /proc")
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_workers_die_with_their_parent(tmp_path, sig):
    import signal
    import time
    from pathlib import Path

    shm = Path("/dev/shm")
    semaphores = set(shm.glob("sem.mp-*"))
    proc, out, workers = _pool_at_work(tmp_path)
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=60)  # once the workers, which share its stderr, are gone too
    assert "leaked" not in err and "Traceback" not in err, err
    if sig == "SIGTERM":
        assert proc.returncode == 143, err
        assert not list(out.rglob(".*.tmp*"))
    deadline = time.time() + 10
    while any(Path(f"/proc/{w}").exists() for w in workers) and time.time() < deadline:
        time.sleep(0.1)
    alive = [w for w in workers if Path(f"/proc/{w}").exists() and "zombie" not in
             Path(f"/proc/{w}/status").read_text().lower()]
    assert not alive, f"workers {alive} outlived their parent"
    time.sleep(0.5)  # the resource tracker frees the pool's semaphores once the last of them is gone
    assert not set(shm.glob("sem.mp-*")) - semaphores, "the pool's semaphores were leaked"
