"""``python -m netem``: the netem engine's UDP proxy or Zenoh relay (see :mod:`netem.shell.cli`)."""

import sys

from common.blas import one_blas_thread

one_blas_thread()  # before the engine imports NumPy

from netem.shell.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
