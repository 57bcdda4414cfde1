"""What the benchmark scripts share: medians of timings, and the environment of the commands they time."""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path


def command_env(src: Path | None = None) -> dict[str, str]:
    """The environment of a timed command: this one, with ``src`` first on the path, and with
    Python's compiled bytecode kept, as an installed package has it.

    pip compiles an installed package's modules when it installs them. A source tree has no
    compiled modules until Python first imports them and writes them to ``__pycache__``,
    which ``PYTHONDONTWRITEBYTECODE`` forbids (some machines set it, this project's test
    machine among them): then every command compiles fieldtest's modules again, about 0.4 s
    here. The commands keep their bytecode under this interpreter's prefix (``.venv/pycache``
    for ``make bench``), never beside the sources.
    """
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(Path(sys.prefix) / "pycache")
    if src is not None:
        env["PYTHONPATH"] = str(src)
    return env


def median_time(fn, repeats: int) -> float:
    """Median wall time of ``repeats`` calls of ``fn`` (a shared, noisy machine needs medians)."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)
