"""OpenBLAS kept to one thread while a run's stages compute.

NumPy and SciPy each bring an OpenBLAS, and each starts one thread per core. fieldtest's
BLAS work is narrow: normal equations of a few columns, small least-squares problems. Such
calls gain nothing from a second thread, but after each one OpenBLAS's threads spin for a
while before they sleep, and take a core from the CSV parser, the filters and the writes
behind the stages. On the one-hour run on two cores the spinning was about 15 % of the
process's CPU time (1.2-1.5 s). The limit is set with threadpoolctl, for the stages of a
run and the campaign step only: a notebook's own NumPy keeps its threads.

A user who sets ``OPENBLAS_NUM_THREADS`` or ``MKL_NUM_THREADS`` keeps what they set. The
workers of ``--jobs N`` start with both at 1 (:mod:`fieldtest.runner.pool`), so the limit
has nothing to change there.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

#: The variables that size a BLAS library's threads; one set in the environment is left as it is.
BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """The BLAS libraries this process has loaded run on one thread inside; as they were after."""
    if any(name in os.environ for name in BLAS_VARIABLES):
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
