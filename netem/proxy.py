"""Wall-clock UDP netem proxy: the sans-IO :class:`netem.link.Link` driven by asyncio.

Each datagram is timestamped on arrival with ``time.monotonic_ns()``, fed to its Link
(eq. (2) delay, eqs. (3)-(4) Bernoulli loss, section 2.1 of the seed paper) and sent with
``sendto`` at its release time.  One re-armed kernel timer (a timerfd with an absolute
deadline, :class:`wsn_ugv.shell.rtclock.AbsTimer`) covers the earliest release of all links; the
proxy never spins, since on a 2-core machine the spin would steal the CPU of the emulated
sensor node and base station.  Instead it arms the timer early by its learnt median wake-up
latency (``--timer-advance auto``) and sends what is due by the time it wakes, which centres
its added error on zero; ``--rt-priority`` removes most of the remaining tail, which comes
from waiting in the run queue behind other processes.

The proxy's added error is actual send time - scheduled release (``t_in + delay``), recorded
for every datagram and summarised (p50/p99/max, us) in the shutdown statistics, also with the
sends that overlap a detected process stall (:class:`wsn_ugv.shell.rtclock.StallMonitor`) left out.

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
import math
import os
import signal
import socket
import sys
import time
from array import array
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from common.limits import MAX_DATAGRAM, MAX_UDP_PAYLOAD
from netem.delay import ShiftedExponentialDelay
from netem.link import Link, PacketRecord
from netem.loss import BernoulliLoss
from netem.trace import TraceWriter
from wsn_ugv.shell.args import (
    MAX_ADVANCE_NS,
    MAX_SECONDS,
    advance_arg,
    bind_addr_arg,
    cap_arg,
    dest_addr_arg,
    name_arg,
    parse_addr,
    positive_seconds_arg,
    prob_arg,
    rt_priority_arg,
    seconds_arg,
    seed_arg,
    threshold_ms_arg,
    use_rt_priority,
)
from wsn_ugv.shell.keyfiles import authorize, control_token_for
from wsn_ugv.shell.rtclock import AbsTimer, StallMonitor, set_timer_slack, summarize_ns

__all__ = ["add_arguments", "run", "NetemProxy", "LinkSpec", "parse_addr"]

# Reading is bounded per readiness so a flood cannot starve the release timer.
MAX_DRAIN = 512
# Enough to absorb ~100 ms host stalls at 10^4 datagrams/s without kernel drops.
SOCKET_BUFFER = 4 * 1024 * 1024
# Timer advance (see NetemProxy): learnt from the last ADVANCE_WINDOW genuine timer wake-ups.
ADVANCE_WINDOW = 256
ADVANCE_UPDATE_EVERY = 32
MAX_AUTO_ADVANCE_NS = 500_000
STREAMS = {"sc": 0, "ca": 1}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the proxy's flags to ``parser`` (for ``python -m netem`` or ``wsn-ugv netem``)."""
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
        "  python -m netem.ctl --control :9100 --direction sc --loss 0.3 --eta 0.05\n"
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
    model = parser.add_argument_group(
        "network model (section 2.1 of the paper)",
        "--eta/--phi/--cap/--loss apply to every link; in two-direction mode the --sc-* and\n"
        "--ca-* flags override them per direction. Defaults: no delay, no cap, no loss.",
    )
    model.add_argument("--eta", type=seconds_arg, metavar="S",
                       help="minimum delay eta of eq. (2), seconds")
    model.add_argument("--phi", type=seconds_arg, metavar="S",
                       help="exponential scale phi of eq. (2), seconds (mean delay eta+phi)")
    model.add_argument("--cap", type=cap_arg, metavar="S",
                       help="truncate the delay at S seconds (conditioned, not clamped), "
                            "or 'none'")
    model.add_argument("--loss", type=prob_arg, metavar="P", help="dropout probability in [0, 1)")
    for d in ("sc", "ca"):
        model.add_argument(f"--{d}-eta", type=seconds_arg, metavar="S", help=f"eta for {d}")
        model.add_argument(f"--{d}-phi", type=seconds_arg, metavar="S", help=f"phi for {d}")
        model.add_argument(f"--{d}-cap", type=cap_arg, metavar="S", help=f"cap for {d}")
        model.add_argument(f"--{d}-loss", type=prob_arg, metavar="P", help=f"loss for {d}")
    model.add_argument("--seed", type=seed_arg, default=0,
                       help="seed of all random decisions (default 0); links use "
                            "SeedSequence([seed, stream, 0|1]), stream 0 = sc, 1 = ca")
    out = parser.add_argument_group("outputs and control")
    out.add_argument("--trace", metavar="FILE",
                     help="CSV trace, one row per datagram, flushed continuously")
    out.add_argument("--stats", metavar="FILE", help="write shutdown statistics as JSON here")
    out.add_argument("--control", type=bind_addr_arg, metavar="HOST:PORT",
                     help="UDP control endpoint for live reconfiguration (JSON; see netem-ctl)")
    out.add_argument("--control-token-file", metavar="FILE",
                     help="refuse control requests without this token (netem-ctl --token-file;"
                          " default $WSN_UGV_CONTROL_TOKEN_FILE); required for a --control "
                          "address other than loopback")
    out.add_argument("--timer", choices=("timerfd", "asyncio"), default="timerfd",
                     help="release timer: one absolute timerfd (default; falls back to asyncio "
                          "where unavailable) or asyncio loop.call_at (ms-granular, baseline)")
    out.add_argument("--timer-advance", type=advance_arg, default="auto", metavar="auto|US",
                     help="wake this many us before each release and send what is due by "
                          "then; 'auto' (default) learns the median timer wake-up latency so "
                          "the proxy's added error is centred on 0; 0 disables")
    out.add_argument("--rt-priority", type=rt_priority_arg, metavar="N",
                     help="run the proxy under SCHED_FIFO priority N (1-99; needs root or "
                          "CAP_SYS_NICE). Cuts the run-queue waits behind the other processes "
                          "on a small machine; safe because the proxy never spins")
    out.add_argument("--stall-monitor", action=argparse.BooleanOptionalAction, default=True,
                     help="detect process stalls > 5 ms and report them separately "
                          "(default on)")
    out.add_argument("--stall-threshold-ms", type=threshold_ms_arg, default=5.0, metavar="MS",
                     help="lateness of the monitor's 10 ms tick that counts as a stall "
                          "(default 5)")
    out.add_argument("--duration", type=positive_seconds_arg, metavar="S",
                     help="exit cleanly after S seconds (default: run until SIGINT/SIGTERM)")
    out.add_argument("--quiet", action="store_true",
                     help="only the ready line and errors on stderr, no summary")
    from wsn_ugv.shell.viz import add_rerun_arguments

    add_rerun_arguments(parser)
    tr = parser.add_argument_group(
        "transport",
        "udp (default): the modes above. zenoh: relay wsn/ugv/<robot>/raw/{measurement,control}\n"
        "to wsn/ugv/<robot>/{measurement,control} through the same models (netem/zenoh_relay.py).",
    )
    tr.add_argument("--transport", choices=("udp", "zenoh"), default="udp",
                    help="what to relay: UDP datagrams or Zenoh samples (default udp)")
    from netem.zenoh_relay import add_arguments as add_relay_arguments

    add_relay_arguments(parser)
    parser.set_defaults(_netem_parser=parser)


