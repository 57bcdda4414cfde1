"""Fault injection: a campaign is SIGKILLed at chosen points, then run again.

Each kill is a SIGKILL of the ``fieldtest`` command and of the process that hits the point
(with ``--jobs 2``, a pool worker: the command and that worker die at once, the other
worker follows within half a second as it sees its parent gone). The point is chosen by the
file being written: the kill comes after the temporary file of that write is complete and
before it replaces the target, the widest window a real kill can hit. The hook is a
``sitecustomize`` module on ``PYTHONPATH``, so it is in every process, spawned pool workers
included, and fieldtest itself carries no test hook.

After every kill, a plain re-run must finish every run ok, leave no temporary file, and
give byte-identical tables and the same results as a run that was never killed.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import POOLS
from synth import write_simple_run

from fieldtest.runner.campaign_runs import process_campaign

HOOK = '''
import os, signal
_at = os.environ.get("FIELDTEST_KILL_AT")
if _at:
    import contextlib
    import fieldtest.io.store as _store

    _command = int(os.environ.setdefault("FIELDTEST_KILL_COMMAND", str(os.getpid())))  # workers inherit it

    _write = _store.atomic_path

    @contextlib.contextmanager
    def atomic_path(path):
        with _write(path) as tmp:
            yield tmp
            if path.as_posix().endswith(_at):  # the temporary file is whole, the target not yet replaced
                os.kill(_command, signal.SIGKILL)
                os.kill(os.getpid(), signal.SIGKILL)

    _store.atomic_path = atomic_path
'''

# (the file whose write is killed, what is under way then)
POINTS = [
    ("ingest/posture.parquet", "ingest"),  # the first source is in the store, the second not yet read
    ("filter/filtered.parquet", "a Parquet write"),
    ("report.pdf", "the PDF"),
]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """Two short runs, the hook, and the outputs of a run that was never killed."""
    root = tmp_path_factory.mktemp("faults")
    raw = root / "raw"
    for i in range(2):
        write_simple_run(raw / f"R{i}", duration_s=5.0, seed=i)
    hook = root / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(HOOK)
    src = Path(__file__).parents[1] / "src"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(hook), str(src)])}
    for name in ("FIELDTEST_KILL_AT", "FIELDTEST_KILL_COMMAND"):
        env.pop(name, None)
    reference = root / "reference"  # in this process: it has the imports already
    assert all(o.ok for o in process_campaign(raw, reference))
    return raw, env, reference


def _fieldtest(raw: Path, out: Path, jobs: int, env: dict) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "fieldtest", "run", str(raw), "--out", str(out), "--jobs", str(jobs), "--json"]
    # returns once every process holding its output pipes (pool workers too) is gone
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)


def _tables(out: Path) -> dict[str, str]:
    return {p.relative_to(out).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*.parquet"))}


def _semaphores() -> set[str]:
    """The POSIX named semaphores multiprocessing holds (a pool's), on Linux."""
    shm = Path("/dev/shm")
    return {p.name for p in shm.glob("sem.mp-*")} if shm.is_dir() else set()


def _results(out: Path, run_id: str) -> dict:
    return json.loads((out / run_id / "results.json").read_text())


@POOLS
@pytest.mark.parametrize("jobs", [1, 2])
@pytest.mark.parametrize(("target", "during"), POINTS, ids=[p[1] for p in POINTS])
def test_a_campaign_killed_mid_write_reruns_to_identical_results(campaign, tmp_path, target, during, jobs):
    raw, env, reference = campaign
    out = tmp_path / "out"
    semaphores = _semaphores()
    killed = _fieldtest(raw, out, jobs, {**env, "FIELDTEST_KILL_AT": target})
    assert killed.returncode == -signal.SIGKILL, f"the kill during {during} did not happen: {killed.stderr}"
    assert list(out.rglob(f".{Path(target).name}.*.tmp*")), "the killed write left no temporary file to clean up"

    again = _fieldtest(raw, out, jobs, env)
    assert again.returncode == 0, again.stderr
    assert [o["status"] for o in json.loads(again.stdout)] == ["ok", "ok"]
    assert not list(out.rglob(".*.tmp*")), "a temporary file of the killed run is still there"
    assert not _semaphores() - semaphores, "the killed pool's semaphores were leaked"
    assert _tables(out) == _tables(reference)
    for run_id in ("R0", "R1"):
        assert _results(out, run_id) == _results(reference, run_id)
        assert (out / run_id / "report.pdf").read_bytes()[:5] == b"%PDF-"
