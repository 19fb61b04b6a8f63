"""`python -m sensor_node`: the sensor node process (as `wsn-ugv sensor`)."""

import sys

from common.blas import one_blas_thread

one_blas_thread()  # before the shell imports NumPy

from sensor_node.shell import main  # noqa: E402

sys.exit(main())
