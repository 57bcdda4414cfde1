"""One background thread of the process, for work that must be done in order off the stages' time."""

from __future__ import annotations

import concurrent.futures as cf
import os
import threading


class WorkerThread:
    """A single worker thread, started on first use.

    A forked child has none of its parent's threads, and work its parent queued never runs
    in it: the child starts its own thread when it first submits.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._pool: cf.ThreadPoolExecutor | None = None
        os.register_at_fork(after_in_child=self._forget)

    def submit(self, fn, /, *args) -> cf.Future:
        with self._lock:
            if self._pool is None:
                self._pool = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix=self.name)
            return self._pool.submit(fn, *args)

    def _forget(self) -> None:
        self._lock, self._pool = threading.Lock(), None


__all__ = ["WorkerThread"]
