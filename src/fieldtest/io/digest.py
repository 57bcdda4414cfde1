"""sha256 digests of files, each file read for its digest at most once, and off the stages' time.

A digest is remembered for the process by the file's path, size, modification time and
inode (the assumption DVC makes too): a file whose stat still matches is not read again.

The digests of the files fieldtest writes are computed on one background thread, so that
a stage's lock record gets them without the stage reading its outputs back:

- a file written through :class:`HashingFile` (every :func:`~fieldtest.io.store.atomic_file`)
  is hashed from the bytes as they go out, while the stage goes on computing;
- a file a library writes by name is hashed once it is complete (:func:`hash_soon`),
  from a file handle opened at once, so the digest is of that file and no later one.

:func:`sha256_file` waits for a digest that is under way. hashlib releases the GIL while it
hashes, so on a second core the hashing costs the stage nothing.

A process that is about to exit calls :func:`abandon`: Python joins the hashing thread at
exit, and a whole-file digest still queued or under way (a day's raw log takes tens of
seconds) would otherwise hold up a Ctrl-C or SIGTERM until it is done.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import hashlib
import io
import os
import threading
from pathlib import Path
from typing import BinaryIO

from fieldtest.io.worker_thread import WorkerThread

#: Bytes gathered before they go to the hashing thread (fewer, larger hand-overs).
_CHUNK = 1 << 20
#: Written bytes a :class:`HashingFile` lets wait for the hashing thread before a write waits.
_QUEUED = 64 << 20
#: Digests remembered for the process.
_KNOWN_MAX = 1024
#: Bytes a whole-file digest reads at a time (between two looks at :func:`abandon`).
_READ = 1 << 20

_lock = threading.Lock()
_known: collections.OrderedDict[tuple, cf.Future] = collections.OrderedDict()
#: The process's hashing thread: one, so the chunks of a file are hashed in order.
_HASHING = WorkerThread("fieldtest-sha256")
#: Bumped by :func:`abandon`: a whole-file digest started before it stops at its next read.
_generation = 0


def _forget_unfinished() -> None:
    for key in [k for k, f in _known.items() if not f.done()]:
        del _known[key]


def _after_fork() -> None:
    # the digests under way in a forked child's parent never finish in it (WorkerThread starts its own thread)
    global _lock
    _lock = threading.Lock()
    _forget_unfinished()


def abandon() -> None:
    """Drop every digest that is not done: the queued ones never start, a whole-file digest under
    way stops at its next read, and a later :func:`sha256_file` reads the file itself.

    For a process about to exit (the command line calls it on its way out, Ctrl-C and SIGTERM
    included). The chunks a :class:`HashingFile` has handed over are still hashed: they are at
    most :data:`_QUEUED` bytes behind its writes.
    """
    global _generation
    with _lock:
        _generation += 1
        for future in _known.values():
            future.cancel()  # only a queued one can be cancelled
        _forget_unfinished()


os.register_at_fork(after_in_child=_after_fork)


def _key(st: os.stat_result, path: Path) -> tuple:
    return str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino


def _remember(key: tuple, digest: cf.Future) -> None:
    with _lock:
        _known[key] = digest
        _known.move_to_end(key)
        while len(_known) > _KNOWN_MAX:
            _known.popitem(last=False)


def _hex(h) -> str:
    return f"sha256:{h.hexdigest()}"


def sha256_now(path: Path) -> str:
    """``sha256:<hex>`` of a file, read now, whatever its size and modification time say."""
    with open(path, "rb") as fh:
        return _hex(hashlib.file_digest(fh, "sha256"))


def sha256_file(path: Path) -> str:
    """``sha256:<hex>`` of a file: remembered while its stat matches, else read now (or awaited)."""
    key = _key(path.stat(), path)
    with _lock:
        pending = _known.get(key)
    if pending is not None:
        try:
            return pending.result()
        except (OSError, cf.CancelledError):
            pass  # the background read failed or was abandoned: read it here, where an error is the caller's
    digest = sha256_now(path)
    done: cf.Future = cf.Future()
    done.set_result(digest)
    _remember(key, done)
    return digest


def hash_soon(path: Path) -> None:
    """Start the digest of a complete file on the hashing thread (a no-op if it is known).

    The file is opened here, so the digest is of this file even if ``path`` is replaced
    before the thread reads it.
    """
    fh = open(path, "rb")  # noqa: SIM115 - the hashing thread closes it
    key = _key(os.fstat(fh.fileno()), path)
    with _lock:
        known = key in _known
    if known:
        fh.close()
        return

    generation = _generation

    def digest() -> str:
        h, buf = hashlib.sha256(), bytearray(_READ)
        view = memoryview(buf)
        with fh:
            while size := fh.readinto(buf):
                if generation != _generation:
                    raise cf.CancelledError(f"the digest of {path} was abandoned")
                h.update(view[:size])
        return _hex(h)

    _remember(key, _HASHING.submit(digest))


class HashingFile(io.RawIOBase):
    """A write-only binary file that hashes what it writes on the hashing thread.

    Sequential writes only (no seek): the digest is of the bytes in the order written,
    which is the file. :meth:`remember` files the digest under the finished file's stat.
    """

    def __init__(self, fh: BinaryIO) -> None:
        super().__init__()
        self._fh = fh
        self._h = hashlib.sha256()
        self._buf = bytearray()
        self._pos = 0
        self._queued: collections.deque[tuple[cf.Future, int]] = collections.deque()
        self._queued_bytes = 0

    def writable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self._fh.fileno()

    def write(self, data) -> int:
        size = memoryview(data).nbytes
        self._fh.write(data)  # a buffered file writes all of it, or raises
        self._buf += data
        self._pos += size
        if len(self._buf) >= _CHUNK:
            self._hand_over()
        return size

    def _hand_over(self) -> None:
        chunk, self._buf = self._buf, bytearray()  # the thread owns the old buffer now
        self._queued.append((_HASHING.submit(self._h.update, chunk), len(chunk)))
        self._queued_bytes += len(chunk)
        while self._queued and (self._queued_bytes > _QUEUED or self._queued[0][0].done()):
            future, size = self._queued.popleft()
            future.result()
            self._queued_bytes -= size

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        if not self._fh.closed:
            self._fh.flush()

    def remember(self, path: Path) -> None:
        """File the digest of everything written under ``path``'s stat (call once ``path`` is this file)."""
        if self._buf:
            self._hand_over()
        _remember(_key(path.stat(), path), _HASHING.submit(lambda: _hex(self._h)))


__all__ = ["HashingFile", "abandon", "hash_soon", "sha256_file", "sha256_now"]
