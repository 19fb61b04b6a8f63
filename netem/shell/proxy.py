"""The UDP port of the netem engine: datagrams in from sockets, out with ``sendto``.

Each datagram is timestamped with the kernel's receive time (``SO_TIMESTAMPNS``, on
CLOCK_MONOTONIC; the read's own time only if the stamp is missing or from a stepped clock),
fed to the sans-IO :class:`netem.engine.NetemEngine` (eq. (2) delay, eqs. (3)-(4) Bernoulli
loss, section 2.1 of the seed paper) and sent at its release time by
:class:`netem.shell.service.NetemService`: one re-armed timerfd, a short bounded release spin, a
learnt timer advance (``--timer-advance auto``) that centres the added error on zero,
SCHED_FIFO and mlockall where permitted (``--rt-priority``).  A release that comes due while
a batch of arrivals is being read is sent from the read loop.  A datagram longer than
:data:`common.limits.MAX_DATAGRAM` is dropped and counted (``oversize``).

The proxy's added error is actual send time - scheduled release (``t_in + delay``), recorded
for every datagram and summarised (p50/p99/max, us) in the shutdown statistics, also with the
sends that overlap a detected process stall (:class:`wsn_io.rtclock.StallMonitor`) or a
host stall (the host probe, :mod:`wsn_io.hostprobe`) left out, beside the host probe's
own figures.

Modes
-----
single link:   ``--listen A --forward B``: datagrams arriving at A are sent to B (direction
               ``--direction``, default ``sc``); replies from B are not relayed.
two directions: ``--sensor-side A --base-side B --sensor S --base C``: the sensor node sends to
               A and the proxy forwards to C from B (direction ``sc``, stream 0); the base
               station sends to B and the proxy forwards to S from A (direction ``ca``,
               stream 1).  So each side sees the proxy as its peer.

Trace rows (``--trace``) are written when a datagram's fate is final: dropped ones at
arrival, delivered ones at their actual send, whose time is ``t_out_ns``; ``delay_ns`` stays
the sampled delay of eq. (2), so ``t_out_ns - t_in_ns - delay_ns`` is the proxy's own added
error.  Datagrams still pending at shutdown get an empty ``t_out_ns`` with ``dropped=0``.

Control (``--control``, UDP, one JSON object per datagram, one JSON reply)::

    {"cmd": "set", "direction": "sc", "eta": 0.02, "phi": 0.01, "cap": null, "loss": 0.3}
    {"cmd": "set", "gemodel": [0.01, 0.25, 1, 0], "duplicate": 0.05,
     "delay_trace": "/abs/path.csv", "delay_trace_mode": "replay"}
    {"cmd": "stats"}        {"cmd": "config"}

``direction`` may be a link name, ``both``/``all`` or omitted (= all links); a parameter left
out is unchanged, ``"cap": null`` removes the cap.  Changes apply to datagrams that arrive
afterwards; the reply's ``from_seq`` gives, per link, the first seq they apply to.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass
from typing import Any

from common.limits import MAX_DATAGRAM
from netem.engine import NetemEngine
from netem.link import Link
from netem.shell.flags import (
    UsageError,
    add_model_arguments,
    add_output_arguments,
    fail,
    link_from_args,
    per_direction_flags,
)
from netem.shell.outputs import (
    addr_str,
    check_stats_dir,
    open_trace,
    report_stats,
    udp_socket,
    wait_for_stop,
)
from netem.shell.service import NetemService
from netem.shell.trace import TraceWriter
from wsn_io.args import (
    bind_addr_arg,
    dest_addr_arg,
    name_arg,
    parse_addr,
)
from wsn_io.hostprobe import apply_realtime, undo_realtime
from wsn_io.keyfiles import control_token_for
from wsn_io.sockets import enable_timestamps, kernel_time_ns, realtime_offset_ns

__all__ = ["add_arguments", "run", "NetemProxy", "LinkSpec", "parse_addr"]

# Reading is bounded per readiness so a flood cannot starve the release timer.
MAX_DRAIN = 512


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the UDP proxy's flags to ``parser``: its two modes, the model and the outputs."""
    parser.description = (
        "Wall-clock UDP network emulator: shifted-exponential delay (eq. (2)) and Bernoulli\n"
        "loss (eqs. (3)-(4)) per direction, on 127.0.0.1 by default.\n"
        "Addresses are HOST:PORT (IPv4; ':PORT' or 'PORT' means 127.0.0.1). Port 0 binds an\n"
        "ephemeral port; the 'netem: ready {json}' line on stderr reports the actual ones.\n"
        "SIGINT/SIGTERM: flush the trace, print statistics (stderr, --stats), exit 0."
    )
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = (
        "examples:\n"
        "  python -m netem --listen :9000 --forward :9001 --eta 0.02 --phi 0.01 --loss 0.1 \\\n"
        "      --seed 1 --trace out/trace.csv --stats out/stats.json --control :9100\n"
        "  python -m netem --sensor-side :9000 --base-side :9010 --sensor :9001 --base :9011 \\\n"
        "      --sc-eta 0.02 --sc-phi 0.01 --sc-loss 0.1 --ca-eta 0.02 --ca-phi 0.01 \\\n"
        "      --ca-loss 0.3 --cap 0.19 --seed 1 --control :9100\n"
        "  python -m netem.shell.ctl --control :9100 --direction sc --loss 0.3 --eta 0.05\n"
    )
    single = parser.add_argument_group("single-link mode")
    single.add_argument("--listen", type=bind_addr_arg, metavar="HOST:PORT",
                        help="socket that receives the datagrams to delay")
    single.add_argument("--forward", type=dest_addr_arg, metavar="HOST:PORT",
                        help="where delayed datagrams are sent (replies are not relayed)")
    single.add_argument("--direction", type=name_arg, default="sc", metavar="NAME",
                        help="link name in traces and stats (default sc; 'ca' uses stream 1, "
                             "the same random stream as the ca direction of two-direction mode)")
    two = parser.add_argument_group(
        "two-direction mode (sensor node <-> base station)",
        "sc (stream 0): sensor -> SENSOR_SIDE ... BASE_SIDE -> base\n"
        "ca (stream 1): base -> BASE_SIDE ... SENSOR_SIDE -> sensor",
    )
    two.add_argument("--sensor-side", type=bind_addr_arg, metavar="HOST:PORT",
                     help="proxy socket the sensor node sends to (and receives ca from)")
    two.add_argument("--base-side", type=bind_addr_arg, metavar="HOST:PORT",
                     help="proxy socket the base station sends to (and receives sc from)")
    two.add_argument("--sensor", type=dest_addr_arg, metavar="HOST:PORT",
                     help="the sensor node's address (destination of the ca direction)")
    two.add_argument("--base", type=dest_addr_arg, metavar="HOST:PORT",
                     help="the base station's address (destination of the sc direction)")
    add_model_arguments(parser)
    add_output_arguments(parser)
    parser.set_defaults(_netem_parser=parser)


