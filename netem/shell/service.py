"""The asyncio driver the two ports of the netem engine share: release timer, control, trace,
statistics (their flags: :mod:`netem.shell.flags`; sockets, files: :mod:`netem.shell.outputs`).

:class:`NetemService` drives a sans-IO :class:`netem.engine.NetemEngine` on the running
asyncio loop.  A port (:mod:`netem.shell.proxy` for UDP, :mod:`netem.shell.zenoh_relay` for
Zenoh) hands it each arriving datagram with its arrival time and gives it one send function per
direction; the service does the rest.  One re-armed kernel timer (a timerfd with an absolute
deadline, :class:`wsn_io.rtclock.AbsTimer`) covers the earliest release of all links.
It wakes ``--release-spin`` before the release and busy-waits the rest, sending in the same
wake-up whatever comes due within the spin window, so the timer's wake-up jitter up to that
window never reaches a datagram; the spin is bounded per wake-up (the loop must read) and in
its share of the time (at high rates there is no idle time to spin in).  A learnt advance
(``--timer-advance auto``) centres the added error (actual send time - scheduled release) on
zero.  Where permitted the process runs under SCHED_FIFO with its memory locked.

Beside it a :class:`wsn_io.hostprobe.HostProbe` measures the host's own timer on the
same CPUs under the same policy, so the statistics give the added error beside the host's limit
in the same run (``host``, ``added_error_over_host_p99``, ``host_limited``), and the sends that
overlap a host stall apart.  A loop that cannot hold its arrival rate says so on one line and
refuses the excess (``refused``) instead of letting every delay drift.
"""

from __future__ import annotations

import asyncio
import json
import socket
import sys
import time
from array import array
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from common.events import PacketFate, PacketReleased
from common.limits import MAX_UDP_PAYLOAD
from common.stats import Reservoir, clean
from netem.bucket import TokenBucket
from netem.engine import NetemEngine
from netem.shell.flags import DEFAULT_SPIN_NS
from netem.shell.procstat import delta_ms, schedstat_ns, steal_ns
from netem.shell.trace import TraceWriter
from wsn_io.args import MAX_ADVANCE_NS
from wsn_io.hostprobe import HostProbe, host_limited, host_ratio
from wsn_io.keyfiles import authorize
from wsn_io.rtclock import (
    AbsTimer,
    StallMonitor,
    set_gil_switch_interval,
    set_timer_slack,
    summarize_ns,
)

__all__ = ["NetemService", "Sender"]

# Timer advance (see NetemService): learnt from the last ADVANCE_WINDOW genuine wake-ups.
ADVANCE_WINDOW = 256
ADVANCE_UPDATE_EVERY = 32
ADVANCE_FIRST_UPDATE = 8
MAX_AUTO_ADVANCE_NS = 500_000
# One timer callback spins and sends at most this long before it lets the loop read arrivals.
MAX_BURST_NS = 1_000_000
# The spin may use at most this share of the wall time (a token bucket, up to SPIN_BUCKET_NS
# saved): at high rates the releases come faster than a spin each, and spinning for all of them
# would take the whole core and let the queue drift; there the timer and the advance remain.
SPIN_SHARE = 0.2
# Saturation (NetemService._check_load): over a LOAD_WINDOW_S window of at least
# LOAD_MIN_DATAGRAMS arrivals, the loop thread busy SATURATED_BUSY of the time while the
# releases run SATURATED_LATE_NS late at the median; it then holds HOLD_SHARE of the rate its
# measured cost per datagram allows on one core.
LOAD_WINDOW_S = 0.5
LOAD_MIN_DATAGRAMS = 200
SATURATED_BUSY = 0.9
SATURATED_LATE_NS = 1_000_000
HOLD_SHARE = 0.8
RATE_BUCKET_S = 0.05
SPIN_BUCKET_NS = 20_000_000


_NEVER = 1 << 62

# -- the driver ---------------------------------------------------------------------------------


Sender = Callable[[bytes], object]


