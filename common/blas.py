"""One BLAS thread per process: the one place that sets it, called by every entry point.

Every matrix here is at most 4x4: a multi-threaded BLAS only spins its threads (it doubled
the CPU time of ``table1`` and competes with the real-time processes on 2 cores). The
processes' ``__main__`` modules, the ``wsn-ugv`` command, the batch runner's jobs
(:mod:`wsn_ugv.app.execution`) and the test suite call :func:`one_blas_thread` before they
import NumPy; child processes inherit the environment. Standard library only, so that it
can run before anything else loads.
"""

from __future__ import annotations

import os
import sys

__all__ = ["BLAS_VARIABLES", "one_blas_thread"]

#: The thread-count variables of OpenBLAS, OpenMP and MKL.
BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> bool:
    """Ask for one BLAS thread, unless the user set a thread count.

    Sets each of :data:`BLAS_VARIABLES` that is unset to ``"1"`` (an explicit setting by
    the user wins). The variables act when NumPy loads; in a process that loaded it already
    (a Dask worker started by ``dask worker``), the BLAS libraries loaded are limited to one
    thread at run time too (threadpoolctl), unless the user set a variable.

    Returns
    -------
    bool
        True if this call changed anything (a variable was unset, or a loaded BLAS was
        limited); False if every variable was set already.
    """
    unset = [v for v in BLAS_VARIABLES if v not in os.environ]
    if not unset:
        return False
    user_set = len(unset) < len(BLAS_VARIABLES)
    for var in unset:
        os.environ[var] = "1"
    if "numpy" in sys.modules and not user_set:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1, user_api="blas")
    return True
