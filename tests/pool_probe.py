"""What a process-pool worker sees of its libraries' thread pools, for tests/test_runner.py."""

from __future__ import annotations

import ctypes
import os


def _openblas_threads() -> int | None:
    """The threads of the OpenBLAS that NumPy loaded, or None where it cannot be found."""
    with open("/proc/self/maps") as fh:
        libs = sorted({line.split()[-1] for line in fh if "openblas" in line and ".so" in line})
    for path in libs:
        lib = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_", "openblas_get_num_threads"):
            if hasattr(lib, name):
                return int(getattr(lib, name)())
    return None


def thread_pools(variables: tuple[str, ...]) -> dict:
    """``variables`` as this process has them, and the size of each library's thread pool."""
    import numpy  # noqa: F401 (loads OpenBLAS)
    import polars
    import pyarrow

    return {"env": {name: os.environ.get(name) for name in variables},
            "polars": polars.thread_pool_size(), "arrow": pyarrow.cpu_count(),
            "openblas": _openblas_threads() if os.path.exists("/proc/self/maps") else None}
