"""The sensor node's typed events (common/events.py), driven with no process.

What a shell, a trace or the live view learns of the node comes only from these events:
each must say what happened, with the values the node acted on.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from common.auth import ChannelAuth
from common.config import load_config, resolve_scenario
from common.events import (
    ControlReceived,
    MeasurementSent,
    Refused,
    RoundTrip,
    SafeStop,
    SampleTaken,
    SlotPlayed,
)
from common.system import build_system
from common.wire import ControlPacket, Decoder, Measurement, encode
from sensor_node.node import SensorNode

KEY = bytes(range(32))


def _system(name: str = "e"):
    return build_system(resolve_scenario(load_config(), name))


def _drain(node: SensorNode) -> list:
    return list(iter(node.next_event, None))


def _packet(node: SensorNode, k: int, seq: int, volts=(7.0, 5.0), epoch=None) -> ControlPacket:
    return ControlPacket.from_array(
        node.robot, seq, k, 0, np.tile([list(volts)], (node.L, 1)), node.N,
        sensor_epoch=node.epoch if epoch is None else epoch,
    )


def test_a_slot_and_a_sample_are_told_as_they_happened():
    system = _system()
    node = SensorNode(system, seed=1, epoch=3)
    t = node.get_timer()
    node.sample(t)
    ((data, dest),) = node.datagrams_to_send(t)
    assert dest == "base" and node.datagrams_to_send(t) == []  # pulled once
    node.actuate(t + 250_000)
    evs = _drain(node)
    kinds = [type(e) for e in evs]
    # Bootstrap: the first sample is always sent, then the slot is played.
    assert kinds == [SampleTaken, MeasurementSent, SlotPlayed]
    smp, sent, slot = evs
    msg = Decoder(Measurement).decode(data)
    assert smp.sent and smp.seq == msg.seq == sent.seq and smp.k == msg.k == sent.k == 0
    assert smp.y == msg.w and sent.size == len(data) and sent.t_ns == t
    # The slot event is the node's only record of it, with the lateness the shell had.
    assert slot.slot == 0 and node.slot == 1 and slot.now_ns - slot.t_ns == 250_000
    assert slot.kp is None and slot.u == (0.0, 0.0) and slot.pose == tuple(system.pose0)
    assert node.next_event() is None


def test_a_packet_buffered_then_replayed_then_expired():
    system = _system()
    node = SensorNode(system, seed=1, epoch=3)
    t0 = node.get_timer()
    node.sample(t0)
    node.actuate(t0)
    _drain(node)
    pkt = encode(_packet(node, 0, seq=4))
    node.receive_datagram(pkt, t0 + 40_000_000)
    got = _drain(node)
    assert got == [ControlReceived(t0 + 40_000_000, 0, 4, "buffered"),
                   RoundTrip(t0 + 40_000_000, 0, 40_000_000)]
    assert got[0].played
    # The same datagram again (a duplicate in the network): received, not played, refused.
    node.receive_datagram(pkt, t0 + 50_000_000)
    got = _drain(node)
    assert ControlReceived(t0 + 50_000_000, 0, 4, "stale") in got
    assert [e.reason for e in got if isinstance(e, Refused)] == ["control_stale"]
    # The packet plays from the next slot: its depth counts down from hN - 1.
    t = node.get_timer()
    node.sample(t)
    node.actuate(t)
    slot = next(e for e in _drain(node) if isinstance(e, SlotPlayed))
    assert slot.kp == 0 and slot.u == (7.0, 5.0)
    assert slot.buffer_depth == node.L - 1 - slot.entry
    # Once its whole plan is in the past it is expired, not a command.
    for _ in range(node.L + 1):
        t = node.get_timer()
        node.sample(t)
        node.actuate(t)
    _drain(node)
    node.receive_datagram(pkt, node.get_timer() - 1)
    outcomes = [e.outcome for e in _drain(node) if isinstance(e, ControlReceived)]
    assert outcomes == ["expired"]


def test_every_refusal_is_an_event_with_the_reason_refused_counts():
    """The events and the node's own counts (what the summaries print) agree, reason by
    reason, whatever the mix: garbage, forgeries, replays, another epoch, the future."""
    system = _system()
    node = SensorNode(system, seed=2, epoch=5, key=KEY)
    auth = ChannelAuth(KEY, "base")
    rng = np.random.default_rng(7)
    reasons: Counter[str] = Counter()
    sealed_ok = None
    seq = iter(range(10_000))  # the base station's sequence goes forward (replay window)
    for _ in range(120):
        t = node.get_timer()
        node.sample(t)
        node.actuate(t)
        r = rng.integers(0, 6)
        k = node.k_sampled
        if r == 0:
            node.receive_datagram(bytes(rng.integers(0, 256, 30, dtype=np.uint8)), t + 1)
        elif r == 1:  # an earlier boot's plan
            node.receive_datagram(auth.seal(encode(_packet(node, k, next(seq), epoch=4))), t + 1)
        elif r == 2:  # a sample not taken yet
            node.receive_datagram(auth.seal(encode(_packet(node, k + 3, next(seq)))), t + 1)
        elif r == 3:  # a fresh one, then its replay
            sealed_ok = auth.seal(encode(_packet(node, k, next(seq))))
            node.receive_datagram(sealed_ok, t + 1)
        elif r == 4 and sealed_ok is not None:
            node.receive_datagram(sealed_ok, t + 2)
        else:  # unsealed
            node.receive_datagram(encode(_packet(node, k, next(seq))), t + 1)
        for ev in _drain(node):
            if isinstance(ev, Refused):
                reasons[ev.reason] += 1
    counted = {r: n for r, n in node.refused().items() if n}
    assert reasons == Counter(counted)
    # The mix reached every kind of refusal it was meant to.
    assert {"control_old_epoch", "control_implausible", "replay"} <= set(reasons)
    assert len(set(reasons) - {"control_old_epoch", "control_implausible", "replay",
                               "control_stale", "control_expired", "control_outdated"}) >= 1


def test_safe_stop_and_resume_are_events_of_the_slot_they_happen_at():
    system = _system()
    node = SensorNode(system, seed=1, epoch=7)
    node.sample(0)
    node.receive_datagram(encode(_packet(node, 0, 0)), 0)
    stops = []
    for _ in range(4 * node.watchdog.rule.open_slots):
        t = node.get_timer()
        node.sample(t)
        node.actuate(t)
        evs = _drain(node)
        for i, ev in enumerate(evs):
            if isinstance(ev, SafeStop):
                stops.append(ev)
                # Told before the slot it took over, and that slot is held.
                slot = next(e for e in evs[i:] if isinstance(e, SlotPlayed))
                assert slot.slot == ev.slot and slot.safe_stop
    assert [(s.kind, s.reason) for s in stops] == [("stop", "open_loop")]
    assert stops[0].slot == node.watchdog.rule.open_slots
    assert stops[0].t_ns == node.slot_time(stops[0].slot)
    # A fresh plan for a sample taken since the stop hands the robot back.
    t = node.get_timer()
    node.sample(t)
    node.actuate(t)
    node.receive_datagram(encode(_packet(node, node.k_sampled, 1)), t + 1)
    for _ in range(2):
        t = node.get_timer()
        node.sample(t)
        node.actuate(t)
    resumed = [e for e in _drain(node) if isinstance(e, SafeStop)]
    assert [(s.kind, s.reason) for s in resumed] == [("resume", "fresh_packet")]
    assert [(e.slot, e.kind) for e in node.watchdog.events] == [
        (s.slot, s.kind) for s in stops + resumed
    ]


def test_a_reboot_starts_a_new_event_stream_and_refuses_the_old_plans():
    system = _system()
    old = SensorNode(system, seed=1, epoch=1)
    old.sample(0)
    old.actuate(0)
    plan = encode(_packet(old, 0, 9))
    new = SensorNode(system, seed=1, epoch=2)  # the robot rebooted: nothing carries over
    assert new.next_event() is None
    new.sample(0)
    new.actuate(0)
    _drain(new)
    new.receive_datagram(plan, 1000)
    evs = _drain(new)
    assert [type(e) for e in evs] == [Refused]
    assert evs[0].reason == "control_old_epoch" and "epoch 1 < 2" in evs[0].detail