# -- the port -------------------------------------------------------------------------------------


@dataclass
class LinkSpec:
    """One direction: a Link, the socket it reads, the socket it sends from, the destination."""

    link: Link
    in_sock: socket.socket
    out_sock: socket.socket
    dest: tuple[str, int]


def _kernel_drops(sockets: list[socket.socket]) -> dict[str, int] | None:
    """Receive-queue overflow drops per socket from /proc/net/udp (matched by inode)."""
    try:
        inodes = {os.fstat(s.fileno()).st_ino: addr_str(s.getsockname()) for s in sockets}
        out: dict[str, int] = {}
        with open("/proc/net/udp") as f:
            next(f)
            for line in f:
                parts = line.split()
                if len(parts) >= 13 and int(parts[9]) in inodes:
                    out[inodes[int(parts[9])]] = int(parts[12])
        return out
    except (OSError, ValueError, StopIteration):
        return None


def _sender(sock: socket.socket, dest: tuple[str, int]) -> Any:
    sendto = sock.sendto
    return lambda data: sendto(data, dest)


class NetemProxy:
    """The UDP port: reads each link's socket into a :class:`NetemService` on the running
    loop, which sends the released datagrams from the link's out socket.

    The keyword arguments are those of :class:`netem.shell.service.NetemService`.
    """

    def __init__(self, links: list[LinkSpec], **kw: Any) -> None:
        self.links = links
        self.engine = NetemEngine(spec.link for spec in links)
        self.service = NetemService(
            self.engine,
            {spec.link.direction: _sender(spec.out_sock, spec.dest) for spec in links},
            extra_stats=self._kernel_stats,
            **kw,
        )

    @property
    def timer_backend(self) -> str:
        """The release timer in use: ``timerfd`` or ``asyncio``."""
        return self.service.timer_backend

    def start(self) -> None:
        """Register the sockets with the loop, serve the control endpoint, start the monitor."""
        for spec in self.links:
            enable_timestamps(spec.in_sock)
        for spec in self.links:
            self.service.add_reader(spec.in_sock.fileno(), self._on_readable, spec)
        self.service.start()

    def _on_readable(self, spec: LinkSpec) -> None:
        svc = self.service
        direction = spec.link.direction
        recvmsg = spec.in_sock.recvmsg
        mono = time.monotonic_ns
        off = realtime_offset_ns()
        for _ in range(MAX_DRAIN):
            try:
                # One byte more than the limit, so that a longer datagram shows as oversize.
                data, anc, _, _ = recvmsg(MAX_DATAGRAM + 1, 64)
            except BlockingIOError:
                break
            except OSError:
                # e.g. a queued ICMP error; the proxy only relays bytes, so count and go on.
                svc.recv_errors += 1
                break
            now = mono()
            # The datagram's arrival is when the kernel received it (SO_TIMESTAMPNS), not
            # when this loop got to it: the delay of eq. (2) runs from the real arrival, and
            # a loop that reads late shows (read_lag_us) instead of shifting every delay.
            t = kernel_time_ns(anc, now, off)
            svc.arrive(direction, data, t, now - t)
            if now >= svc.release_due_ns:
                svc.release_due()
        svc.arrivals_done()

    def handle_command(self, req: Any) -> dict[str, Any]:
        """Apply one control request (a decoded JSON object); return the reply object."""
        return self.service.handle_command(req)

    def _kernel_stats(self) -> dict[str, Any]:
        drops = _kernel_drops([spec.in_sock for spec in self.links])
        return {} if drops is None else {"kernel_rx_drops": drops}

    def stats(self, events: int = 100) -> dict[str, Any]:
        """The service's statistics plus the sockets' kernel receive drops."""
        return self.service.stats(events)

    def close(self) -> None:
        """Stop reading, account for pending datagrams, flush the trace; idempotent."""
        self.service.close()


