"""The executors of ``--jobs N`` and ``--scheduler``: a local process pool, or a Dask cluster.

Pool workers are *spawned* (a fresh interpreter each), not forked: polars and pyarrow run
thread pools, and a forked child can inherit a lock one of their threads held. Each worker
imports the stages once, at its first run, and then serves run after run, so the imports
are paid once per worker, not per run. The parent imports none of them (the registry loads
the stage modules on first use), and the campaign step after the runs goes to a worker too.
(A forkserver that imports once and forks every worker was measured: 1.45× instead of 1.30×
for ``--jobs 2`` on 8 one-minute runs, but its workers cannot see the parent die, because
the forkserver outlives it, held open by its own children; not worth that. Tried again at
6b97088, each worker watching the first parent through a pidfd: no faster than spawning,
because its one import runs on one core while the other waits.)

Each worker's libraries size their thread pools to the cores the worker has to itself
(``cores // jobs``, the ``threads`` a run gets): OpenMP, Arrow and polars would otherwise
each start one thread per core in every worker, and two workers on two cores would run four
busy threads and slow each other down. OpenBLAS gets one thread whatever the cores
(:mod:`fieldtest.runner.blas`). Their environment variables (:data:`THREAD_VARIABLES`) are
set for the worker as it starts; one the user has set is kept.
(Dask's workers set the BLAS and OpenMP ones to 1 themselves; a local Dask cluster gets
polars' too.)

A task may wait in a worker for the parent's word (:func:`released`): the campaign step is
queued behind the runs, so the first worker to run out of runs loads its libraries while the
last runs finish, and starts once the parent has every run back (:class:`Gate`).

Each worker watches its parent and exits as soon as the parent is gone, however it died.
A worker that the pool shuts down ends with :func:`~fieldtest.runner.quick_exit.quick_exit`:
the parent waits for its workers to exit, and the teardown of their libraries would add
about a second to every ``--jobs`` command.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from multiprocessing.context import SpawnContext, SpawnProcess

from fieldtest.errors import ConfigError
from fieldtest.runner import registry
from fieldtest.runner.blas import BLAS_VARIABLES
from fieldtest.runner.quick_exit import quick_exit

#: The variables that size the thread pools of a worker's libraries: OpenMP (and Arrow's CPU
#: pool, which reads it), OpenBLAS, MKL and polars. Each is read once, when its library loads.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "POLARS_MAX_THREADS")


def _thread_environment(threads: int) -> dict[str, str]:
    """:data:`THREAD_VARIABLES` at ``threads`` (BLAS at 1, :mod:`fieldtest.runner.blas`), but for those the
    user has set."""
    return {name: str(1 if name in BLAS_VARIABLES else threads) for name in THREAD_VARIABLES
            if name not in os.environ}


@contextlib.contextmanager
def _thread_limits(threads: int) -> Iterator[None]:
    """This process's environment with :func:`_thread_environment` added, while a worker is started."""
    added = _thread_environment(threads)
    os.environ.update(added)  # a spawned process starts with this process's environment
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


class _WorkerProcess(SpawnProcess):
    """A spawned worker whose libraries use ``threads`` threads, and that, once its work is done,
    exits without tearing its libraries down."""

    threads = 1

    def start(self) -> None:
        with _thread_limits(self.threads):
            super().start()

    def run(self) -> None:
        super().run()
        quick_exit(0)  # only after a normal end: an error still takes the interpreter's own way out


class _WorkerContext(SpawnContext):
    def __init__(self, threads: int) -> None:
        self.threads = threads

    def Process(self, *args, **kwargs) -> _WorkerProcess:  # noqa: N802 (the name multiprocessing calls)
        process = _WorkerProcess(*args, **kwargs)
        process.threads = self.threads
        return process


def _quiet_resource_tracker() -> None:
    """Before this process makes its first semaphore: the pool's semaphores (and a gate's) are
    registered with multiprocessing's resource tracker, a process that outlives a SIGKILLed
    parent, frees them, and then warns that it had to. It is started, with the first
    semaphore, with this process's -W options: the freeing stays, the warning goes."""
    quiet = "ignore:resource_tracker:UserWarning"
    if quiet not in sys.warnoptions:
        sys.warnoptions.append(quiet)


def _context(threads: int):
    _quiet_resource_tracker()
    return _WorkerContext(threads)


def cores() -> int:
    """The CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class Gate:
    """The parent's word to the tasks that wait for it in a local pool's workers: go on, or give up.

    Two events, made before the workers start and handed to each as it starts (a lock cannot
    be sent with a task): ``said`` once the parent has decided, ``go`` if the answer is yes.
    """

    def __init__(self) -> None:
        import multiprocessing

        _quiet_resource_tracker()
        ctx = multiprocessing.get_context("spawn")
        self._said, self._go = ctx.Event(), ctx.Event()

    def open(self) -> None:
        self._go.set()
        self._said.set()

    def shut(self) -> None:
        self._said.set()

    def wait(self) -> bool:
        self._said.wait()
        return self._go.is_set()


#: A local pool worker's :class:`Gate` (set by the pool's initializer); None in any other process.
_GATE: Gate | None = None


def released() -> bool:
    """In a local pool's worker: wait for the parent's word and return it (True: go on)."""
    if _GATE is None:
        raise RuntimeError("released() is for a task in a local pool's worker")
    return _GATE.wait()


def executor(jobs: int, scheduler: str | None, *, threads: int = 1, gate: Gate | None = None):
    """A concurrent.futures executor and the function that closes it (``interrupted=True``: at once).

    ``threads``: the cores each worker of a local pool has to itself, for its libraries' thread pools.
    ``gate``: the :class:`Gate` a local pool's workers wait at in :func:`released`.
    """
    if scheduler:
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise ConfigError("--scheduler needs Dask: pip install 'fieldtest[dask]'") from exc
        if scheduler == "local":
            cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True,
                                   dashboard_address=None, env=_thread_environment(1))
            client = Client(cluster)
            return client.get_executor(), lambda **_: (client.close(), cluster.close())
        client = Client(scheduler)
        return client.get_executor(), lambda **_: client.close()
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=_context(threads), initializer=_start_worker,
                               initargs=(os.getpid(), gate))

    def close(*, interrupted: bool = False) -> None:
        if interrupted:  # Ctrl-C or SIGTERM: stop the workers now, not after their current runs
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
        else:
            pool.shutdown()

    return pool, close


def _start_worker(parent_pid: int, gate: Gate | None) -> None:
    """In each pool worker: keep the pool's gate, and exit as soon as the process that started
    it is gone (even SIGKILLed)."""
    import threading

    global _GATE
    _GATE = gate
    registry.freeze_after_load()  # a worker is fieldtest's own process

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="fieldtest-parent-watch", daemon=True).start()
