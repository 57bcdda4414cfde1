"""One writer per output folder: ``run``, the stage commands, ``batch``, ``report`` and ``predict``.

The lock is an OS file lock (``filelock``) on ``OUT/.fieldtest-out.lock``: the kernel releases
it when its holder exits, however it dies, so a lock left by a killed process never blocks.
Beside it, ``OUT/.fieldtest-out.holder.json`` says who holds it (PID, host, command, since),
for the message the second writer gets.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

from fieldtest.errors import BusyError
from fieldtest.io.store import write_json

LOCK_NAME = ".fieldtest-out.lock"
HOLDER_NAME = ".fieldtest-out.holder.json"


def holder(out: Path) -> dict:
    """Who holds (or last held) the lock on ``out``: ``pid``, ``host``, ``command``, ``since``."""
    try:
        return json.loads((out / HOLDER_NAME).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}


@contextlib.contextmanager
def out_lock(out: Path, *, wait: bool = False) -> Iterator[None]:
    """Hold the output folder's lock for the block.

    Raises
    ------
    BusyError
        When another process holds it and ``wait`` is False; the message names that process.
    """
    from filelock import FileLock, Timeout

    out.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(out / LOCK_NAME), timeout=-1 if wait else 0)
    try:
        lock.acquire()
    except Timeout:
        who = holder(out)
        desc = (f"PID {who.get('pid', '?')} on {who.get('host', '?')} ({who.get('command', '?')}, since "
                f"{who.get('since', '?')})") if who else "another process"
        raise BusyError(f"is being written by {desc}", file=str(out),
                        hint="Wait for it, or pass --wait to queue behind it.") from None
    try:
        write_json(out / HOLDER_NAME, {"pid": os.getpid(), "host": socket.gethostname(),
                                       "command": " ".join(["fieldtest", *sys.argv[1:]])[:300],
                                       "since": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")})
        yield
    finally:
        with contextlib.suppress(OSError):
            (out / HOLDER_NAME).unlink()
        lock.release()
