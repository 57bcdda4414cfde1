"""The executors of ``--jobs N`` and ``--scheduler``: a local process pool, or a Dask cluster.

Pool workers are *spawned* (a fresh interpreter each), not forked: polars and pyarrow run
thread pools, and a forked child can inherit a lock one of their threads held. Each worker
imports the stages once, at its first run, and then serves run after run, so the imports
are paid once per worker, not per run. The parent imports none of them (the registry loads
the stage modules on first use), and the campaign step after the runs goes to a worker too.
(A forkserver that imports once and forks every worker was measured: 1.45× instead of 1.30×
for ``--jobs 2`` on 8 one-minute runs, but its workers cannot see the parent die, because
the forkserver outlives it; not worth that.)

Each worker watches its parent and exits as soon as the parent is gone, however it died.
A worker that the pool shuts down ends with :func:`~fieldtest.runner.quick_exit.quick_exit`:
the parent waits for its workers to exit, and the teardown of their libraries would add
about a second to every ``--jobs`` command.
"""

from __future__ import annotations

import os
import sys
import time
from multiprocessing.context import SpawnContext, SpawnProcess

from fieldtest.errors import ConfigError
from fieldtest.runner.quick_exit import quick_exit


class _QuickExitProcess(SpawnProcess):
    """A spawned worker that, once its work is done, exits without tearing its libraries down."""

    def run(self) -> None:
        super().run()
        quick_exit(0)  # only after a normal end: an error still takes the interpreter's own way out


class _QuickExitContext(SpawnContext):
    Process = _QuickExitProcess


def _context():
    # The pool's semaphores are registered with multiprocessing's resource tracker, a process
    # that outlives a SIGKILLed parent, frees them, and then warns that it had to. It is started
    # with this process's -W options: the freeing stays, the warning goes.
    quiet = "ignore:resource_tracker:UserWarning"
    if quiet not in sys.warnoptions:
        sys.warnoptions.append(quiet)
    return _QuickExitContext()


def cores() -> int:
    """The CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def executor(jobs: int, scheduler: str | None):
    """A concurrent.futures executor and the function that closes it (``interrupted=True``: at once)."""
    if scheduler:
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise ConfigError("--scheduler needs Dask: pip install 'fieldtest[dask]'") from exc
        if scheduler == "local":
            cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
            return client.get_executor(), lambda **_: (client.close(), cluster.close())
        client = Client(scheduler)
        return client.get_executor(), lambda **_: client.close()
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=_context(), initializer=_die_with_parent,
                               initargs=(os.getpid(),))

    def close(*, interrupted: bool = False) -> None:
        if interrupted:  # Ctrl-C or SIGTERM: stop the workers now, not after their current runs
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
        else:
            pool.shutdown()

    return pool, close


def _die_with_parent(parent_pid: int) -> None:
    """In each pool worker: exit as soon as the process that started it is gone (even SIGKILLed)."""
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="fieldtest-parent-watch", daemon=True).start()
