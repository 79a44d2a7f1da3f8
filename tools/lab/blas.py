"""One BLAS thread for the tools that make many small BLAS calls (call before numpy loads).

Threads only contend on a shared 2-core machine: ``tools/build_prior.py`` took
132 s with the default threads and 27 s single-threaded under load.
"""

from __future__ import annotations

import os

_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> None:
    """Default every BLAS/OpenMP thread count to 1 (an explicit setting is kept)."""
    for var in _VARS:
        os.environ.setdefault(var, "1")