class NetemService:
    """Drives a :class:`NetemEngine` on the running asyncio loop.

    ``senders`` maps each direction to a function that sends one datagram (raising OSError
    on failure, which is counted, never fatal).  The port calls :meth:`arrive` for each
    datagram with its arrival time and :meth:`arrivals_done` after a batch (or :meth:`feed`
    for one); ``extra_stats()`` adds the port's own fields to :meth:`stats`.
    """

    def __init__(
        self,
        engine: NetemEngine,
        senders: dict[str, Sender],
        *,
        trace: TraceWriter | None = None,
        control_sock: socket.socket | None = None,
        timer: str = "timerfd",
        stall_monitor: bool = True,
        advance: str | int = "auto",
        stall_threshold_ms: float = 5.0,
        sink: Any = None,
        extra_stats: Callable[[], dict[str, Any]] | None = None,
        control_token: bytes | None = None,
        spin_ns: int = DEFAULT_SPIN_NS,
        host_probe: bool = True,
        max_rate_hz: float | None = None,
        auto_refuse: bool = True,
    ) -> None:
        missing = set(engine.links) - set(senders)
        if missing:
            raise ValueError(f"no sender for {sorted(missing)}")
        if advance != "auto" and (isinstance(advance, bool) or not isinstance(advance, int)
                                  or not 0 <= advance <= MAX_ADVANCE_NS):
            raise ValueError(f"advance must be 'auto' or 0..{MAX_ADVANCE_NS} ns, got {advance!r}")
        self.engine = engine
        self.senders = senders
        # A RerunSink (wsn_io.viz) for packet events; enqueueing costs about a microsecond.
        # A disabled one is no sink at all: the release path then skips every event.
        self.sink = sink if sink is not None and getattr(sink, "enabled", True) else None
        self.trace = trace
        self.control_sock = control_sock
        self.timer_choice = timer
        self.extra_stats = extra_stats
        self._loop = asyncio.get_running_loop()
        self.timer_slack_set = set_timer_slack(1)
        # Another thread (zenoh's callbacks, the Rerun sink) holding the GIL makes a woken loop
        # wait up to the switch interval (5 ms by default) before it may release anything.
        set_gil_switch_interval()
        self._timer = AbsTimer(
            self._on_timer, self._loop, "auto" if timer == "timerfd" else "asyncio"
        )
        self.monitor = StallMonitor(threshold_ms=stall_threshold_ms) if stall_monitor else None
        # The host's own timer beside this loop (same policy, same CPUs), so the added error
        # is judged against what the host allows in the same run.
        self.host_probe = HostProbe(stall_threshold_ms=stall_threshold_ms) if host_probe else None
        self.host: dict[str, Any] | None = None
        # Release spin: the timer is armed spin_ns before the release and the rest is a busy
        # wait, so the timer's wake-up jitter up to spin_ns never reaches the datagram; what
        # comes due within the spin window is sent in the same wake-up.
        if not 0 <= spin_ns <= 2_000_000:
            raise ValueError(f"spin_ns must be in [0, 2e6], got {spin_ns}")
        self.spin_ns = int(spin_ns)
        self.spun = 0
        self.spin_skipped = 0
        self._spin_bucket = TokenBucket(SPIN_SHARE * 1e9, SPIN_BUCKET_NS, time.monotonic_ns())
        # Timer advance: release this much before the scheduled time, so the fixed cost from
        # the wake-up (or the end of the spin) to the send is not added to every delay.
        # "auto" learns it: the advance moves by the median added error of the last
        # ADVANCE_WINDOW sends, which centres the error on zero.
        self.advance_mode = advance
        # One per direction: a send's own cost differs by direction (on loopback the send also
        # wakes the receiver, which is another process on another CPU for each direction).
        first = 0 if advance == "auto" else int(advance)
        self.advance_ns: dict[str, int] = {d: first for d in engine.links}
        for d, adv in self.advance_ns.items():
            engine.set_lead(d, adv)
        # The engine's events pulled by a send loop, for the trace and the live view after it.
        self._pulled: list[Any] = []
        self._recent_err: dict[str, deque[int]] = {
            d: deque(maxlen=ADVANCE_WINDOW) for d in engine.links}
        self._advance_updates = dict.fromkeys(engine.links, 0)
        self.wake_latency_ns = Reservoir()
        self._armed_ns: int | None = None
        self._armed_in_future = False
        self.sched_ns = array("q")
        self.release_events_lost = 0
        self.release_due_ns = _NEVER
        # Load: the arrival rate the proxy holds, and what it refuses beyond it.
        self.arrived = 0
        self.read_lag_ns = Reservoir()
        self._win_lag = array("q")
        self.refused: dict[str, int] = {}
        self.max_rate_hz: float | None = max_rate_hz
        self.auto_refuse = auto_refuse
        self.peak_rate_hz = 0.0
        # Windows in which datagrams ran late at the median although the loop was not
        # saturated (the host, not the proxy's own load): said once, counted always.
        self.drift_windows = 0
        self.drift_late_ms_max = 0.0
        self._rate_bucket: TokenBucket | None = None
        if max_rate_hz is not None:
            self._rate_bucket = TokenBucket(
                max_rate_hz, max_rate_hz * RATE_BUCKET_S, time.monotonic_ns())
        self._load_t0, self._load_cpu0 = time.monotonic_ns(), time.thread_time_ns()
        self._load_n0 = self._load_i0 = 0
        self.actual_ns = array("q")
        self.send_errors = 0
        self.recv_errors = 0
        self.control_requests = 0
        # With a token, control requests without it are refused (wsn_io.keyfiles).
        self.control_token = control_token
        self.control_refused = 0
        self.pending_at_exit = 0
        self.wakeups = 0
        self._readers: list[int] = []
        self._closed = False
        self.started_ns = time.monotonic_ns()
        self._cpu0 = time.process_time()
        self._sched0 = schedstat_ns()
        self._steal0 = steal_ns()

    @property
    def timer_backend(self) -> str:
        """The release timer in use: ``timerfd`` or ``asyncio``."""
        return self._timer.backend

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    def add_reader(self, fd: int, callback: Callable[..., object], *args: Any) -> None:
        """Watch ``fd`` on the loop until :meth:`close` (a port's input sockets)."""
        if fd in self._readers:
            raise ValueError("two readers cannot watch the same socket")
        self._loop.add_reader(fd, callback, *args)
        self._readers.append(fd)

    def start(self) -> None:
        """Serve the control endpoint and start the stall monitor."""
        if self.control_sock is not None:
            self.add_reader(self.control_sock.fileno(), self._on_control)
        if self.monitor is not None:
            self.monitor.start()
        if self.host_probe is not None:
            self.host_probe.start()

    # -- data path --------------------------------------------------------------------------

    def arrive(self, direction: str, data: bytes, t_ns: int, lag_ns: int | None = None) -> None:
        """One datagram of ``direction`` that arrived at ``t_ns`` (then :meth:`arrivals_done`);
        ``lag_ns``: how long after its arrival the port read it, if the port knows."""
        self.arrived += 1
        if lag_ns is not None:
            self.read_lag_ns.append(lag_ns)
            self._win_lag.append(lag_ns)
        bucket = self._rate_bucket
        if bucket is not None and not bucket.take(t_ns):
            # Refusal (see _check_load): a token bucket at the rate the proxy can hold.
            self.refused[direction] = self.refused.get(direction, 0) + 1
            return
        self.engine.receive_datagram(data, t_ns, direction)

    def arrivals_done(self) -> None:
        """After a batch of arrivals: re-arm the release timer, trace the dropped ones."""
        self._rearm()
        if self.arrived - self._load_n0 >= LOAD_MIN_DATAGRAMS:
            self._check_load()
        self._consume()

    def _consume(self, first_sent: int | None = None) -> None:
        """The engine's events since the last call: a datagram dropped or released goes to
        the live view and the trace, a released one with its actual send time (that of the
        i-th release of this call is ``actual_ns[first_sent + i]``)."""
        self._pull()
        pulled, self._pulled = self._pulled, []
        sink, trace = self.sink, self.trace
        if sink is None and trace is None:
            return
        sent = self.actual_ns
        i = 0 if first_sent is None else first_sent
        wrote = False
        for ev in pulled:
            kind = type(ev)
            if kind is PacketReleased:
                if first_sent is not None and i < len(sent):
                    ev = PacketReleased(replace(ev.fate, t_out_ns=sent[i]), ev.t_ns)
                i += 1
                rec = ev.fate
            elif kind is PacketFate and ev.dropped:
                rec = ev
            else:
                continue  # scheduled (traced when released), or oversize (counted)
            if sink is not None:
                sink.log(ev)
            if trace is not None:
                trace.write(rec)
                wrote = True
        if wrote:
            trace.flush()

    def _pull(self) -> None:
        """Take the engine's events: the scheduled time of each release (``sched_ns``, in
        send order, beside ``actual_ns``), the rest for :meth:`_consume`."""
        sched = self.sched_ns
        start = len(sched)
        pulled, sched_append = self._pulled, sched.append
        for ev in iter(self.engine.next_event, None):
            if type(ev) is PacketReleased:
                sched_append(ev.fate.t_out_ns)
            pulled.append(ev)
        lost = len(self.actual_ns) - len(sched)
        if lost > 0:
            # The engine's bounded queue dropped the oldest events of a huge burst: those
            # releases' schedules are unknown, so they count as on time (and are counted),
            # and every later send keeps its own schedule.
            self.release_events_lost += lost
            tail = sched[start:]
            del sched[start:]
            sched.extend(self.actual_ns[start:start + lost])
            sched.extend(tail)

    def feed(self, direction: str, data: bytes, t_ns: int) -> None:
        """One datagram that arrived at ``t_ns`` (on the loop thread, in arrival order)."""
        if self._closed:
            return
        self.arrive(direction, data, t_ns)
        self.arrivals_done()

    def _next_target(self) -> int | None:
        """The earliest release less its direction's advance: when to send next."""
        return self.engine.get_timer()

    def _rearm(self) -> None:
        t = self._next_target()
        if t is None:
            if self._timer.deadline_ns is not None:
                self._timer.disarm()
            self._armed_ns = None
            self.release_due_ns = _NEVER
            return
        self.release_due_ns = t
        t -= self.spin_ns
        if t != self._timer.deadline_ns:
            self._timer.arm(t)
            self._armed_ns = t
            # Only wake-ups from a future deadline measure the wake-up latency.
            self._armed_in_future = t > time.monotonic_ns()

    def _rearm_at(self, t: int) -> None:
        self._timer.arm(t)
        self._armed_ns = t
        self._armed_in_future = t > time.monotonic_ns()

    def _learn_advance(self, n_before: int, direction: str | None) -> None:
        if self.advance_mode != "auto" or direction is None:
            return
        # The first send of a wake-up: the one the timer (and the spin) aimed at.
        recent = self._recent_err[direction]
        recent.append(self.actual_ns[n_before] - self.sched_ns[n_before])
        # The first estimate early (a demo sends a few hundred datagrams), then steadier.
        learnt = self._advance_updates[direction]
        if len(recent) >= (ADVANCE_FIRST_UPDATE if learnt == 0 else ADVANCE_UPDATE_EVERY):
            self._advance_updates[direction] = learnt + 1
            med = int(np.median(np.fromiter(recent, dtype=np.int64)))
            # Clipping keeps a burst of stalls from making the proxy send far too early.
            adv = min(max(self.advance_ns[direction] + med, 0), MAX_AUTO_ADVANCE_NS)
            self.advance_ns[direction] = adv
            self.engine.set_lead(direction, adv)
            recent.clear()

    def _check_load(self) -> None:
        """Once a LOAD_WINDOW_S: is the loop saturated (busy nearly all the time while the
        releases drift late)?  Then refuse, with one clear line, what exceeds the rate it can
        hold, rather than let every delay drift; ``refused`` counts them per direction."""
        now = time.monotonic_ns()
        dt = now - self._load_t0
        if dt < LOAD_WINDOW_S * 1e9:
            return
        cpu = time.thread_time_ns()
        busy = (cpu - self._load_cpu0) / dt
        n = self.arrived - self._load_n0
        i0, i1 = self._load_i0, len(self.actual_ns)
        late = 0
        if i1 > i0:
            err = np.frombuffer(self.actual_ns, dtype=np.int64)[i0:i1] - np.frombuffer(
                self.sched_ns, dtype=np.int64)[i0:i1]
            late = int(np.median(err))
        if self._win_lag:
            # Read late is released late, however punctual the release after the read.
            late = max(late, int(np.median(np.frombuffer(self._win_lag, dtype=np.int64))))
            self._win_lag = array("q")
        per_cpu_s = n / max(cpu - self._load_cpu0, 1) * 1e9
        self.peak_rate_hz = max(self.peak_rate_hz, n / dt * 1e9)
        if busy >= SATURATED_BUSY and late >= SATURATED_LATE_NS and self.auto_refuse:
            cap = HOLD_SHARE * per_cpu_s
            if self.max_rate_hz is None or cap < self.max_rate_hz:
                self.max_rate_hz = cap
                self._rate_bucket = TokenBucket(cap, cap * RATE_BUCKET_S, now)
                print(f"netem: error: cannot hold {n / dt * 1e9:.0f} datagrams/s here: the "
                      f"loop was busy {busy:.0%} of a core and datagrams "
                      f"{late / 1e6:.1f} ms late (median, read or release); refusing what "
                      f"exceeds {cap:.0f}/s (counted as 'refused', never traced as the "
                      "model's loss)", file=sys.stderr, flush=True)
        elif late >= SATURATED_LATE_NS and n >= LOAD_MIN_DATAGRAMS:
            if not self.drift_windows:
                print(f"netem: warning: datagrams {late / 1e6:.1f} ms late (median, read or "
                      f"release) at {n / dt * 1e9:.0f} datagrams/s while the loop was busy only "
                      f"{busy:.0%} of a core (saturated: {SATURATED_BUSY:.0%}): something "
                      "outside the loop is holding the proxy back (the host's other work, "
                      "interrupts, the senders' bursts); counted in 'drift_windows'",
                      file=sys.stderr, flush=True)
            self.drift_windows += 1
            self.drift_late_ms_max = max(self.drift_late_ms_max, late / 1e6)
        self._load_t0, self._load_cpu0, self._load_n0, self._load_i0 = now, cpu, self.arrived, i1

    def release_due(self) -> None:
        """Send what is due now, from a port's read loop: a long batch of arrivals then never
        holds back a release until the loop gets to the timer."""
        self._on_timer(from_timer=False)

    def _on_timer(self, from_timer: bool = True) -> None:
        mono = time.monotonic_ns
        woke = mono()
        if from_timer:
            self.wakeups += 1
            if self._armed_ns is not None and self._armed_in_future:
                self.wake_latency_ns.append(woke - self._armed_ns)
        n_before = len(self.actual_ns)
        engine = self.engine
        senders = self.senders
        actual_append, pull = self.actual_ns.append, self._pull
        spin = self.spin_ns
        first: str | None = None
        # Loop: sending takes time, so more releases may have come due meanwhile; what is due
        # within the spin window is waited for here rather than through another timer wake-up.
        while True:
            target = self._next_target()
            if target is None:
                break
            now = mono()
            if target > now:
                if target - now > spin or now - woke > MAX_BURST_NS:
                    break
                if not self._spin_bucket.take(now, target - now):
                    # Out of spin budget: wait for this one on the timer instead.
                    self.spin_skipped += 1
                    self._rearm_at(target)
                    break
                self.spun += 1
                while mono() < target:
                    pass
                now = target
            for data, direction in engine.datagrams_to_send(now):
                if first is None:
                    first = direction
                try:
                    senders[direction](data)
                except OSError:
                    # Full send buffer, unreachable, a failed put: counted, never fatal.
                    self.send_errors += 1
                actual_append(mono())
            # The releases' scheduled times (sched_ns), in the order they were sent.
            pull()
        self._learn_advance(n_before, first)
        if self._timer.deadline_ns is None or not from_timer:
            self._armed_ns = None
            self._rearm()
        # Rerun and trace after sending, so none of it delays a release in the batch.
        self._consume(n_before)

    # -- control ----------------------------------------------------------------------------

    def _on_control(self) -> None:
        sock = self.control_sock
        assert sock is not None
        for _ in range(64):
            try:
                data, addr = sock.recvfrom(MAX_UDP_PAYLOAD)
            except OSError:  # BlockingIOError included: nothing more to read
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
            payload = ("\n".join(json.dumps(clean(r)) for r in replies) + "\n").encode()
            if len(payload) > MAX_UDP_PAYLOAD:
                payload = json.dumps({"ok": False, "error": f"reply of {len(payload)} bytes "
                                      f"exceeds {MAX_UDP_PAYLOAD}"}).encode() + b"\n"
            try:
                sock.sendto(payload, addr)
            except OSError:
                pass

    def handle_command(self, req: Any) -> dict[str, Any]:
        """One control request: ``stats`` answered here, the rest by the engine."""
        if isinstance(req, dict) and req.get("cmd") == "stats":
            return {"ok": True, "cmd": "stats", "stats": self.stats(events=10)}
        return self.engine.handle_command(req, time.monotonic_ns())

    def configs(self) -> dict[str, Any]:
        """Each link's model parameters."""
        return self.engine.configs()

    # -- reporting --------------------------------------------------------------------------

    def stats(self, events: int = 100) -> dict[str, Any]:
        """Per-link stats plus the service's own added error (actual - scheduled send), in us."""
        sched = np.frombuffer(self.sched_ns, dtype=np.int64)
        actual = np.frombuffer(self.actual_ns, dtype=np.int64)
        err = actual - sched
        out: dict[str, Any] = {
            **self.engine.stats(),
            "timer": self.timer_backend,
            "timer_requested": self.timer_choice,
            "timer_slack_1ns": self.timer_slack_set,
            "uptime_s": (time.monotonic_ns() - self.started_ns) / 1e9,
            "cpu_s": time.process_time() - self._cpu0,
            # Time the loop thread was runnable but not running (CPU contention), and the
            # machine's steal time (vCPUs not run by the host), over the run.
            "runqueue_wait_ms": delta_ms(schedstat_ns(), self._sched0),
            "host_steal_ms": delta_ms(steal_ns(), self._steal0),
            "added_error_us": summarize_ns(err),
            "advance_mode": self.advance_mode,
            "advance_us": {d: a / 1e3 for d, a in self.advance_ns.items()},
            # From the armed deadline to the callback, for genuine (future-deadline) wake-ups.
            "timer_wake_latency_us": summarize_ns(self.wake_latency_ns),
            "wakeups": self.wakeups,
            "send_errors": self.send_errors,
            "release_events_lost": self.release_events_lost,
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
        # From the kernel's receive timestamp to the port's read (the UDP port only).
        out["read_lag_us"] = self.read_lag_ns.summary(1e-3)
        out["refused"] = dict(self.refused)
        out["max_rate_hz"] = self.max_rate_hz
        out["peak_rate_hz"] = self.peak_rate_hz
        out["drift_windows"] = self.drift_windows
        out["drift_late_ms_max"] = self.drift_late_ms_max
        n_dgrams = self.arrived + len(self.actual_ns)
        cpu_s = out["cpu_s"]
        # Datagrams in plus out per CPU second: the rate (in+out) that saturates one core.
        out["datagrams_per_cpu_s"] = n_dgrams / cpu_s if cpu_s > 0 else None
        out["release_spin_us"] = self.spin_ns / 1e3
        out["spun"] = self.spun
        out["spin_skipped"] = self.spin_skipped
        if self.host is not None:
            out.update(self._host_stats(err, sched, actual))
        if self.extra_stats is not None:
            out.update(self.extra_stats())
        return out

    def _host_stats(self, err: np.ndarray, sched: np.ndarray, actual: np.ndarray
                    ) -> dict[str, Any]:
        """The host probe's figures beside the added error: the ratio of the p99s, whether
        the host's noise limited the run, and the error without the host's stalls."""
        host = self.host or {}
        out: dict[str, Any] = {"host": host}
        windows = host.get("stalls", {}).get("windows_ns", []) if self.host_probe else []
        all_windows = self.host_probe.stall_windows() if self.host_probe else windows
        if all_windows and err.size:
            # A send overlaps a stall if it was due before the stall ended and went after
            # it began.
            hit = np.zeros(err.size, dtype=bool)
            for a, b in all_windows:
                hit |= (sched <= b) & (actual >= a)
            out["added_error_excl_host_stalls_us"] = summarize_ns(err[~hit])
            out["sends_in_host_stalls"] = int(hit.sum())
        else:
            out["added_error_excl_host_stalls_us"] = summarize_ns(err)
            out["sends_in_host_stalls"] = 0
        # Both p99s over the whole run, host stalls included on both sides.
        out["added_error_over_host_p99"] = host_ratio(summarize_ns(err)["p99"], host)
        means = [(ls["delay_ms"]["mean"], ls["delivered"]) for ls in self.engine.stats()[
            "links"].values() if ls["delay_ms"]["mean"] is not None and ls["delivered"]]
        n = sum(k for _, k in means)
        mean_s = sum(m * k for m, k in means) / n / 1e3 if n else None
        out.update(host_limited(host, mean_s))
        return out

    def stall_windows(self) -> list[tuple[int, int]]:
        """The host probe's stall windows (monotonic ns), after :meth:`close`."""
        return self.host_probe.stall_windows() if self.host_probe is not None else []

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
        if self.host_probe is not None:
            self.host = self.host_probe.stop()
        for rec in self.engine.pending():
            self.pending_at_exit += 1
            if self.trace is not None:
                self.trace.write(replace(rec, t_out_ns=None))
        if self.trace is not None:
            self.trace.close()
