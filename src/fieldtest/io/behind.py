"""Tables written behind the stages: encoded, written, fsynced and moved into place on a thread of their own.

Inside :func:`writing_behind` (the runner does this for the stages of one run), a table a
stage hands to the store is in memory at once for the stages that read it
(:data:`~fieldtest.io.tables.HELD`), and its file is written on the writer thread while the
stage, and the next one, go on computing. How a file is written does not change: the same
temporary file beside the target, fsynced, then moved over it. What changes is when, and
who waits:

- the runner waits for a stage's writes (:func:`settle` of its folder) before the stage's
  lock record lists its outputs, so a stage whose files are not all in place never counts
  as done (a process killed before that leaves the stage to run again);
- whatever reads a table's file by name waits for that file's write first (the store's
  readers call :func:`wait` for a table they do not hold in memory);
- a write that failed raises its error in the stage that wrote it, when the runner settles
  that stage; a stage that ran meanwhile on the table in memory is then not kept either.

Outside :func:`writing_behind` a table is written by its caller, before the call returns.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import contextvars
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from fieldtest.io.worker_thread import WorkerThread

_WRITER = WorkerThread("fieldtest-write")
_active: contextvars.ContextVar[bool] = contextvars.ContextVar("fieldtest_write_behind", default=False)
_lock = threading.Lock()
#: The writes not yet waited for: the target's absolute path, each write's future and the bytes it holds.
_pending: collections.OrderedDict[str, list[tuple[cf.Future, int]]] = collections.OrderedDict()


def _after_fork() -> None:
    # a forked child's parent writes its own files: the child never sees those writes finish
    global _lock
    _lock = threading.Lock()
    _pending.clear()


os.register_at_fork(after_in_child=_after_fork)


@contextlib.contextmanager
def writing_behind() -> Iterator[None]:
    """Within the block, :func:`active` is true (in this thread and the context it runs in)."""
    token = _active.set(True)
    try:
        yield
    finally:
        _active.reset(token)


def active() -> bool:
    """Whether a table written now may be written behind (inside :func:`writing_behind`)."""
    return _active.get()


def _name(path: Path) -> str:
    return os.path.abspath(path)


def submit(path: Path, write: Callable[[], object], *, nbytes: int, budget_bytes: int) -> None:
    """Write ``path`` with ``write()`` on the writer thread, after the writes submitted before it.

    ``nbytes``: the memory the write keeps until it is done. While the writes not yet done hold
    more than ``budget_bytes``, this waits for the oldest, so writes behind never hold more
    than that (and one table) on top of what the stages hold.
    """
    while True:
        with _lock:
            queued = [f for futures in _pending.values() for f, n in futures if not f.done()]
            held = sum(n for futures in _pending.values() for f, n in futures if not f.done())
        if not queued or held + nbytes <= budget_bytes:
            break
        cf.wait(queued, return_when=cf.FIRST_COMPLETED)
    future = _WRITER.submit(write)
    with _lock:
        _pending.setdefault(_name(path), []).append((future, nbytes))


def settle(path: Path) -> None:
    """Wait for the writes of ``path``, or of every file under it if it is a folder; raise the first that failed.

    Each write is waited for once: its error is raised here, and not again.
    """
    name = _name(path)
    prefix = name.rstrip(os.sep) + os.sep
    with _lock:
        mine = [(n, list(fs)) for n, fs in _pending.items() if n == name or n.startswith(prefix)]
    error: BaseException | None = None
    for n, futures in mine:
        for future, _ in futures:
            try:
                future.result()
            except BaseException as exc:  # the write's own error, for whoever waits for it
                error = error or exc
        with _lock:
            left = [f for f in _pending.get(n, []) if f not in futures]
            if left:
                _pending[n] = left
            else:
                _pending.pop(n, None)
    if error is not None:
        raise error


def wait(path: Path) -> None:
    """Wait for the writes of ``path`` (a reader about to open the file), whether or not they fail.

    A failed write leaves no file, and its error is for :func:`settle` to raise, in the stage
    that wrote it: the reader finds the file missing.
    """
    name = _name(path)
    with _lock:
        futures = [f for f, _ in _pending.get(name, [])]
    cf.wait(futures)


def abandon() -> None:
    """Drop the writes that have not started (for a command on its way out after Ctrl-C or SIGTERM).

    The write under way finishes, so its file is whole; no lock record lists it, and nothing
    is left half-written. The process would otherwise write every queued table before it exits.
    """
    with _lock:
        for futures in _pending.values():
            for future, _ in futures:
                future.cancel()


def pending(path: Path) -> bool:
    """Whether a write of ``path`` has not been waited for yet."""
    with _lock:
        return _name(path) in _pending


__all__ = ["abandon", "active", "pending", "settle", "submit", "wait", "writing_behind"]
