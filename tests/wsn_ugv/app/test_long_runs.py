"""Long runs (issue 9, item 4): run.laps, and records that stay bounded in memory.

A wall-clock soak drives the closed path many times for half an hour, so nothing the
cores or the shells keep per slot, sample or step may pile up: the records stream to
sinks (the traces) and only rings of them stay.
"""

from __future__ import annotations

import gc
import tracemalloc
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from base_station.station import BaseStation
from common.config import ConfigError, load_config, resolve_scenario
from common.events import EVENT_QUEUE_LEN, DHatFinal, OdometryRecorded, SampleTaken, SlotPlayed
from common.limits import RING
from common.path import make_path
from common.records import RecordLog
from common.system import build_system
from sensor_node.node import SensorNode
from tests.cores import answer, sample
from wsn_ugv.app.sim import VirtualRunner


def _system(laps=1, scenario="e", **run):
    cfg = load_config()
    cfg["run"]["laps"] = laps
    cfg["run"].update(run)
    return build_system(resolve_scenario(cfg, scenario))


def _core_memory() -> int:
    """Bytes traced as allocated by the floor and the cores (tracemalloc sees every thread:
    a browser driver or a log thread left by an earlier test must not count)."""
    root = Path(__file__).resolve().parents[3]
    snap = tracemalloc.take_snapshot().filter_traces(
        [tracemalloc.Filter(True, str(root / pkg / "*")) for pkg in
         ("common", "sensor_node", "base_station", "netem")])
    return sum(st.size for st in snap.statistics("filename"))


def _ideal_slot(node, base, due: dict[int, list[bytes]], slot: int, T: int) -> None:
    """One slot of the node and the station on an ideal network: each control packet
    reaches the actuator just before the next slot."""
    t = slot * T
    for pkt in due.pop(slot, []):
        node.receive_datagram(pkt, t - 1)
    d = sample(node, t)
    node.actuate(t)
    if d is not None:
        for pkt in answer(base, d, t + 1):
            due.setdefault(slot + 1, []).append(pkt)


def _drain(*cores) -> int:
    """Pull every event of the cores, as a shell does after each call; how many."""
    return sum(1 for c in cores for _ in iter(c.next_event, None))


def _closed_loop(keep, slots, marks=(), drain=True, keep_slots=False):
    """The sans-IO node and station on an ideal one-slot network, on a long path (never
    done); the traced memory at each slot count of ``marks`` (tracemalloc is slow, so it
    runs from the first mark on only). ``drain``: the events are pulled after each slot
    (and counted by kind in the node's ``pulled``; with ``keep_slots`` the slots kept in
    its ``played``: the memory a driver that keeps them pays, not the cores)."""
    system = _system(laps=40)
    T = system.T_ns
    node, base = SensorNode(system, 3), BaseStation(system, keep=keep)
    node.pulled = Counter()
    node.played = []
    due: dict[int, list[bytes]] = {}
    mem = []
    try:
        for slot in range(slots + 1):
            if slot in marks:
                gc.collect()
                if not tracemalloc.is_tracing():
                    tracemalloc.start()
                mem.append(_core_memory())
            if slot == slots:
                break
            _ideal_slot(node, base, due, slot, T)
            if drain:
                for ev in iter(node.next_event, None):
                    node.pulled[type(ev)] += 1
                    if keep_slots and type(ev) is SlotPlayed:
                        node.played.append(ev)
                _drain(base)
    finally:
        tracemalloc.stop()
    return node, base, mem


def test_events_nobody_pulls_stay_bounded_and_are_counted():
    """A shell that never pulls the events (a stalled consumer, a bug) cannot make a core
    grow: each keeps the newest EVENT_QUEUE_LEN and counts the ones it dropped."""
    node, base, _ = _closed_loop(8, EVENT_QUEUE_LEN + 600, drain=False)
    assert len(node._events) == EVENT_QUEUE_LEN and node.events_dropped > 0
    made = node.slot + node.slot // node.N  # a slot and a sample event each...
    assert node.events_dropped + EVENT_QUEUE_LEN >= made  # ... plus the sends and receipts
    # The newest are the ones kept: the last event is the last slot played.
    last = list(node._events._q)[-1]
    assert isinstance(last, SlotPlayed) and last.slot == node.slot - 1
    assert len(base._events) <= EVENT_QUEUE_LEN
    assert _drain(node) == EVENT_QUEUE_LEN and node.next_event() is None


def _sizes(node, base):
    # The cores keep no per-slot, per-sample or per-step record (their events are): only
    # the station's state, bounded by keep, and the node's send times.
    assert not hasattr(node, "slots") and not hasattr(base, "steps")
    return {
        "odometry": len(base.odometry),
        "d_hat": len(base.d_hat),
        "sent": len(base.sent),
        "switches": len(base.switches.slots),
        "send_times": len(node._send_time),
    }


