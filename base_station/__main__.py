"""`python -m base_station`: the base station process (as `wsn-ugv base`)."""

import sys

from common.blas import one_blas_thread

one_blas_thread()  # before the shell imports NumPy

from base_station.shell import main  # noqa: E402

sys.exit(main())
