"""A fieldtest process ends without tearing its libraries down, and loses nothing by it."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import POOLS

SRC = str(Path(__file__).parents[1] / "src")
#: fieldtest's sources and this folder (for exit_probe), for the programs these tests start
PATH = os.pathsep.join([SRC, str(Path(__file__).parent)])

#: A program that leaves work for exit: the marks of :func:`exit_probe.leave_marks` (an atexit
#: function, and an object that says so when its module is torn down), a thread that is no
#: daemon, and output still in stdout's buffer.
PROGRAM = """
import sys, threading, time
from pathlib import Path
from exit_probe import leave_marks
from fieldtest.runner.quick_exit import quick_exit

log = Path(sys.argv[1])
leave_marks(str(log))

def late():
    time.sleep(0.3)
    with log.open("a") as fh:
        fh.write("thread\\n")

threading.Thread(target=late).start()
sys.stdout.write("x" * 100000 + "\\nend\\n")  # a pipe: block-buffered, not yet written
{exit}({code})
"""


def _run(tmp_path: Path, code: str = "3", exit: str = "quick_exit") -> tuple[subprocess.CompletedProcess, list[str]]:
    log = tmp_path / "log.txt"
    program = textwrap.dedent(PROGRAM).format(code=code, exit=exit)
    done = subprocess.run([sys.executable, "-c", program, str(log)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": PATH}, timeout=60)
    return done, log.read_text().splitlines() if log.is_file() else []


@pytest.mark.parametrize(("exit", "teardown"), [("quick_exit", []), ("sys.exit", ["module teardown"])])
def test_quick_exit_does_what_exit_must_and_skips_the_teardown(tmp_path, exit, teardown):
    done, log = _run(tmp_path, exit=exit)
    assert done.returncode == 3, done.stderr
    assert done.stdout == "x" * 100000 + "\nend\n"  # the buffered output reached the pipe
    # the thread was waited for, then the atexit functions ran; sys.exit then tears the modules down
    assert log == ["thread", "atexit", *teardown]


@pytest.mark.parametrize(("code", "status", "stderr"), [("None", 0, ""), ("'bad input'", 1, "bad input\n")])
def test_quick_exit_gives_the_status_sys_exit_gives(tmp_path, code, status, stderr):
    done, _ = _run(tmp_path, code)
    assert (done.returncode, done.stderr) == (status, stderr)


PROFILED = """
import sys
from fieldtest.runner.quick_exit import quick_exit

sys.setprofile(lambda *args: None)
try:
    quick_exit(3)
except SystemExit as exc:
    print("SystemExit", exc.code)
"""


def test_under_a_profiler_exit_is_left_to_the_interpreter():
    # a profiler (cProfile, pyinstrument) writes its output after the program has returned
    done = subprocess.run([sys.executable, "-c", PROFILED], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": SRC}, timeout=60)
    assert (done.returncode, done.stdout) == (0, "SystemExit 3\n"), done.stderr


@POOLS
@pytest.mark.parametrize(("quick", "teardown"), [(True, []), (False, ["module teardown"])])
def test_a_pool_worker_ends_without_the_teardown_once_the_pool_is_shut_down(tmp_path, quick, teardown):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from exit_probe import leave_marks

    from fieldtest.runner import pool

    log = tmp_path / "log.txt"
    if quick:
        executor, close = pool.executor(1, None)
    else:  # the control: a plain spawned worker, torn down as Python does
        executor = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        close = executor.shutdown
    executor.submit(leave_marks, str(log)).result(timeout=120)
    close()  # waits for the worker to exit
    assert log.read_text().splitlines() == ["atexit", *teardown]


def test_quiet_leaves_a_commands_exit_alone_and_frees_what_an_interrupted_read_left(monkeypatch):
    import gc

    from fieldtest.io.quiet import quiet

    collections = []
    monkeypatch.setattr(gc, "collect", lambda *args: collections.append(args) or 0)
    with pytest.raises(SystemExit), quiet("asammdf"):
        sys.exit(1)  # how a command ends, inside the CLI's quiet()
    assert collections == []
    with pytest.raises(KeyboardInterrupt), quiet("asammdf"):
        raise KeyboardInterrupt  # Ctrl-C inside a library's read: its half-built objects are freed at once
    assert len(collections) == 1
