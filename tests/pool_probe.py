"""What a process sees of its libraries' thread pools: a pool worker in tests/test_runner.py,
the test process in tests/test_blas_threads.py."""

from __future__ import annotations

import os


def blas_threads() -> list[int]:
    """The threads of each BLAS library this process has loaded (NumPy's and SciPy's OpenBLAS)."""
    import threadpoolctl

    return [lib["num_threads"] for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"]


def thread_pools(variables: tuple[str, ...]) -> dict:
    """``variables`` as this process has them, and the size of each library's thread pool."""
    import numpy  # noqa: F401 (loads OpenBLAS)
    import polars
    import pyarrow

    return {"env": {name: os.environ.get(name) for name in variables},
            "polars": polars.thread_pool_size(), "arrow": pyarrow.cpu_count(),
            "openblas": blas_threads()}
