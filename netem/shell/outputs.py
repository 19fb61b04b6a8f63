"""What netem's two ports share outside the service: the UDP sockets, the output files
(``--stats``, ``--trace``) and the shutdown (the summary lines, the statistics, the wait for
a stop)."""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import sys
from typing import Any

from common.stats import clean
from netem.shell.trace import TraceWriter
from wsn_io.files import write_json_atomic

__all__ = [
    "SOCKET_BUFFER", "udp_socket", "addr_str", "check_stats_dir", "open_trace",
    "summary_lines", "wait_for_stop", "report_stats",
]

# Enough to absorb ~100 ms host stalls at 10^4 datagrams/s without kernel drops.
SOCKET_BUFFER = 4 * 1024 * 1024


# -- sockets and files --------------------------------------------------------------------------


def udp_socket(addr: tuple[str, int]) -> socket.socket:
    """A non-blocking UDP socket bound to ``addr``, with 4 MiB buffers where allowed."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for opt, force in (
            (socket.SO_RCVBUF, getattr(socket, "SO_RCVBUFFORCE", 33)),
            (socket.SO_SNDBUF, getattr(socket, "SO_SNDBUFFORCE", 32)),
        ):
            try:
                # The *FORCE variants may exceed rmem_max/wmem_max when privileged.
                s.setsockopt(socket.SOL_SOCKET, force, SOCKET_BUFFER)
            except OSError:
                s.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER)
        s.bind(addr)
        s.setblocking(False)
    except OSError:
        s.close()
        raise
    return s


def addr_str(addr: tuple[str, Any]) -> str:
    """``HOST:PORT`` of a socket address."""
    return f"{addr[0]}:{addr[1]}"


def check_stats_dir(path: str | None) -> None:
    """Fail now (OSError), not after the whole run, if ``--stats`` cannot be written."""
    if path:
        stats_dir = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(stats_dir):
            raise OSError(f"--stats {path}: directory {stats_dir} does not exist")


def open_trace(path: str | None) -> TraceWriter | None:
    """The ``--trace`` writer; the service flushes once per loop callback, not per row."""
    return TraceWriter(path, flush_every=1 << 30) if path else None


# -- shutdown -----------------------------------------------------------------------------------


def summary_lines(st: dict[str, Any]) -> list[str]:
    """The human summary of the shutdown statistics (stderr)."""
    lines = []
    for name, ls in st["links"].items():
        d = ls["delay_ms"]
        delay = (
            f"delay ms mean {d['mean']:.3f} p50 {d['p50']:.3f} p99 {d['p99']:.3f} "
            f"max {d['max']:.3f}" if d["mean"] is not None else "no delays"
        )
        extra = f" oversize {ls['oversize']}" if ls.get("oversize") else ""
        if ls.get("queue_dropped"):
            extra += f" (queue-dropped {ls['queue_dropped']})"
        lines.append(
            f"netem: {name}: received {ls['received']} delivered {ls['delivered']} "
            f"dropped {ls['dropped']} reordered {ls['reordered']} pending {ls['pending']}"
            f"{extra}; " + delay
        )
    e = st["added_error_us"]
    if e["n"]:
        lines.append(
            f"netem: added error us ({st['timer']}): p50 {e['p50']:.1f} p99 {e['p99']:.1f} "
            f"max {e['max']:.1f} (n={e['n']})"
        )
    mon = st.get("stall_monitor")
    if mon is not None:
        lines.append(
            f"netem: stalls > {mon['threshold_ms']:g} ms: {mon['stalls']} "
            f"(max {mon['stall_max_ms']:.1f} ms, {mon['by_kind']}); "
            f"sends during stalls {st['sends_in_stalls']}"
        )
    return lines


async def wait_for_stop(
    stop: asyncio.Event, duration: float | None, stop_when: str | None = None
) -> None:
    """Until SIGINT/SIGTERM set ``stop``, ``duration`` seconds (--duration) have passed, or
    the ``--stop-when`` file is written."""
    from wsn_io.lifecycle import StopFile

    waits = [asyncio.ensure_future(stop.wait())]
    if stop_when is not None:
        waits.append(asyncio.ensure_future(StopFile(stop_when).wait()))
    try:
        await asyncio.wait(waits, timeout=duration, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waits:
            w.cancel()


def report_stats(args: argparse.Namespace, stats: dict[str, Any], rt: int | None) -> None:
    """Shutdown statistics: a summary on stderr (unless --quiet) and --stats FILE (JSON)."""
    st = clean(stats)
    st["argv"] = sys.argv
    st["rt_priority"] = rt
    if not args.quiet:
        for line in summary_lines(st):
            print(line, file=sys.stderr)
    if args.stats:
        write_json_atomic(args.stats, st)  # readers never see a half-written file
