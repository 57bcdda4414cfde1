"""Marks of how a process ends (an atexit function, a module torn down), for tests/test_exit.py."""

from __future__ import annotations

import atexit
import os


class _Teardown:
    """Says so in ``path`` when the interpreter tears this module down."""

    def __init__(self, path: str) -> None:
        self.path, self.open = path, open  # late in the teardown, builtins are gone

    def __del__(self) -> None:
        with self.open(self.path, "a") as fh:
            fh.write("module teardown\n")


def _append(path: str, line: str) -> None:
    with open(path, "a") as fh:
        fh.write(line + "\n")


def leave_marks(path: str) -> int:
    """An atexit function and a module-level object that mark ``path`` when the process ends."""
    global KEEP
    atexit.register(_append, path, "atexit")
    KEEP = _Teardown(path)
    return os.getpid()