def test_the_cores_records_stay_bounded_as_the_run_grows():
    """N and 4N slots: the same containers' sizes, and the memory does not grow with them."""
    n, keep = 200, 16
    node1, base1, _ = _closed_loop(keep, n)
    node4, base4, mem = _closed_loop(keep, 4 * n, marks=(n, 2 * n, 4 * n))
    s1, s4 = _sizes(node1, base1), _sizes(node4, base4)
    assert s1 == s4, (s1, s4)
    assert max(s4.values()) <= 2 * keep + 1
    # ... while every record was made (and went to the sinks).
    assert node4.pulled[SlotPlayed] == 4 * n and node4.pulled[SampleTaken] == 2 * n
    assert base4.stats.received >= n
    # The round-trip reservoir counts every one and keeps a fixed buffer.
    assert len(node4.stats.rtt_ns) == node4.stats.round_trips > n // 2
    # Once the rings are full, 2N more slots add (almost) nothing: kept records would
    # cost ~1 KB per slot.
    grown = mem[2] - mem[1]
    assert grown < 16_000, f"{grown} bytes more after {2 * n} more slots"


def test_events_carry_every_record_once_in_order():
    """What streams out of a bounded station as events is what an unbounded one keeps."""
    full_node, full, _ = _closed_loop(None, 400, keep_slots=True)
    full_slots = full_node.played
    got_odo, got_dh = {}, {}
    order = []
    slots = []

    system = _system(laps=40)
    node, base = SensorNode(system, 3), BaseStation(system, keep=8)

    def take() -> None:
        for ev in iter(base.next_event, None):
            if isinstance(ev, OdometryRecorded):
                assert ev.k not in got_odo
                order.append(ev.k)
                got_odo[ev.k] = ev.pose
            elif isinstance(ev, DHatFinal):
                assert ev.slot not in got_dh
                got_dh[ev.slot] = ev.d_hat
        slots.extend(ev for ev in iter(node.next_event, None) if isinstance(ev, SlotPlayed))

    due: dict[int, list[bytes]] = {}
    for slot in range(400):
        _ideal_slot(node, base, due, slot, system.T_ns)
        take()
    base.flush_records()
    take()
    assert got_odo == full.odometry and order == sorted(order)
    assert got_dh == full.d_hat
    assert [s.pose for s in slots] == [s.pose for s in full_slots]
    assert node.t_start_ns == full_node.t_start_ns
    assert node.events_dropped == base.events_dropped == 0


def test_record_log_keeps_the_newest():
    log: RecordLog[int] = RecordLog(keep=3)
    for i in range(10):
        log.append(i)
    assert list(log) == [7, 8, 9] and log.last == 9 and log.count == 10 and len(log) == 3
    with pytest.raises(ValueError):
        RecordLog(keep=0)


def test_a_bounded_virtual_run_gives_the_same_summary():
    """Rings plus the compact recorder compute J1-J4 exactly as the full records do."""
    system = _system()
    for seed in (1, 4):
        full = VirtualRunner(system, seed, keep_records=True).run()
        ring = VirtualRunner(system, seed, keep_records=False).run()
        assert full.summary() == ring.summary()
        assert len(ring.records.slots) == RING < len(full.records.slots)


def test_laps_drive_the_square_again_and_the_costs_cover_the_whole_run():
    one = VirtualRunner(_system(1), 2).run()
    three = VirtualRunner(_system(3), 2).run()
    assert one.completed and three.completed
    # Three laps take three times as long, and J1 sums over the whole run.
    assert three.costs.J3 == pytest.approx(3 * one.costs.J3, rel=0.05)
    assert 2.4 * one.costs_true.J1 < three.costs_true.J1 < 3.6 * one.costs_true.J1
    # The run ends where it started, after the last lap; a long run keeps rings only.
    assert np.hypot(*three.node.truth()[:2]) < 0.1
    assert len(three.records.slots) == RING


def test_one_lap_is_the_path_it_always_was():
    p = make_path("square", 0.48)
    assert p.points.tolist() == [[0, 0], [0.24, 0], [0.24, 0.48], [-0.24, 0.48], [-0.24, 0],
                                 [0, 0]]
    p3 = make_path("square", 0.48, laps=3)
    assert p3.length == pytest.approx(3 * p.length)
    xy = np.random.default_rng(0).uniform(-0.5, 0.8, (50, 2))
    assert np.array_equal(p3.distance(xy), p.distance(xy))
    # The window search of a many-lap path finds what a scan of every segment does.
    for s_min in (0.1, 1.9, 3.5):
        q = p3.point_at(s_min + 0.05) + 0.01
        assert p3.project(q, s_min, s_min + 0.17) == pytest.approx(s_min + 0.05, abs=0.011)


def test_laps_need_a_closed_path():
    cfg = load_config()
    cfg["run"]["laps"] = 2
    cfg["path"]["kind"] = "staircase"
    with pytest.raises(ConfigError, match="closed path"):
        resolve_scenario(cfg, "e")
    cfg["path"]["kind"] = "square"
    cfg["run"]["laps"] = 0
    with pytest.raises(ConfigError, match="run.laps"):
        resolve_scenario(cfg, "e")


def test_the_run_gives_up_after_laps_times_t_max():
    r = VirtualRunner(_system(2, t_max=15.0), 1).run()
    assert not r.completed and r.t_done is None
    assert r.costs.J3 == pytest.approx(30.0, abs=0.25)