# -- the shell --------------------------------------------------------------------------------


@dataclass
class LinkSpec:
    """One direction: a Link, the socket it reads, the socket it sends from, the destination."""

    link: Link
    in_sock: socket.socket
    out_sock: socket.socket
    dest: tuple[str, int]


def _udp_socket(addr: tuple[str, int]) -> socket.socket:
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


def _addr_str(addr: tuple[str, int]) -> str:
    return f"{addr[0]}:{addr[1]}"


def _kernel_drops(sockets: list[socket.socket]) -> dict[str, int] | None:
    """Receive-queue overflow drops per socket from /proc/net/udp (matched by inode)."""
    try:
        inodes = {os.fstat(s.fileno()).st_ino: _addr_str(s.getsockname()) for s in sockets}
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


class NetemProxy:
    """Drives one or more Links with real sockets on the running asyncio loop."""

    def __init__(
        self,
        links: list[LinkSpec],
        *,
        trace: TraceWriter | None = None,
        control_sock: socket.socket | None = None,
        timer: str = "timerfd",
        stall_monitor: bool = True,
        advance: str | int = "auto",
        stall_threshold_ms: float = 5.0,
        sink: Any = None,
        control_token: bytes | None = None,
    ) -> None:
        self.links = links
        # With a token, control requests without it are refused (wsn_ugv.shell.keyfiles).
        self.control_token = control_token
        self.control_refused = 0
        # A RerunSink (wsn_ugv.shell.viz) for packet events; enqueueing costs about a microsecond.
        self.sink = sink
        self.by_name = {spec.link.direction: spec for spec in links}
        self.trace = trace
        self.control_sock = control_sock
        self.timer_choice = timer
        self._loop = asyncio.get_running_loop()
        self.timer_slack_set = set_timer_slack(1)
        self._timer = AbsTimer(
            self._on_timer, self._loop, "auto" if timer == "timerfd" else "asyncio"
        )
        self.monitor = StallMonitor(threshold_ms=stall_threshold_ms) if stall_monitor else None
        # Timer advance: arm this much before the release and send what is due within it, so
        # the kernel+loop wake-up latency (~0.1 ms median here) is not added to every delay.
        # "auto" learns it (median of the last ADVANCE_WINDOW wake-ups); no spinning involved.
        if advance != "auto" and (isinstance(advance, bool) or not isinstance(advance, int)
                                  or not 0 <= advance <= MAX_ADVANCE_NS):
            raise ValueError(f"advance must be 'auto' or 0..{MAX_ADVANCE_NS} ns, got {advance!r}")
        self.advance_mode = advance
        self.advance_ns = 0 if advance == "auto" else int(advance)
        self._wake_lat: deque[int] = deque(maxlen=ADVANCE_WINDOW)
        self._wakes_since_update = 0
        self.wake_latency_ns = array("q")
        self._armed_ns: int | None = None
        self._armed_in_future = False
        self.sched_ns = array("q")
        self.actual_ns = array("q")
        self.send_errors = 0
        self.recv_errors = 0
        self.control_requests = 0
        self.pending_at_exit = 0
        self.wakeups = 0
        self._readers: list[int] = []
        self._closed = False
        self.started_ns = time.monotonic_ns()
        self._cpu0 = time.process_time()
        self._sched0 = _schedstat()
        self._steal0 = _steal_ns()

    @property
    def timer_backend(self) -> str:
        """The release timer in use: ``timerfd`` or ``asyncio``."""
        return self._timer.backend

    def start(self) -> None:
        """Register the sockets with the loop and start the stall monitor."""
        for spec in self.links:
            fd = spec.in_sock.fileno()
            if fd in self._readers:
                raise ValueError("two links cannot read the same socket")
            self._loop.add_reader(fd, self._on_readable, spec)
            self._readers.append(fd)
        if self.control_sock is not None:
            fd = self.control_sock.fileno()
            self._loop.add_reader(fd, self._on_control)
            self._readers.append(fd)
        if self.monitor is not None:
            self.monitor.start()

    # -- data path ----------------------------------------------------------------------------

    def _on_readable(self, spec: LinkSpec) -> None:
        link = spec.link
        recv = spec.in_sock.recv
        dropped: list[PacketRecord] = []
        for _ in range(MAX_DRAIN):
            try:
                data = recv(MAX_DATAGRAM)
            except BlockingIOError:
                break
            except OSError:
                # e.g. a queued ICMP error; the proxy only relays bytes, so count and go on.
                self.recv_errors += 1
                break
            rec = link.receive_datagram(data, time.monotonic_ns())
            if rec.dropped:
                dropped.append(rec)
        self._rearm()
        self._dropped(dropped)

    def _dropped(self, recs: list[PacketRecord]) -> None:
        """Datagrams dropped on arrival: their trace rows and live-view events."""
        if not recs:
            return
        if self.sink is not None:
            for rec in recs:
                self.sink.log_packet(rec.t_in_ns, rec.direction, "dropped", rec.seq)
        if self.trace is not None:
            for rec in recs:
                self.trace.write(rec)
            self.trace.flush()

    def _earliest(self) -> int | None:
        t: int | None = None
        for spec in self.links:
            lt = spec.link.get_timer()
            if lt is not None and (t is None or lt < t):
                t = lt
        return t

    def _rearm(self) -> None:
        t = self._earliest()
        if t is None:
            if self._timer.deadline_ns is not None:
                self._timer.disarm()
            self._armed_ns = None
            return
        t -= self.advance_ns
        if t != self._timer.deadline_ns:
            self._timer.arm(t)
            self._armed_ns = t
            # Only wake-ups from a future deadline measure the wake-up latency.
            self._armed_in_future = t > time.monotonic_ns()

    def _learn_advance(self, woke: int, first_sent: int | None) -> None:
        if self._armed_ns is None or not self._armed_in_future:
            return
        self.wake_latency_ns.append(woke - self._armed_ns)
        if self.advance_mode != "auto" or first_sent is None:
            return
        # Learn from the first send rather than the wake-up, so the advance also covers the
        # callback and sendto overhead: the first datagram of a wake-up is then on time.
        self._wake_lat.append(first_sent - self._armed_ns)
        self._wakes_since_update += 1
        if self._wakes_since_update >= ADVANCE_UPDATE_EVERY:
            self._wakes_since_update = 0
            # The median centres the added error on zero; clipping keeps a burst of stalls
            # from making the proxy send far too early.
            med = int(np.median(np.fromiter(self._wake_lat, dtype=np.int64)))
            self.advance_ns = min(max(med, 0), MAX_AUTO_ADVANCE_NS)

    def _on_timer(self) -> None:
        self.wakeups += 1
        sent: list[PacketRecord] = []
        n_before = len(self.actual_ns)
        now = woke = time.monotonic_ns()
        # Loop: sending takes time, so more releases may have come due meanwhile.
        while True:
            progressed = False
            horizon = now + self.advance_ns
            for spec in self.links:
                due = spec.link.pop_due(horizon)
                if not due:
                    continue
                progressed = True
                sendto, dest = spec.out_sock.sendto, spec.dest
                for rec, data in due:
                    try:
                        sendto(data, dest)
                    except OSError:
                        # Full send buffer or unreachable: counted, never fatal.
                        self.send_errors += 1
                    t = time.monotonic_ns()
                    self.sched_ns.append(rec.t_out_ns)  # type: ignore[arg-type]
                    self.actual_ns.append(t)
                    sent.append(replace(rec, t_out_ns=t))
            if not progressed:
                break
            now = time.monotonic_ns()
        self._learn_advance(woke, self.actual_ns[n_before] if sent else None)
        self._armed_ns = None
        self._rearm()
        if self.sink is not None:
            for rec in sent:
                self.sink.log_packet(rec.t_out_ns, rec.direction, "delivered", rec.seq)
        # Trace after sending so disk writes never delay a release in the same batch.
        if self.trace is not None and sent:
            for rec in sent:
                self.trace.write(rec)
            self.trace.flush()

    # -- control --------------------------------------------------------------------------------

    def _on_control(self) -> None:
        sock = self.control_sock
        assert sock is not None
        for _ in range(64):
            try:
                data, addr = sock.recvfrom(MAX_UDP_PAYLOAD)
            except BlockingIOError:
                return
            except OSError:
                return
            self.control_requests += 1
            replies = []
            lines = [ln for ln in data.split(b"\n") if ln.strip()] or [b""]
            for line in lines:
                try:
                    req = json.loads(line)
                    if not authorize(req, self.control_token):
                        self.control_refused += 1
                        replies.append({"ok": False, "error": "unauthorized: wrong or no token "
                                        "(netem-ctl --token-file)"})
                        continue
                    replies.append(self.handle_command(req))
                except (ValueError, TypeError, KeyError, RecursionError) as e:
                    replies.append({"ok": False, "error": f"bad request: {e}"})
            try:
                payload = "\n".join(json.dumps(r, default=_json_default) for r in replies)
                sock.sendto((payload + "\n").encode(), addr)
            except OSError:
                pass

    def handle_command(self, req: Any) -> dict[str, Any]:
        """Apply one control request (a decoded JSON object); return the reply object."""
        if not isinstance(req, dict):
            return {"ok": False, "error": "request must be a JSON object"}
        cmd = req.get("cmd")
        if cmd == "stats":
            return {"ok": True, "cmd": "stats", "stats": self.stats(events=10)}
        if cmd in ("config", "get"):
            return {"ok": True, "cmd": cmd, "config": self.configs()}
        if cmd != "set":
            return {"ok": False, "error": f"unknown cmd {cmd!r} (use set, stats, config)"}
        direction = req.get("direction", "all")
        if direction in (None, "both", "all"):
            targets = list(self.by_name.values())
        elif direction in self.by_name:
            targets = [self.by_name[direction]]
        else:
            return {
                "ok": False,
                "error": f"unknown direction {direction!r}; links: {sorted(self.by_name)}",
            }
        unknown = set(req) - {"cmd", "direction", "eta", "phi", "cap", "loss"}
        if unknown:
            return {"ok": False, "error": f"unknown fields {sorted(unknown)}"}
        kw: dict[str, Any] = {}
        for key, arg in (("eta", "eta_s"), ("phi", "phi_s"), ("loss", "loss")):
            if key in req:
                v = req[key]
                if isinstance(v, bool) or not isinstance(v, int | float):
                    return {"ok": False, "error": f"{key} must be a number, got {v!r}"}
                if key != "loss" and not 0 <= v <= MAX_SECONDS:
                    return {"ok": False, "error": f"{key} must be in [0, {MAX_SECONDS:g}] s"}
                kw[arg] = float(v)
        if "cap" in req:
            v = req["cap"]
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
                return {"ok": False, "error": f"cap must be a number or null, got {v!r}"}
            kw["cap_s"] = None if v is None else float(v)
        # Validate against every target before changing any, so a set is all or nothing.
        try:
            for spec in targets:
                cfg = spec.link.config()
                ShiftedExponentialDelay(
                    kw.get("eta_s", cfg["eta"]),
                    kw.get("phi_s", cfg["phi"]),
                    kw.get("cap_s", cfg["cap"]),
                )
                if "loss" in kw:
                    BernoulliLoss(kw["loss"])
        except ValueError as e:
            return {"ok": False, "error": str(e)}
        from_seq = {}
        for spec in targets:
            spec.link.reconfigure(**kw)
            from_seq[spec.link.direction] = spec.link.stats()["received"]
        return {
            "ok": True,
            "cmd": "set",
            "from_seq": from_seq,
            "t_ns": time.monotonic_ns(),
            "config": self.configs(),
        }

    def configs(self) -> dict[str, Any]:
        return {spec.link.direction: spec.link.config() for spec in self.links}

    # -- reporting ------------------------------------------------------------------------------

    def stats(self, events: int = 100) -> dict[str, Any]:
        """Per-link stats plus the proxy's own added error (actual - scheduled send), in us."""
        sched = np.frombuffer(self.sched_ns, dtype=np.int64)
        actual = np.frombuffer(self.actual_ns, dtype=np.int64)
        err = actual - sched
        out: dict[str, Any] = {
            "links": {spec.link.direction: spec.link.stats() for spec in self.links},
            "timer": self.timer_backend,
            "timer_requested": self.timer_choice,
            "timer_slack_1ns": self.timer_slack_set,
            "uptime_s": (time.monotonic_ns() - self.started_ns) / 1e9,
            "cpu_s": time.process_time() - self._cpu0,
            # Time the loop thread was runnable but not running (CPU contention), and the
            # machine's steal time (vCPUs not run by the host), over the run.
            "runqueue_wait_ms": _delta_ms(_schedstat(), self._sched0),
            "host_steal_ms": _delta_ms(_steal_ns(), self._steal0),
            "added_error_us": summarize_ns(err),
            "advance_mode": self.advance_mode,
            "advance_us": self.advance_ns / 1e3,
            # From the armed deadline to the callback, for genuine (future-deadline) wake-ups.
            "timer_wake_latency_us": summarize_ns(self.wake_latency_ns),
            "wakeups": self.wakeups,
            "send_errors": self.send_errors,
            "recv_errors": self.recv_errors,
            "control_requests": self.control_requests,
            "control_refused": self.control_refused,
            "pending_at_exit": self.pending_at_exit,
        }
        if self.monitor is not None:
            stalls = self.monitor.stalls
            if stalls and err.size:
                hit = np.zeros(err.size, dtype=bool)
                for s in stalls:
                    hit |= (sched <= s.end_ns) & (actual >= s.start_ns)
                out["added_error_excl_stalls_us"] = summarize_ns(err[~hit])
                out["sends_in_stalls"] = int(hit.sum())
            else:
                out["added_error_excl_stalls_us"] = out["added_error_us"]
                out["sends_in_stalls"] = 0
            mon = self.monitor.summary()
            mon["events"] = mon["events"][:events]
            out["stall_monitor"] = mon
        drops = _kernel_drops([spec.in_sock for spec in self.links])
        if drops is not None:
            out["kernel_rx_drops"] = drops
        return out

    def close(self) -> None:
        """Stop reading, account for pending datagrams, flush the trace; idempotent."""
        if self._closed:
            return
        self._closed = True
        for fd in self._readers:
            self._loop.remove_reader(fd)
        self._readers.clear()
        self._timer.close()
        if self.monitor is not None:
            self.monitor.stop()
        for spec in self.links:
            for rec, _ in spec.link.pending():
                self.pending_at_exit += 1
                if self.trace is not None:
                    self.trace.write(replace(rec, t_out_ns=None))
        if self.trace is not None:
            self.trace.close()


