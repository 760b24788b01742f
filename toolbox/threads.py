"""One BLAS thread for the toolbox's small dense linear algebra.

The toolbox's matrices are small (12 x 12 loops, the 16 x 16 exponentials of the
sample-time analysis, LMIs of a few hundred rows): on them the threads of a
multi-threaded BLAS only add synchronisation, and on a loaded machine they wait for
cores (BENCHMARKS.md, "Loading a design": the sample-time check, one thread against
the default). The numpy runtime :mod:`fmu_qpid` neither needs this nor imports it
(its step's operations are below OpenBLAS's threading threshold).
"""

from __future__ import annotations

import os
from contextlib import AbstractContextManager

from threadpoolctl import threadpool_limits

#: The thread-count variables of OpenBLAS, OpenMP and MKL.
VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_thread_by_default() -> bool:
    """Run this process and its children on one BLAS/OpenMP thread, unless the user
    chose a count (any of :data:`VARIABLES` set: then nothing changes).

    The variables are set to 1 (read by the libraries loaded later and by child
    processes, e.g. dask workers) and the pools of the libraries loaded already are
    limited to one thread (threadpoolctl). Returns whether anything was changed.
    """
    if any(v in os.environ for v in VARIABLES):
        return False
    for v in VARIABLES:
        os.environ[v] = "1"
    threadpool_limits(limits=1)
    return True


def single_threaded() -> AbstractContextManager:
    """A context in which the BLAS/OpenMP libraries loaded now run on one thread
    (threadpoolctl; restored on exit): for the toolbox's hot paths called from Python,
    where the CLI's :func:`one_thread_by_default` has not run."""
    return threadpool_limits(limits=1)