# -- configuration from flags ---------------------------------------------------------------


_Plan = tuple[dict[str, tuple[str, int]], list[tuple[str, str, str, tuple[str, int], Any]]]


def _build_specs(args: argparse.Namespace) -> _Plan:
    """Validate the mode; return ({socket role: bind address}, [(direction, in role, out role,
    destination, per-direction flag prefix)])."""
    single = [args.listen, args.forward]
    two = [args.sensor_side, args.base_side, args.sensor, args.base]
    per_dir = per_direction_flags(args)
    if any(v is not None for v in single) and any(v is not None for v in two):
        raise UsageError(
            "choose one mode: --listen/--forward (single link) or "
            "--sensor-side/--base-side/--sensor/--base (two directions), not both"
        )
    if any(v is not None for v in single):
        if None in single:
            raise UsageError("single-link mode needs both --listen and --forward")
        if per_dir:
            raise UsageError(
                "--sc-*/--ca-* flags are for two-direction mode; use --eta/--phi/--cap/--loss "
                "(and --gemodel/--duplicate/--delay-trace)"
            )
        if args.listen == args.forward:
            raise UsageError("--forward must differ from --listen (it would loop)")
        # A separate ephemeral sending socket, so replies never re-enter the link.
        roles = {"listen": args.listen, "out": (args.listen[0], 0)}
        return roles, [(args.direction, "listen", "out", args.forward, None)]
    if any(v is not None for v in two):
        names = ("--sensor-side", "--base-side", "--sensor", "--base")
        missing = [f for f, v in zip(names, two, strict=True) if v is None]
        if missing:
            raise UsageError(f"two-direction mode needs {', '.join(missing)}")
        if args.sensor_side == args.base_side and args.sensor_side[1] != 0:
            raise UsageError("--sensor-side and --base-side must be different sockets")
        own = {args.sensor_side, args.base_side}
        if args.sensor in own or args.base in own:
            raise UsageError("--sensor/--base must not be one of the proxy's own sockets")
        roles = {"sensor_side": args.sensor_side, "base_side": args.base_side}
        return roles, [
            ("sc", "sensor_side", "base_side", args.base, "sc"),
            ("ca", "base_side", "sensor_side", args.sensor, "ca"),
        ]
    raise UsageError(
        "no mode given: use --listen HOST:PORT --forward HOST:PORT, or "
        "--sensor-side/--base-side/--sensor/--base"
    )


