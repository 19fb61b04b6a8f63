"""``wsn-ugv netem`` / ``python -m netem``: both ports of the netem engine behind one set of
flags, dispatched on ``--transport`` (udp: :mod:`netem.shell.proxy`, zenoh:
:mod:`netem.shell.zenoh_relay`)."""

from __future__ import annotations

import argparse

from netem.shell import proxy, zenoh_relay

__all__ = ["add_arguments", "run", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The UDP proxy's flags, the shared model and output flags, ``--transport`` and the
    relay's ``--robot``/``--zenoh-*`` flags."""
    proxy.add_arguments(parser)
    tr = parser.add_argument_group(
        "transport",
        "udp (default): the modes above. zenoh: relay wsn/ugv/<robot>/raw/{measurement,control}\n"
        "to wsn/ugv/<robot>/{measurement,control} through the same models "
        "(netem/shell/zenoh_relay.py).",
    )
    tr.add_argument("--transport", choices=("udp", "zenoh"), default="udp",
                    help="what to relay: UDP datagrams or Zenoh samples (default udp)")
    zenoh_relay.add_arguments(parser)
    parser.set_defaults(_netem_parser=parser)


def run(args: argparse.Namespace) -> int:
    """Run the port that ``--transport`` names; return the exit code."""
    if getattr(args, "transport", "udp") == "zenoh":
        return zenoh_relay.run(args)
    return proxy.run(args)


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen port."""
    parser = argparse.ArgumentParser(prog="python -m netem")
    add_arguments(parser)
    return run(parser.parse_args(argv))
