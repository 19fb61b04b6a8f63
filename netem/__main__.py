"""``python -m netem``: the netem engine's UDP proxy or Zenoh relay (see :mod:`netem.shell.cli`)."""

import sys

from netem.shell.cli import main

if __name__ == "__main__":
    sys.exit(main())
