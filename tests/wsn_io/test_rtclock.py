"""wsn_io.rtclock: absolute-deadline timers and the stall monitor (short wall-clock runs)."""

import asyncio
import sys
import time

import pytest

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
# Gross guards on a timer's lateness (us), at least 10x beyond what the product reaches
# here under stress-ng --cpu 2 (this process without SCHED_FIFO): the best wake-up of a
# run, 1 ms at worst there (the asyncio backend rounds to whole ms by design), and the
# median, up to 12.5 ms there. A timer that sleeps 100 ms too long fails the first.
GROSS_MIN_US = 20_000.0
GROSS_P50_US = 150_000.0
# A 2 ms spin polled every 200 us gets 10 calls when the host lets it run through; the
# test tries spins until one got this many (a spin polling once, or only at its start,
# never does). Under stress-ng --cpu 2 a spin got 1-10.
GROSS_MIN_POLLS = 8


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
    async def main():
        t = DeadlineTimer(backend=backend)
        assert t.backend == backend
        # Deadlines given out of order: they must complete in deadline order, never early.
        # A sleeper that starts after its deadline (this process held off between the
        # deadlines' computation and the sleepers' start: 3-9 ms under stress-ng) returns at
        # once, as documented, so the order is judged on a round in which every sleeper
        # started before its deadline; the test tries rounds until it has one.
        offsets = [7, 1, 5, 3, 9, 2]
        rounds = 0
        while True:
            rounds += 1
            base = time.monotonic_ns() + 20 * MS
            order = []
            started = {}

            async def sleeper(i, deadline, order=order, started=started):
                started[i] = time.monotonic_ns()
                woke = await t.sleep_until(deadline)
                order.append(i)
                return woke, deadline

            res = await asyncio.gather(*(sleeper(i, base + o * MS)
                                         for i, o in enumerate(offsets)))
            assert all(woke >= deadline for woke, deadline in res)
            if all(started[i] < base + o * MS for i, o in enumerate(offsets)) or rounds == 50:
                break
        assert order == sorted(range(len(offsets)), key=lambda i: offsets[i]), rounds
        # Sequential absolute deadlines (the periodic use), with and without a final spin.
        d = time.monotonic_ns()
        for k in range(20):
            d += 3 * MS
            woke = await t.sleep_until(d, spin_ns=1 * MS if k % 2 else 0)
            assert woke >= d
            d = time.monotonic_ns()
        # A deadline in the past returns at once.
        assert await t.sleep_until(0) >= 0
        n = 6 * rounds + 21
        assert len(t.lateness_ns) == n
        s = t.lateness_summary()
        assert s["n"] == n and s["min"] >= 0
        t.close()
        return s

    s = asyncio.run(main())
    print(f"{backend}: lateness us {s}")
    # Gross guards only: a timer that sleeps 100 ms too long fails them, and one that waits
    # on a relative deadline never returns; how late the timer is against the host's own
    # timer is the timing report's (wsn_ugv/app/selftest/actuation.py: deadline_timer).
    assert s["min"] <= GROSS_MIN_US and s["p50"] <= GROSS_P50_US, s


@pytest.mark.wallclock
def test_the_spin_polls_before_the_deadline_and_only_during_the_spin():
    """The sensor node reads its transport through sleep_until's poll: every call falls in
    the spin (never before it, never at or after the deadline), at most at the period asked
    (a spin of 2 ms polled every 200 us: at most 10 calls, no two closer than 200 us). A
    timer the host woke after the deadline has no spin and no call: such tries are counted
    and printed, and the test waits for five that spun. How many calls a spin gets is the
    host's business (a thread held off its CPU in the spin makes none meanwhile): the
    count per spin is a figure of the timing report; here, only a gross guard: of up to
    300 spins, one polls through at its period."""

    async def main():
        t = DeadlineTimer(record=False)
        calls: list[int] = []

        def poll(now: int) -> None:
            calls.append(now)

        # Five spins that polled at least once, and more until one polled through
        # (GROSS_MIN_POLLS calls): a thread the host holds off in its spin polls less.
        out, late = [], 0
        while (len(out) < 5 or max(len(c) for _, c in out) < GROSS_MIN_POLLS) and (
                len(out) + late < 300):
            calls.clear()
            deadline = time.monotonic_ns() + 5 * MS
            woke = await t.sleep_until(deadline, 2 * MS, poll, 200_000)
            assert woke >= deadline
            if calls:
                out.append((deadline, list(calls)))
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
    print(f"{late} tries woke after their deadline (the host's doing): no spin, no poll; "
          f"calls per spin {[len(c) for _, c in out]}")
    assert late + len(out) < 300, "no spin of 300 polled through"
    assert no_spin == []  # no spin, no poll
    assert len(out) >= 5
    for deadline, times in out:
        assert all(deadline - 2 * MS <= c < deadline for c in times)
        gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
        assert all(g >= 200_000 for g in gaps)
        assert len(times) <= 10
    # Gross guard: a spin that polls once (or only at its start) never gets there.
    assert max(len(c) for _, c in out) >= GROSS_MIN_POLLS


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
    async def main():
        mon = StallMonitor(period_s=0.005, threshold_ms=5.0)
        mon.start()
        await asyncio.sleep(0.05)
        h0 = time.monotonic_ns()
        h1 = h0 + 30 * MS
        while time.monotonic_ns() < h1:  # hog the loop thread for 30 ms
            pass
        await asyncio.sleep(0.03)
        mon.stop()
        return mon, h0, h1

    mon, h0, h1 = asyncio.run(main())
    s = mon.summary()
    print(f"ticks {s['ticks']}, tick lateness ms {s['tick_lateness_ms']}, stalls "
          f"{[(st.kind, round(st.lateness_ns / 1e6, 1)) for st in mon.stalls]}")
    # It kept ticking (a monitor that stops after one tick fails), every tick recorded.
    assert s["ticks"] >= 2 and len(mon.lateness_ns) == s["ticks"]
    # The hog: a tick was due at most a period after it began (h0) and could not run
    # before it ended (h1), so a stall of at least 25 ms is recorded across h1. Others
    # may be the host's (a fresh-clone run under stress-ng had an off-cpu one of 21 ms
    # before the hog).
    hog = [st for st in mon.stalls if st.deadline_ns <= h0 + 5 * MS and st.end_ns >= h1]
    assert len(hog) == 1 and hog[0].lateness_ns >= h1 - (h0 + 5 * MS), mon.stalls
    assert s["stalls"] >= 1
    # The loop was held by its own thread: on a CPU ("busy") or, on a loaded host, partly
    # waiting for one ("runqueue"), never off the CPU; the split is the host's business.
    assert hog[0].kind in ("busy", "runqueue")
    if hog[0].runq_ns is not None:
        assert hog[0].cpu_ns + hog[0].runq_ns >= 0.5 * hog[0].lateness_ns
    assert mon.overlaps(hog[0].end_ns - 1, hog[0].end_ns + 1)
    assert not mon.overlaps(0, 1)
    # Gross guards on the ticks: a monitor that sleeps 100 ms too long fails them.
    tl = s["tick_lateness_ms"]
    assert tl["min"] * 1e3 <= GROSS_MIN_US and tl["p50"] * 1e3 <= GROSS_P50_US, tl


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
