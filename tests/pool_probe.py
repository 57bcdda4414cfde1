"""What a process-pool worker sees of its libraries' thread pools, for tests/test_runner.py."""

from __future__ import annotations

import os


def thread_pools(variables: tuple[str, ...]) -> dict:
    """``variables`` as this process has them, and the size of each library's thread pool."""
    import numpy  # noqa: F401 (loads OpenBLAS)
    import polars
    import pyarrow
    import threadpoolctl

    return {"env": {name: os.environ.get(name) for name in variables},
            "polars": polars.thread_pool_size(), "arrow": pyarrow.cpu_count(),
            "openblas": [lib["num_threads"] for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"]}
