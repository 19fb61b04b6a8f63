"""Shared pieces of wsn-ugv: models, configuration, costs, wire format, shells."""

import os

# Every matrix here is at most 4x4: a multi-threaded BLAS only spins its threads (it
# doubled the CPU time of `table1` and competes with the real-time processes on 2
# cores). Set before numpy loads; an explicit setting by the user wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