async def _amain(args: argparse.Namespace, plan: _Plan, links: dict[str, Link]) -> int:
    loop = asyncio.get_running_loop()
    roles, dirs = plan
    opened: list[socket.socket] = []
    proxy: NetemProxy | None = None
    trace: TraceWriter | None = None
    try:
        socks = {}
        for role, addr in roles.items():
            socks[role] = udp_socket(addr)
            opened.append(socks[role])
        control = None
        token = control_token_for(args, "netem")
        if args.control is not None:
            control = udp_socket(args.control)
            opened.append(control)
        specs = []
        for direction, in_role, out_role, dest, _ in dirs:
            specs.append(LinkSpec(links[direction], socks[in_role], socks[out_role], dest))
        check_stats_dir(args.stats)
        trace = open_trace(args.trace)
    except OSError as e:
        for s in opened:
            s.close()
        print(f"netem: error: {e}", file=sys.stderr)
        return 1
    except ValueError as e:  # the control token file
        for s in opened:
            s.close()
        print(f"netem: error: {e}", file=sys.stderr)
        return 2

    realtime = apply_realtime("netem", args.rt_priority, args.cpus)
    rt = realtime["rt_priority"]

    from wsn_io.viz import sink_from_args

    sink = sink_from_args(args, "netem")
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        proxy = NetemProxy(
            specs,
            trace=trace,
            control_sock=control,
            timer=args.timer,
            stall_monitor=args.stall_monitor,
            advance=args.timer_advance,
            stall_threshold_ms=args.stall_threshold_ms,
            sink=sink,
            control_token=token,
            spin_ns=args.release_spin,
            host_probe=args.host_probe,
            max_rate_hz=args.max_rate,
        )
        # Startup garbage is long-lived: keep the collector from re-scanning it mid-run (a full
        # collection with scipy loaded takes ~20 ms, so do it before anything is timed).
        gc.collect()
        gc.freeze()
        proxy.start()
        if args.timer == "timerfd" and proxy.timer_backend != "timerfd":
            print("netem: warning: timerfd unavailable, using asyncio timers", file=sys.stderr)
        ready = {
            "links": {
                s.link.direction: {
                    "in": addr_str(s.in_sock.getsockname()),
                    "out": addr_str(s.out_sock.getsockname()),
                    "dest": addr_str(s.dest),
                    **s.link.config(),
                }
                for s in specs
            },
            "control": addr_str(control.getsockname()) if control else None,
            "timer": proxy.timer_backend,
            "rt_priority": rt,
            "realtime": realtime,
            "pid": os.getpid(),
        }
        print("netem: ready " + json.dumps(ready), file=sys.stderr, flush=True)
        await wait_for_stop(stop, args.duration, args.stop_when)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        if proxy is not None:
            proxy.close()
        elif trace is not None:
            trace.close()
        sink.close()
    report_stats(args, proxy.stats(), rt)
    for s in opened:
        s.close()
    undo_realtime(realtime)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the UDP proxy for parsed ``args`` (see :func:`add_arguments`); the exit code."""
    try:
        plan = _build_specs(args)
        links = {d: link_from_args(args, d, prefix) for d, *_, prefix in plan[1]}
    except UsageError as e:
        return fail(args, str(e))
    try:
        return asyncio.run(_amain(args, plan, links))
    except KeyboardInterrupt:
        return 0
