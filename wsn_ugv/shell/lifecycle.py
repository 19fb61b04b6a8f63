"""Pieces shared by the wall-clock process shells (sensor node, base station, demo).

The shells are thin: they own the sockets, the clock and the files, and feed the
sans-IO objects. Everything here is about I/O, never about control.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import math
import os
import socket
import sys
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from common.limits import MAX_DATAGRAM
from wsn_ugv.shell.args import bind_addr_arg, dest_addr_arg

SOCKET_BUFFER = 1 << 20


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
    transport (with the Zenoh flags) and the live view (with the Rerun flags)."""
    from wsn_ugv.shell.transport import add_zenoh_arguments
    from wsn_ugv.shell.viz import add_rerun_arguments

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


def addr_str(addr: tuple[str, int]) -> str:
    return f"{addr[0]}:{addr[1]}"


def udp_socket(addr: tuple[str, int]) -> socket.socket:
    """A non-blocking UDP socket bound to addr, with room for bursts."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER)
        s.bind(addr)
    except OSError:
        s.close()
        raise
    s.setblocking(False)
    return s


# One receive buffer for the (single-threaded) loop: recvfrom(65535) allocates and
# frees 64 KiB per call, about 40 us after an idle period, on the actuation path.
_RECV_BUF = bytearray(MAX_DATAGRAM)
_RECV_VIEW = memoryview(_RECV_BUF)


def drain(sock: socket.socket, limit: int = 1024) -> list[bytes]:
    """Every datagram queued on the socket now (bounded, so a flood cannot stall us)."""
    out = []
    for _ in range(limit):
        try:
            n, _ = sock.recvfrom_into(_RECV_VIEW)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:
            # e.g. ECONNREFUSED from an earlier send to a closed port: not our input.
            continue
        out.append(bytes(_RECV_VIEW[:n]))
    return out


def send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> bool:
    """sendto that never raises: a full buffer or an absent peer is a lost datagram."""
    try:
        sock.sendto(data, addr)
        return True
    except OSError:
        return False


class CsvStream:
    """A CSV trace written one row at a time and flushed, so a killed process loses nothing."""

    def __init__(self, path: str | Path, fieldnames: list[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", newline="", buffering=1)
        self._w = csv.DictWriter(self._f, fieldnames=fieldnames)
        self._w.writeheader()
        self._f.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow(row)
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def flatten(rec: Any) -> dict[str, Any]:
    """A dataclass record as a flat CSV row (tuples become _r/_l or _x/_y/_theta columns)."""
    out: dict[str, Any] = {}
    for k, v in asdict(rec).items():
        if isinstance(v, tuple):
            names = {"pose": ("x", "y", "theta"), "target": ("x", "y")}.get(k)
            for i, x in enumerate(v):
                suffix = names[i] if names else ("r", "l")[i] if len(v) == 2 else str(i)
                out[f"{k}_{suffix}"] = "" if x is None else x
        else:
            out[k] = "" if v is None else v
    return out


def clean(x: Any) -> Any:
    """JSON-safe: NaN/inf become null, numpy scalars and arrays become Python values."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean(x.tolist())
    if isinstance(x, (np.floating, np.integer)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write JSON so that a reader never sees half a file."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(clean(obj), indent=1, allow_nan=False) + "\n")
    os.replace(tmp, p)


def percentiles_ms(values_ns: Any) -> dict[str, float | None]:
    """p50, p99 and max of a series of ns durations, in ms."""
    v = np.asarray(list(values_ns), dtype=float)
    if len(v) == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {
        "p50": float(np.percentile(v, 50)) / 1e6,
        "p99": float(np.percentile(v, 99)) / 1e6,
        "max": float(v.max()) / 1e6,
        "n": int(len(v)),
    }
