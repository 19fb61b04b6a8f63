"""Precise absolute-deadline waiting for asyncio on the wall clock (CLOCK_MONOTONIC).

Why not ``loop.call_at``: the default selector loop hands epoll a timeout in whole
milliseconds (rounded up), so timers wake ~1 ms late at the median on this kind of machine.
A timerfd armed with an *absolute* CLOCK_MONOTONIC time (``TFD_TIMER_ABSTIME``), registered
with ``loop.add_reader``, makes epoll return when the kernel's hrtimer expires instead; with
the thread's timer slack set to 1 ns (``PR_SET_TIMERSLACK``) the measured lateness drops to
~0.3 ms median and well under 1 ms at p99.  An optional final spin trades CPU for the last
fraction of a millisecond.  Absolute deadlines mean lateness never accumulates over periods.

All times are integers in ns of ``time.monotonic_ns()`` (which is CLOCK_MONOTONIC on Linux).

:class:`StallMonitor` detects when the whole process was not scheduled (VM host stalls of
5-110 ms happen on the target machines), so runs can report such outliers separately instead of
blaming the code under test.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import heapq
import itertools
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal

from common.stats import Reservoir, percentile_summary

__all__ = [
    "AbsTimer",
    "DeadlineTimer",
    "Stall",
    "StallMonitor",
    "set_gil_switch_interval",
    "set_timer_slack",
    "timerfd_available",
    "summarize_ns",
]

Backend = Literal["auto", "timerfd", "asyncio"]

_CLOCK_MONOTONIC = 1
_TFD_NONBLOCK = os.O_NONBLOCK
_TFD_CLOEXEC = os.O_CLOEXEC
_TFD_TIMER_ABSTIME = 1
_PR_SET_TIMERSLACK = 29
#: How often DeadlineTimer.sleep_until calls its ``poll`` during a spin.
POLL_EVERY_NS = 100_000
#: The GIL switch interval of the wall-clock processes (Python's default is 5 ms).
GIL_SWITCH_INTERVAL_S = 0.0002


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _load_libc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.timerfd_create.restype = ctypes.c_int
        libc.timerfd_settime.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.POINTER(_Itimerspec),
            ctypes.POINTER(_Itimerspec),
        ]
        libc.timerfd_settime.restype = ctypes.c_int
        libc.prctl.argtypes = [ctypes.c_int] + [ctypes.c_ulong] * 4
        libc.prctl.restype = ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc


_LIBC = _load_libc()


def timerfd_available() -> bool:
    """True if timerfd_create works here (Linux with a usable libc)."""
    if _LIBC is None:
        return False
    fd = _LIBC.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
    if fd < 0:
        return False
    os.close(fd)
    return True


def set_timer_slack(ns: int = 1) -> bool:
    """Set the calling thread's timer slack (default 50 us on Linux); True on success.

    The slack lets the kernel coalesce wake-ups up to that late; 1 ns asks for none.  It is
    per thread, so call it from the thread that runs the event loop.
    """
    if _LIBC is None:
        return False
    return _LIBC.prctl(_PR_SET_TIMERSLACK, max(1, int(ns)), 0, 0, 0) == 0


def set_gil_switch_interval() -> None:
    """Set :data:`GIL_SWITCH_INTERVAL_S` for the whole process. Another thread (zenoh's
    callbacks, the Rerun sink, the stall monitor) holding the GIL makes a woken loop wait up
    to the switch interval before it runs; the other way round, a loop spinning before a
    deadline lets a zenoh callback stamp its sample within the interval, not after it."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)


def summarize_ns(values: Any, scale: float = 1e-3) -> dict[str, float | int | None]:
    """n, mean, p50, p99, max, min of ns values, scaled (default: to us)."""
    return percentile_summary(values, scale)


