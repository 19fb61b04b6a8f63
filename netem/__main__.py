"""``python -m netem``: the wall-clock UDP netem proxy (see :mod:`netem.proxy`)."""

import argparse
import sys

from netem.proxy import add_arguments, run


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the proxy."""
    parser = argparse.ArgumentParser(prog="python -m netem")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
