"""netem.shell.service: the added error set beside the host probe (no wall clock: fed by hand)."""

import asyncio
import time

import pytest

from netem.delay import ShiftedExponentialDelay
from netem.engine import NetemEngine
from netem.link import Link
from netem.loss import BernoulliLoss
from netem.shell.service import NetemService
from tests.links import receive, release


class FakeProbe:
    """What HostProbe gives the service after the run: its summary and stall windows."""

    def __init__(self, windows):
        self.windows = windows

    def stop(self):
        return {"timer_wake_us": {"n": 1000, "p50": 40.0, "p99": 100.0, "max": 9000.0},
                "steal_percent": 1.0,
                "stalls": {"count": len(self.windows), "windows_ns": self.windows}}

    def start(self):
        pass

    def stall_windows(self):
        return [tuple(w) for w in self.windows]


def test_sends_in_host_stalls_are_set_apart_and_the_ratio_uses_the_whole_run():
    async def main():
        link = Link("sc", ShiftedExponentialDelay(0.03, 0.0), BernoulliLoss(0.0), 1, 0,
                    keep_records=False)
        svc = NetemService(NetemEngine([link]), {"sc": lambda d: None}, stall_monitor=False,
                           host_probe=False)
        # Ten sends, each 50 us late, but two around a host stall from t=1000 to t=2000 us:
        # one due inside it, one due before it and sent after it began.
        for i in range(10):
            due = 10_000 + i * 100_000
            svc.sched_ns.append(due)
            svc.actual_ns.append(due + 50_000)
        svc.sched_ns.append(1_500_000)
        svc.actual_ns.append(1_500_000 + 400_000)
        svc.sched_ns.append(990_000)
        svc.actual_ns.append(1_100_000)
        svc.host_probe = FakeProbe([[1_000_000, 2_000_000]])
        receive(link, b"x", 0)  # a mean delay of 30 ms for host_limited
        release(link, 1 << 60)
        svc.close()
        return svc.stats()

    st = asyncio.run(main())
    assert st["sends_in_host_stalls"] == 2
    assert st["added_error_excl_host_stalls_us"]["n"] == 10
    assert st["added_error_excl_host_stalls_us"]["max"] == pytest.approx(50.0)
    assert st["added_error_us"]["n"] == 12
    # The ratio compares the whole run's p99 with the host's (stalls in on both sides).
    assert st["added_error_over_host_p99"] == pytest.approx(st["added_error_us"]["p99"] / 100)
    # 100 us of host p99 against a 30 ms mean delay: 0.33 %, not host-limited.
    assert st["host_limited"] is False
    assert st["host_noise_share"] == pytest.approx(100e-6 / 0.03)
    assert st["host"]["steal_percent"] == 1.0


def _forty_due_at_once(send, **kw):
    """A service on one link (no delay, 30 % loss, seed 4) fed 40 datagrams that arrived 1 ms
    ago, so due at once: the batch, the release from the read loop, the close."""

    async def main():
        link = Link("sc", ShiftedExponentialDelay(0.0, 0.0), BernoulliLoss(0.3), 4, 0)
        svc = NetemService(NetemEngine([link]), {"sc": send}, stall_monitor=False,
                           host_probe=False, **kw)
        t_in = time.monotonic_ns() - 1_000_000
        for i in range(40):
            svc.arrive("sc", bytes([i]), t_in + i)
        svc.arrivals_done()
        svc.release_due()
        svc.close()
        return svc

    return asyncio.run(main())


def test_the_trace_has_each_datagram_s_actual_send_time_and_its_drops(tmp_path):
    """The service writes its trace from the engine's events: a dropped datagram once, at
    arrival; a released one with the time it was really sent, not the scheduled one."""
    import csv
    import time

    from netem.shell.trace import TraceWriter

    sent_at = []
    svc = _forty_due_at_once(lambda d: sent_at.append(time.monotonic_ns()),
                             trace=TraceWriter(tmp_path / "t.csv"))
    with open(tmp_path / "t.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    dropped = [r for r in rows if r["dropped"] == "1"]
    out = [int(r["t_out_ns"]) for r in rows if r["dropped"] == "0"]
    assert len(rows) == 40 and dropped and len(out) == len(sent_at) == 40 - len(dropped)
    assert out == list(svc.actual_ns)
    assert all(o >= s for o, s in zip(out, sent_at, strict=True))


class RecordingSink:
    """A live view's sink: what the service hands it, or (disabled) a sink that must not be
    called on the release path at all."""

    def __init__(self, enabled):
        self.enabled = enabled
        self.logged = []

    def log(self, ev):
        if not self.enabled:
            raise AssertionError("a disabled sink was called on the release path")
        self.logged.append(ev)

    def close(self):
        pass


@pytest.mark.parametrize("enabled", [True, False])
def test_the_live_view_gets_each_release_with_its_actual_send_time(enabled):
    from common.events import PacketFate, PacketReleased

    sink = RecordingSink(enabled)
    svc = _forty_due_at_once(lambda d: None, sink=sink)
    if not enabled:
        assert sink.logged == []
        return
    released = [ev for ev in sink.logged if type(ev) is PacketReleased]
    dropped = [ev for ev in sink.logged if type(ev) is PacketFate]
    assert dropped and all(ev.dropped for ev in dropped)
    assert len(released) + len(dropped) == 40
    # Each released record carries the time it was really sent, the rest of its fate intact.
    assert [ev.fate.t_out_ns for ev in released] == list(svc.actual_ns)
    assert all(ev.fate.t_out_ns >= ev.fate.t_in_ns + ev.fate.delay_ns for ev in released)
    assert all(not ev.fate.dropped and ev.fate.direction == "sc" for ev in released)
    assert sorted(ev.fate.seq for ev in released + [PacketReleased(d, 0) for d in dropped]) \
        == list(range(40))


def test_each_send_keeps_its_own_schedule_when_the_engine_s_queue_overflows():
    """A burst larger than the engine's event queue: the oldest release events are lost (and
    counted), their sends count as on time, and every later send keeps its own schedule."""
    from common.events import EventQueue

    svc = _forty_due_at_once(lambda d: None)
    kept = len(svc.actual_ns)
    assert svc.release_events_lost == 0 and kept > 20
    assert len(svc.sched_ns) == kept

    async def main():
        link = Link("sc", ShiftedExponentialDelay(0.0, 0.0), BernoulliLoss(0.3), 4, 0)
        engine = NetemEngine([link])
        svc = NetemService(engine, {"sc": lambda d: None}, stall_monitor=False,
                           host_probe=False)
        engine._events = EventQueue(maxlen=8)  # what a day-long burst does to 4096
        t_in = time.monotonic_ns() - 1_000_000
        for i in range(40):
            svc.arrive("sc", bytes([i]), t_in + i)
        svc.release_due()
        svc.close()
        return svc, t_in

    small, t_in = asyncio.run(main())
    n = len(small.actual_ns)
    assert n == kept and len(small.sched_ns) == n
    assert small.release_events_lost == n - 8
    # The last 8 sends have their scheduled times (their arrival: no delay), in order; the
    # others count as sent on time.
    sched, actual = list(small.sched_ns), list(small.actual_ns)
    assert sched[:n - 8] == actual[:n - 8]
    last = sched[n - 8:]
    assert last == sorted(last) and all(t_in <= x <= t_in + 39 for x in last)
    assert small.stats()["release_events_lost"] == n - 8