def _schedstat() -> int | None:
    try:
        with open("/proc/thread-self/schedstat") as f:
            return int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None


def _steal_ns() -> int | None:
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) * 1_000_000_000 // os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _delta_ms(now: int | None, then: int | None) -> float | None:
    return None if now is None or then is None else (now - then) / 1e6


def _json_default(o: object) -> object:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _clean_nan(o: Any) -> Any:
    """JSON has no NaN: report undefined rates as null."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean_nan(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_clean_nan(v) for v in o]
    return o


# -- configuration from flags ---------------------------------------------------------------


class _UsageError(Exception):
    pass


def _model(args: argparse.Namespace, prefix: str | None) -> tuple[ShiftedExponentialDelay, float]:
    def pick(name: str) -> Any:
        if prefix is not None:
            v = getattr(args, f"{prefix}_{name}", None)
            if v is not None:
                return v
        return getattr(args, name, None)

    eta, phi, cap, loss = pick("eta"), pick("phi"), pick("cap"), pick("loss")
    cap_s = None if cap in (None, "none") else float(cap)
    label = f"{prefix} " if prefix else ""
    try:
        delay = ShiftedExponentialDelay(eta or 0.0, phi or 0.0, cap_s)
    except ValueError as e:
        raise _UsageError(f"{label}delay: {e}") from None
    return delay, loss or 0.0


_Plan = tuple[dict[str, tuple[str, int]], list[tuple[str, str, str, tuple[str, int], Any]]]


def _build_specs(args: argparse.Namespace) -> _Plan:
    """Validate the mode; return ({socket role: bind address}, [(direction, in role, out role,
    destination, per-direction flag prefix)])."""
    single = [args.listen, args.forward]
    two = [args.sensor_side, args.base_side, args.sensor, args.base]
    per_dir = [
        n for d in ("sc", "ca") for n in ("eta", "phi", "cap", "loss")
        if getattr(args, f"{d}_{n}", None) is not None
    ]
    if any(v is not None for v in single) and any(v is not None for v in two):
        raise _UsageError(
            "choose one mode: --listen/--forward (single link) or "
            "--sensor-side/--base-side/--sensor/--base (two directions), not both"
        )
    if any(v is not None for v in single):
        if None in single:
            raise _UsageError("single-link mode needs both --listen and --forward")
        if per_dir:
            raise _UsageError(
                "--sc-*/--ca-* flags are for two-direction mode; use --eta/--phi/--cap/--loss"
            )
        if args.listen == args.forward:
            raise _UsageError("--forward must differ from --listen (it would loop)")
        # A separate ephemeral sending socket, so replies never re-enter the link.
        roles = {"listen": args.listen, "out": (args.listen[0], 0)}
        return roles, [(args.direction, "listen", "out", args.forward, None)]
    if any(v is not None for v in two):
        names = ("--sensor-side", "--base-side", "--sensor", "--base")
        missing = [f for f, v in zip(names, two, strict=True) if v is None]
        if missing:
            raise _UsageError(f"two-direction mode needs {', '.join(missing)}")
        if args.sensor_side == args.base_side and args.sensor_side[1] != 0:
            raise _UsageError("--sensor-side and --base-side must be different sockets")
        own = {args.sensor_side, args.base_side}
        if args.sensor in own or args.base in own:
            raise _UsageError("--sensor/--base must not be one of the proxy's own sockets")
        roles = {"sensor_side": args.sensor_side, "base_side": args.base_side}
        return roles, [
            ("sc", "sensor_side", "base_side", args.base, "sc"),
            ("ca", "base_side", "sensor_side", args.sensor, "ca"),
        ]
    raise _UsageError(
        "no mode given: use --listen HOST:PORT --forward HOST:PORT, or "
        "--sensor-side/--base-side/--sensor/--base"
    )


def _fail(args: argparse.Namespace, msg: str) -> int:
    parser = getattr(args, "_netem_parser", None)
    if isinstance(parser, argparse.ArgumentParser):
        parser.error(msg)  # exits with status 2, like any other bad flag
    print(f"netem: error: {msg}", file=sys.stderr)
    return 2


def _summary_lines(st: dict[str, Any]) -> list[str]:
    lines = []
    for name, ls in st["links"].items():
        d = ls["delay_ms"]
        delay = (
            f"delay ms mean {d['mean']:.3f} p50 {d['p50']:.3f} p99 {d['p99']:.3f} "
            f"max {d['max']:.3f}" if d["mean"] is not None else "no delays"
        )
        lines.append(
            f"netem: {name}: received {ls['received']} delivered {ls['delivered']} "
            f"dropped {ls['dropped']} reordered {ls['reordered']} pending {ls['pending']}; "
            + delay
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


async def _amain(args: argparse.Namespace, plan: _Plan) -> int:
    loop = asyncio.get_running_loop()
    roles, dirs = plan
    opened: list[socket.socket] = []
    proxy: NetemProxy | None = None
    trace: TraceWriter | None = None
    try:
        socks = {}
        for role, addr in roles.items():
            socks[role] = _udp_socket(addr)
            opened.append(socks[role])
        control = None
        token = control_token_for(args, "netem")
        if args.control is not None:
            control = _udp_socket(args.control)
            opened.append(control)
        specs = []
        for direction, in_role, out_role, dest, prefix in dirs:
            delay, loss = _model(args, prefix)
            link = Link(
                direction,
                delay,
                BernoulliLoss(loss),
                args.seed,
                STREAMS.get(direction, 0),
                keep_records=False,
            )
            specs.append(LinkSpec(link, socks[in_role], socks[out_role], dest))
        if args.stats:
            # Fail now rather than after the whole run, when the statistics are written.
            stats_dir = os.path.dirname(os.path.abspath(args.stats))
            if not os.path.isdir(stats_dir):
                raise OSError(f"--stats {args.stats}: directory {stats_dir} does not exist")
        # The shell flushes once per loop callback, after the sends, not once per row.
        trace = TraceWriter(args.trace, flush_every=1 << 30) if args.trace else None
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

    rt = use_rt_priority(args.rt_priority)

    from wsn_ugv.shell.viz import sink_from_args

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
                    "in": _addr_str(s.in_sock.getsockname()),
                    "out": _addr_str(s.out_sock.getsockname()),
                    "dest": _addr_str(s.dest),
                    **s.link.config(),
                }
                for s in specs
            },
            "control": _addr_str(control.getsockname()) if control else None,
            "timer": proxy.timer_backend,
            "rt_priority": rt,
            "pid": os.getpid(),
        }
        print("netem: ready " + json.dumps(ready), file=sys.stderr, flush=True)
        await wait_for_stop(stop, args.duration)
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
    return 0


async def wait_for_stop(stop: asyncio.Event, duration: float | None) -> None:
    """Until SIGINT/SIGTERM set ``stop``, or ``duration`` seconds (--duration) have passed."""
    try:
        await asyncio.wait_for(stop.wait(), duration)
    except TimeoutError:
        pass


def report_stats(args: argparse.Namespace, stats: dict[str, Any], rt: int | None) -> None:
    """Shutdown statistics: a summary on stderr (unless --quiet) and --stats FILE (JSON)."""
    st = _clean_nan(stats)
    st["argv"] = sys.argv
    st["rt_priority"] = rt
    if not args.quiet:
        for line in _summary_lines(st):
            print(line, file=sys.stderr)
    if args.stats:
        tmp = f"{args.stats}.tmp"
        with open(tmp, "w") as f:
            json.dump(st, f, indent=1, default=_json_default)
        os.replace(tmp, args.stats)  # readers never see a half-written file


def run(args: argparse.Namespace) -> int:
    """Run the proxy for parsed ``args`` (see :func:`add_arguments`); return the exit code."""
    if getattr(args, "transport", "udp") == "zenoh":
        from netem.zenoh_relay import run as run_relay

        return run_relay(args)
    try:
        plan = _build_specs(args)
        for *_, prefix in plan[1]:
            _model(args, prefix)
    except _UsageError as e:
        return _fail(args, str(e))
    try:
        return asyncio.run(_amain(args, plan))
    except KeyboardInterrupt:
        return 0
