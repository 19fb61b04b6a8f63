"""Process life-cycle of the wall-clock shells: the flags every process has, and the
run wrapper that turns bad input into exit 2 and I/O errors into exit 1."""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Callable
from typing import Any

from wsn_ugv.shell.args import bind_addr_arg, dest_addr_arg
from wsn_ugv.shell.keyfiles import add_key_arguments
from wsn_ugv.shell.transport import add_zenoh_arguments
from wsn_ugv.shell.viz import add_rerun_arguments

# argparse types for an address to bind (port 0 allowed) and one to send to.
bind_addr = bind_addr_arg
dest_addr = dest_addr_arg


def add_process_arguments(
    p: argparse.ArgumentParser,
    listen: str,
    peer: str,
    listen_help: str,
    peer_help: str,
    out_help: str,
) -> None:
    """The flags every process shell has: addresses, scenario, config, robot, output folder,
    transport (with the Zenoh flags), the live view (with the Rerun flags) and the key of the
    datagram MAC (``--key-file``/``--insecure``)."""
    p.add_argument(
        "--listen",
        type=bind_addr,
        default=bind_addr(listen),
        help=f"{listen_help} (default {listen})",
    )
    p.add_argument(
        "--peer", type=dest_addr, default=dest_addr(peer), help=f"{peer_help} (default {peer})"
    )
    p.add_argument("--scenario", default="e", help="scenario preset (default e)")
    p.add_argument("--config", default=None, help="TOML file merged over the defaults")
    p.add_argument("--robot", default="ugv1", help="robot id (default ugv1)")
    p.add_argument("--out", default=None, help=out_help)
    p.add_argument(
        "--transport",
        choices=["udp", "zenoh"],
        default="udp",
        help="udp (--listen/--peer) or zenoh (keys wsn/ugv/<robot>/...; default udp)",
    )
    add_zenoh_arguments(p, raw_flag=True)
    add_rerun_arguments(p)
    add_key_arguments(p)


def run_process(name: str, make: Callable[[], Any]) -> int:
    """Build a process shell and run its ``run()`` coroutine; exit 2 on bad input, 1 on I/O."""
    try:
        proc = make()
    except ValueError as e:  # ConfigError is a ValueError
        print(f"{name}: error: {e}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(proc.run())
    except OSError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        return 1