class AbsTimer:
    """One re-armable absolute-deadline timer on an asyncio loop; calls ``callback()``.

    ``arm(deadline_ns)`` replaces any previous deadline (one kernel timer, re-armed, rather
    than one loop handle per event); ``disarm()`` cancels.  The callback runs in the loop when
    the deadline has passed (it is never called early with the timerfd backend; with the
    ``asyncio`` backend the loop may round, so callers should re-check the time).

    ``backend``: ``"timerfd"`` (Linux), ``"asyncio"`` (``loop.call_at``, ms-granular), or
    ``"auto"`` (timerfd when available).
    """

    def __init__(
        self,
        callback: Callable[[], object],
        loop: asyncio.AbstractEventLoop | None = None,
        backend: Backend = "auto",
    ) -> None:
        if backend not in ("auto", "timerfd", "asyncio"):
            raise ValueError(f"backend must be 'auto', 'timerfd' or 'asyncio', got {backend!r}")
        self._loop = loop or asyncio.get_running_loop()
        self._callback = callback
        self.deadline_ns: int | None = None
        self._fd = -1
        self._handle: asyncio.TimerHandle | None = None
        if backend in ("auto", "timerfd") and _LIBC is not None:
            fd = _LIBC.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
            if fd >= 0:
                self._fd = fd
                self._spec = _Itimerspec()
                self._loop.add_reader(fd, self._on_readable)
            elif backend == "timerfd":
                err = ctypes.get_errno()
                raise OSError(err, f"timerfd_create failed: {os.strerror(err)}")
        elif backend == "timerfd":
            raise OSError("timerfd is not available on this platform")
        self.backend: str = "timerfd" if self._fd >= 0 else "asyncio"
        self._closed = False

    def arm(self, deadline_ns: int) -> None:
        """Fire at ``deadline_ns`` (monotonic ns); a past deadline fires on the next loop pass."""
        if self._closed:
            raise RuntimeError("timer is closed")
        deadline_ns = int(deadline_ns)
        self.deadline_ns = deadline_ns
        if self._fd >= 0:
            # An all-zero it_value would disarm the timer instead of firing at once.
            t = max(deadline_ns, 1)
            self._spec.it_value.tv_sec, self._spec.it_value.tv_nsec = divmod(t, 1_000_000_000)
            if _LIBC.timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, self._spec, None) != 0:
                err = ctypes.get_errno()
                raise OSError(err, f"timerfd_settime failed: {os.strerror(err)}")
        else:
            if self._handle is not None:
                self._handle.cancel()
            # loop.time() need not be time.monotonic() (e.g. other loops), so go via an offset.
            when = self._loop.time() + (deadline_ns - time.monotonic_ns()) * 1e-9
            self._handle = self._loop.call_at(when, self._fire)

    def disarm(self) -> None:
        """Cancel the pending deadline, if any."""
        self.deadline_ns = None
        if self._fd >= 0 and not self._closed:
            self._spec.it_value.tv_sec = self._spec.it_value.tv_nsec = 0
            _LIBC.timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, self._spec, None)
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None

    def _on_readable(self) -> None:
        try:
            os.read(self._fd, 8)
        except BlockingIOError:
            # Re-armed between expiry and this callback: the new deadline is not due yet.
            return
        except OSError:
            return
        self._fire()

    def _fire(self) -> None:
        self._handle = None
        if self.deadline_ns is None:
            return
        self.deadline_ns = None
        self._callback()

    def close(self) -> None:
        """Release the timerfd; idempotent."""
        if self._closed:
            return
        self.disarm()
        self._closed = True
        if self._fd >= 0:
            try:
                self._loop.remove_reader(self._fd)
            except (RuntimeError, ValueError):
                pass  # loop already closed
            os.close(self._fd)
            self._fd = -1

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed


class DeadlineTimer:
    """Awaitable absolute deadlines on one kernel timer: ``await t.sleep_until(deadline_ns)``.

    Many coroutines may sleep on one DeadlineTimer; the timer is armed for the earliest
    deadline and sleepers are woken in deadline order.  ``spin_ns`` makes the coroutine wake
    that much early and busy-wait the rest (blocking the loop meanwhile): a median lateness of
    a few us for ~2% of a core at 10 Hz with 1-2 ms, so use it only for sparse, critical events.

    Every return records its lateness (actual - deadline) in ``lateness_ns`` (a bounded
    :class:`common.stats.Reservoir`: exact statistics for the first 32768 wake-ups, a
    uniform sample after) unless ``record=False``.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop | None = None,
        backend: Backend = "auto",
        *,
        timer_slack_ns: int | None = 1,
        record: bool = True,
    ) -> None:
        self._loop = loop or asyncio.get_running_loop()
        if timer_slack_ns is not None:
            self.timer_slack_set = set_timer_slack(timer_slack_ns)
        self._timer = AbsTimer(self._on_fire, self._loop, backend)
        self.backend: str = self._timer.backend
        self._heap: list[tuple[int, int, asyncio.Future[int]]] = []
        self._count = itertools.count()
        self.record = record
        self.lateness_ns = Reservoir()

    async def sleep_until(
        self,
        deadline_ns: int,
        spin_ns: int = 0,
        poll: Callable[[int], object] | None = None,
        poll_every_ns: int = POLL_EVERY_NS,
    ) -> int:
        """Wait until ``deadline_ns`` (monotonic ns); return the actual wake time in ns.

        ``poll(now_ns)`` is called about every ``poll_every_ns`` during the spin (the loop is
        blocked then): a shell reads its transport there, so that what arrives meanwhile is
        taken with its time before the deadline rather than after it, and the socket path
        the read at the deadline goes through stays warm. Measured on this machine kind: the
        first socket read after a 100 ms sleep and a 1.5 ms pure-Python spin took about
        65 us at the median, against 4 us with a read every 100-200 us of the spin.
        """
        if spin_ns < 0:
            raise ValueError(f"spin_ns must be >= 0, got {spin_ns}")
        if poll_every_ns <= 0:
            raise ValueError(f"poll_every_ns must be > 0, got {poll_every_ns}")
        deadline_ns = int(deadline_ns)
        target = deadline_ns - int(spin_ns)
        while time.monotonic_ns() < target:
            fut: asyncio.Future[int] = self._loop.create_future()
            entry = (target, next(self._count), fut)
            heapq.heappush(self._heap, entry)
            if self._heap[0] is entry:
                self._timer.arm(target)
            try:
                await fut
            except asyncio.CancelledError:
                self._discard(entry)
                raise
        if spin_ns:
            mono = time.monotonic_ns
            if poll is None:
                while mono() < deadline_ns:
                    pass
            else:
                next_poll = 0
                while (now := mono()) < deadline_ns:
                    if now >= next_poll:
                        poll(now)
                        next_poll = now + poll_every_ns
        now = time.monotonic_ns()
        if self.record:
            self.lateness_ns.append(now - deadline_ns)
        return now

    def _discard(self, entry: tuple[int, int, asyncio.Future[int]]) -> None:
        try:
            self._heap.remove(entry)
        except ValueError:
            return
        heapq.heapify(self._heap)
        self._rearm()

    def _rearm(self) -> None:
        if self._timer.closed:
            return
        if self._heap:
            self._timer.arm(self._heap[0][0])
        else:
            self._timer.disarm()

    def _on_fire(self) -> None:
        now = time.monotonic_ns()
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, _, fut = heapq.heappop(heap)
            if not fut.done():
                fut.set_result(now)
        self._rearm()

    def lateness_summary(self) -> dict[str, float | int | None]:
        """Lateness statistics in us."""
        return summarize_ns(self.lateness_ns)

    def close(self) -> None:
        """Cancel remaining sleepers and release the kernel timer; idempotent."""
        for _, _, fut in self._heap:
            fut.cancel()
        self._heap.clear()
        self._timer.close()


@dataclass(frozen=True, slots=True)
class Stall:
    """One late monitor tick.  ``kind`` is the best guess at the cause:

    * ``busy``: the loop thread was on a CPU (a long callback, GC, a VM stall while running);
    * ``runqueue``: runnable but waiting for a CPU (other local processes);
    * ``off-cpu``: neither (a VM host stall while the thread slept, or a blocking syscall).
    """

    start_ns: int  # the previous tick: the stall happened somewhere in [start_ns, end_ns]
    deadline_ns: int
    end_ns: int
    lateness_ns: int
    cpu_ns: int
    runq_ns: int | None
    kind: str


class StallMonitor:
    """Periodic self-timing task that detects stalls of the event loop's process.

    Every ``period_s`` it wakes at an absolute deadline and measures its own lateness; a tick
    later than ``threshold_ms`` is recorded as a :class:`Stall` (with thread-CPU and
    run-queue deltas from /proc to classify it).  Use :meth:`overlaps` to flag measurements
    taken during a stall, and :meth:`summary` for reports.  Costs ~100 cheap wake-ups/s.

    Bounded memory for long runs: the tick lateness is a :class:`common.stats.Reservoir`,
    and ``stalls`` keeps the first ``max_stalls`` stalls; the stall count, total, maximum
    and kinds in :meth:`summary` count every one.
    """

    def __init__(
        self,
        period_s: float = 0.01,
        threshold_ms: float = 5.0,
        loop: asyncio.AbstractEventLoop | None = None,
        backend: Backend = "auto",
        max_stalls: int = 10_000,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if not threshold_ms > 0:
            raise ValueError(f"threshold_ms must be > 0, got {threshold_ms}")
        self.period_ns = int(period_s * 1e9)
        self.threshold_ns = int(threshold_ms * 1e6)
        self._loop = loop
        self._backend: Backend = backend
        self._timer: AbsTimer | None = None
        self.stalls: list[Stall] = []
        self.max_stalls = max_stalls
        self.lateness_ns = Reservoir()
        self.ticks = 0
        self._n_stalls = 0
        self._stall_total_ns = 0
        self._stall_max_ns = 0
        self._by_kind: dict[str, int] = {}
        self._schedstat_fd = -1

    def start(self) -> None:
        """Start ticking on the running (or given) loop."""
        loop = self._loop or asyncio.get_running_loop()
        self._timer = AbsTimer(self._tick, loop, self._backend)
        try:
            self._schedstat_fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._schedstat_fd = -1
        self._prev = self._sample()
        self._deadline = self._prev[0] + self.period_ns
        self._timer.arm(self._deadline)

    def _runq_ns(self) -> int | None:
        if self._schedstat_fd < 0:
            return None
        try:
            return int(os.pread(self._schedstat_fd, 128, 0).split()[1])
        except (OSError, ValueError, IndexError):
            return None

    def _sample(self) -> tuple[int, int, int | None]:
        return time.monotonic_ns(), time.thread_time_ns(), self._runq_ns()

    def _tick(self) -> None:
        now, cpu, runq = cur = self._sample()
        if now < self._deadline:  # the asyncio backend may wake a hair early
            self._timer.arm(self._deadline)  # type: ignore[union-attr]
            return
        late = now - self._deadline
        self.ticks += 1
        self.lateness_ns.append(late)
        if late > self.threshold_ns:
            dcpu = cpu - self._prev[1]
            drunq = None if runq is None or self._prev[2] is None else runq - self._prev[2]
            if dcpu >= late // 2:
                kind = "busy"
            elif drunq is not None and drunq >= late // 2:
                kind = "runqueue"
            else:
                kind = "off-cpu"
            self._n_stalls += 1
            self._stall_total_ns += late
            self._stall_max_ns = max(self._stall_max_ns, late)
            self._by_kind[kind] = self._by_kind.get(kind, 0) + 1
            if len(self.stalls) < self.max_stalls:
                self.stalls.append(
                    Stall(self._prev[0], self._deadline, now, late, dcpu, drunq, kind)
                )
        self._prev = cur
        # Skip missed ticks rather than firing a burst after a stall.
        self._deadline += self.period_ns * max(1, (now - self._deadline) // self.period_ns + 1)
        self._timer.arm(self._deadline)  # type: ignore[union-attr]

    def overlaps(self, t0_ns: int, t1_ns: int) -> bool:
        """True if [t0_ns, t1_ns] intersects the window of any recorded stall."""
        return any(s.start_ns <= t1_ns and t0_ns <= s.end_ns for s in self.stalls)

    def summary(self) -> dict[str, Any]:
        """Tick count, stall count/total/max (ms) per kind, tick lateness (ms), the stalls."""
        return {
            "period_ms": self.period_ns / 1e6,
            "threshold_ms": self.threshold_ns / 1e6,
            "ticks": self.ticks,
            "stalls": self._n_stalls,
            "stall_total_ms": self._stall_total_ns / 1e6,
            "stall_max_ms": self._stall_max_ns / 1e6,
            "by_kind": dict(self._by_kind),
            "tick_lateness_ms": summarize_ns(self.lateness_ns, 1e-6),
            "events": [asdict(s) for s in self.stalls[:100]],
        }

    def stop(self) -> None:
        """Stop ticking; idempotent.  Recorded stalls stay available."""
        if self._timer is not None:
            self._timer.close()
            self._timer = None
        if self._schedstat_fd >= 0:
            os.close(self._schedstat_fd)
            self._schedstat_fd = -1
