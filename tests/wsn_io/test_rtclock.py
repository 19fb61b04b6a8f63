"""wsn_io.rtclock: absolute-deadline timers and the stall monitor (short wall-clock runs)."""

import asyncio
import sys
import time

import pytest

from wsn_io.hostprobe import HostProbe
from wsn_io.rtclock import (
    AbsTimer,
    DeadlineTimer,
    StallMonitor,
    set_timer_slack,
    summarize_ns,
    timerfd_available,
)

MS = 1_000_000
BACKENDS = ["asyncio"] + (["timerfd"] if timerfd_available() else [])
# The asyncio backend rounds epoll's timeout up to whole ms: up to 1 ms by design.
ROUNDING_US = {"asyncio": 1000.0, "timerfd": 0.0}


def host_p99_us(probe: HostProbe) -> float:
    h = probe.stop()
    assert "error" not in h, h
    return h["timer_wake_us"]["p99"]


def test_summarize_ns():
    s = summarize_ns([1000, 2000, 3000])
    assert (s["n"], s["p50"], s["max"], s["min"]) == (3, 2.0, 3.0, 1.0)
    assert summarize_ns([])["n"] == 0


def test_backend_validation():
    async def main():
        with pytest.raises(ValueError, match="backend"):
            AbsTimer(lambda: None, backend="epoll")

    asyncio.run(main())


@pytest.mark.wallclock
@pytest.mark.parametrize("backend", BACKENDS)
def test_deadline_timer_fires_in_order_and_records_lateness(backend):
    probe = HostProbe(period_s=0.001)
    probe.start()

    ref: list[int] = []

    async def main():
        t = DeadlineTimer(backend=backend)
        assert t.backend == backend
        base = time.monotonic_ns() + 5 * MS
        order = []

        async def sleeper(i, deadline):
            woke = await t.sleep_until(deadline)
            order.append(i)
            return woke, deadline

        # Deadlines given out of order: they must complete in deadline order, never early.
        offsets = [7, 1, 5, 3, 9, 2]
        res = await asyncio.gather(*(sleeper(i, base + o * MS) for i, o in enumerate(offsets)))
        assert order == sorted(range(len(offsets)), key=lambda i: offsets[i])
        assert all(woke >= deadline for woke, deadline in res)
        # Sequential absolute deadlines (the periodic use), with and without a final spin;
        # between them, a plain blocking sleep of this process as the reference of what the
        # host lets this process have at that moment.
        d = time.monotonic_ns()
        for k in range(20):
            d += 3 * MS
            woke = await t.sleep_until(d, spin_ns=1 * MS if k % 2 else 0)
            assert woke >= d
            r = time.monotonic_ns() + 3 * MS
            time.sleep(3e-3)
            ref.append(time.monotonic_ns() - r)
            d = time.monotonic_ns()
        # A deadline in the past returns at once.
        assert await t.sleep_until(0) >= 0
        assert len(t.lateness_ns) == 27
        s = t.lateness_summary()
        assert s["n"] == 27 and s["min"] >= 0
        t.close()
        return s

    s = asyncio.run(main())
    host = host_p99_us(probe)
    own = summarize_ns(ref)["p50"]
    print(f"{backend}: lateness us {s}, host timer p99 {host:.1f} us, this process's own "
          f"sleep p50 {own:.1f} us")
    # The typical wake-up is no later than the host lets one be (the p99 of the probe in
    # the same run, or, when the suite's other processes starve this one more than the
    # probe's, the median of this process's own sleeps between), plus the backend's
    # rounding: catches a timer that is late by design (a relative deadline, a lost
    # absolute flag, ms rounding in the timerfd path). CI once saw a p50 of 30.7 ms
    # against a probe p99 of 4.1 ms, with nothing wrong in the timer.
    assert s["p50"] <= max(host, own) + ROUNDING_US[backend] + 200.0


