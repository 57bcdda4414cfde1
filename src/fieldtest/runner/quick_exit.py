"""Ending a process without the interpreter's teardown of every module it loaded.

On a normal exit Python finalises each loaded module. With scipy, matplotlib, polars,
pyarrow and statsmodels loaded, that takes about a second (0.8–1.0 s measured on a 2-core
machine) and does nothing for the user: every file fieldtest writes is complete and
closed before the command returns. :func:`quick_exit` does what an exit must do, in the
interpreter's own order, and then ends the process at once:

1. waits for the threads that are not daemons (as the interpreter does at exit);
2. runs the ``atexit`` functions: log handlers flushed, a process pool's semaphores freed,
   temporary folders removed, a coverage tool's data saved;
3. flushes standard output and standard error;
4. ends the process with the exit status (``os._exit``).

Under a profiler or a tracer (cProfile, pyinstrument, a debugger), which write their output
after the program returns, exit is left to the interpreter.
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
from typing import NoReturn


def status_of(code: object) -> int:
    """The exit status ``sys.exit(code)`` gives: None is 0, an integer itself, anything else
    is printed to standard error and gives 1."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def quick_exit(code: object = 0) -> NoReturn:
    """Exit as ``sys.exit(code)`` would, without the teardown of the loaded modules."""
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(code)
    status = status_of(code)
    threading._shutdown()  # what the interpreter calls first on its way out: joins non-daemon threads
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
    except (OSError, ValueError):  # a closed pipe: the interpreter's own exit gives 120 here
        status = status or 120
    try:
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os._exit(status)