@pytest.mark.wallclock
def test_the_spin_polls_before_the_deadline_and_only_during_the_spin():
    """The sensor node reads its transport through sleep_until's poll: every call falls in
    the spin (never before it, never at or after the deadline), and they come at the period
    asked (a spin of 2 ms polled every 200 us: 10 calls), fewer only by the time this thread
    was off its CPU meanwhile (wall time less thread CPU time: another process's turn, or
    the hypervisor's, whose steal this kernel leaves out of a thread's CPU time). A timer the
    host woke after the deadline has no spin and no call: such tries are counted and
    printed, and the test waits for five that spun."""

    async def main():
        t = DeadlineTimer(record=False)
        calls: list[tuple[int, int]] = []

        def poll(now: int) -> None:
            calls.append((now, time.thread_time_ns()))

        out, late = [], 0
        while len(out) < 5 and late < 50:
            calls.clear()
            deadline = time.monotonic_ns() + 5 * MS
            woke = await t.sleep_until(deadline, 2 * MS, poll, 200_000)
            end = (time.monotonic_ns(), time.thread_time_ns())
            assert woke >= deadline
            if calls:
                out.append((deadline, list(calls), end))
            else:
                late += 1
        calls.clear()
        await t.sleep_until(time.monotonic_ns() + 2 * MS, 0, poll)
        no_spin = list(calls)
        with pytest.raises(ValueError):
            await t.sleep_until(0, MS, poll, 0)
        t.close()
        return out, no_spin, late

    out, no_spin, late = asyncio.run(main())
    print(f"{late} tries woke after their deadline (the host's doing): no spin, no poll")
    assert no_spin == []  # no spin, no poll
    assert len(out) == 5
    for deadline, calls, (wall_end, cpu_end) in out:
        times = [c for c, _ in calls]
        assert all(deadline - 2 * MS <= c < deadline for c in times)
        gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
        assert all(g >= 200_000 for g in gaps)
        assert len(calls) <= 10
        # From the first call to the return: the time this thread was not running.
        off_cpu = (wall_end - times[0]) - (cpu_end - calls[0][1])
        expected = (deadline - times[0] - max(off_cpu, 0)) // 200_000
        assert len(calls) >= expected, (len(calls), expected, off_cpu)


@pytest.mark.wallclock
def test_deadline_timer_cancel_and_close():
    async def main():
        t = DeadlineTimer()
        far = asyncio.ensure_future(t.sleep_until(time.monotonic_ns() + 10_000 * MS))
        near = asyncio.ensure_future(t.sleep_until(time.monotonic_ns() + 2 * MS))
        await asyncio.sleep(0)
        far.cancel()
        assert await near > 0
        with pytest.raises(asyncio.CancelledError):
            await far
        pending = asyncio.ensure_future(t.sleep_until(time.monotonic_ns() + 10_000 * MS))
        await asyncio.sleep(0)
        t.close()
        with pytest.raises(asyncio.CancelledError):
            await pending
        with pytest.raises(ValueError):
            await t.sleep_until(0, spin_ns=-1)

    asyncio.run(main())


@pytest.mark.wallclock
@pytest.mark.parametrize("backend", BACKENDS)
def test_abs_timer_rearm_and_disarm(backend):
    async def main():
        fired = []
        timer = AbsTimer(lambda: fired.append(time.monotonic_ns()), backend=backend)
        now = time.monotonic_ns()
        timer.arm(now + 500 * MS)
        timer.arm(now + 3 * MS)  # re-arming replaces the deadline
        await asyncio.sleep(0.05)
        assert len(fired) == 1 and fired[0] >= now + 3 * MS
        timer.arm(time.monotonic_ns() + 3 * MS)
        timer.disarm()
        await asyncio.sleep(0.02)
        assert len(fired) == 1
        timer.close()
        timer.close()
        with pytest.raises(RuntimeError):
            timer.arm(0)

    asyncio.run(main())


@pytest.mark.wallclock
def test_stall_monitor_records_lateness_and_detects_a_blocked_loop():
    probe = HostProbe(period_s=0.001)
    probe.start()

    async def main():
        mon = StallMonitor(period_s=0.005, threshold_ms=5.0)
        mon.start()
        await asyncio.sleep(0.05)
        t_end = time.monotonic_ns() + 30 * MS
        while time.monotonic_ns() < t_end:  # hog the loop thread for 30 ms
            pass
        await asyncio.sleep(0.03)
        mon.stop()
        return mon

    mon = asyncio.run(main())
    s = mon.summary()
    assert s["ticks"] >= 5 and len(mon.lateness_ns) == s["ticks"]
    assert s["stalls"] >= 1
    busy = [st for st in mon.stalls if st.lateness_ns >= 20 * MS]
    # The loop was held by its own thread: on a CPU ("busy") or, on a loaded host, partly
    # waiting for one ("runqueue"), never off the CPU; the split is the host's business.
    assert busy and busy[0].kind in ("busy", "runqueue")
    if busy[0].runq_ns is not None:
        assert busy[0].cpu_ns + busy[0].runq_ns >= 0.8 * busy[0].lateness_ns
    assert mon.overlaps(busy[0].end_ns - 1, busy[0].end_ns + 1)
    assert not mon.overlaps(0, 1)
    host = host_p99_us(probe)
    assert s["tick_lateness_ms"]["p50"] * 1e3 <= host + 200.0


def test_stall_monitor_validation():
    with pytest.raises(ValueError):
        StallMonitor(period_s=0)
    with pytest.raises(ValueError):
        StallMonitor(threshold_ms=-1)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux-only")
def test_set_timer_slack():
    # /proc/self is the main thread, which is the one pytest runs tests in.
    with open("/proc/self/timerslack_ns") as f:
        old = int(f.read())
    try:
        assert set_timer_slack(1) is True
        with open("/proc/self/timerslack_ns") as f:
            assert int(f.read()) == 1
    finally:
        set_timer_slack(old)
