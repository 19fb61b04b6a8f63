"""The sensor node's two orders of work at an instant give the same bytes on the wire.

The virtual runner samples before it acts (so a zero-delay answer can arrive in
between); the wall-clock shell acts first (the time-critical part) and samples after.
Both must report the same measurement, or the two modes would drift apart.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.system import build_system
from sensor_node.node import SensorNode
from tests.cores import Tap


def test_act_first_and_sample_first_send_the_same_bytes():
    system = build_system(resolve_scenario(load_config(), "e"))
    N, T = system.N, system.T_ns
    a, b = Tap(SensorNode(system, 3)), Tap(SensorNode(system, 3))
    base = Tap(BaseStation(system))
    rng = np.random.default_rng(0)
    due: dict[int, list[bytes]] = defaultdict(list)  # slot -> packets delivered before it
    switched_on_sampling_slot = 0
    for slot in range(160):
        t = slot * T
        for pkt in due.pop(slot, []):
            a.receive_datagram(pkt, t - 1)
            b.receive_datagram(pkt, t - 1)
        da = a.sample(t)
        a.actuate(t)
        b.act(t)
        db = b.sample(t)
        b.advance()
        assert da == db, f"slot {slot}"
        if a.buffer.log and a.buffer.log[-1][1] == slot and slot % N == 0:
            switched_on_sampling_slot += 1
        if da is not None:
            for pkt in base.answer(da, t + 1):
                # Packets land before the next slot or the one after (a sampling slot).
                due[slot + int(rng.integers(1, 3))].append(pkt)
    # The case that matters happened: a packet started playing at a sampling instant.
    assert switched_on_sampling_slot > 5
    assert [s.u for s in a.slots] == [s.u for s in b.slots]


def test_act_and_advance_must_alternate():
    system = build_system(resolve_scenario(load_config(), "e"))
    node = Tap(SensorNode(system, 1))
    with pytest.raises(RuntimeError):
        node.advance()
    node.act(0)
    with pytest.raises(RuntimeError):
        node.act(0)


def test_forged_control_packets_cannot_lock_out_the_real_ones():
    from common.wire import ControlPacket, encode

    system = build_system(resolve_scenario(load_config(), "e"))
    node = Tap(SensorNode(system, 1))
    hN = system.h * system.N
    node.sample(0)
    node.actuate(0)
    ahead = ControlPacket.from_array("ugv1", 0, 10**9, 0, np.ones((hN, 2)), system.N)
    short = ControlPacket.from_array("ugv1", 1, 0, 0, np.ones((2, 2)), 1)
    for pkt in (ahead, short):
        assert node.receive(encode(pkt), 1) is None
    assert node.stats.control_implausible == 2
    real = ControlPacket.from_array("ugv1", 2, 0, 0, np.full((hN, 2), 3.0), system.N)
    assert node.receive(encode(real), 2) is not None
    assert list(node.play(system.T_ns).u) == [3.0, 3.0]


def test_a_plan_with_a_voltage_beyond_the_supply_is_refused_whole():
    """A bit flip in an unauthenticated packet (--insecure) can make a float field a huge
    number; the station never sends beyond u_max, so such a packet plays none of its
    actions (clipping it would play full voltage), and one at exactly u_max plays."""
    from common.wire import ControlPacket, encode

    system = build_system(resolve_scenario(load_config(), "e"))
    u_max = system.cfg["plant"]["u_max"]
    node = Tap(SensorNode(system, 1))
    hN = system.h * system.N
    node.sample(0)
    node.actuate(0)
    bad = np.full((hN, 2), 2.0)
    bad[5, 1] = 4.6e18
    pkt = ControlPacket.from_array("ugv1", 1, 0, 0, bad, system.N)
    assert node.receive(encode(pkt), 1) is None
    assert node.stats.control_implausible == 1
    assert node.buffer.actions is None
    edge = np.full((hN, 2), -u_max)
    pkt = ControlPacket.from_array("ugv1", 2, 0, 0, edge, system.N)
    assert node.receive(encode(pkt), 2) is not None
    assert list(node.play(system.T_ns).u) == [-u_max, -u_max]


@pytest.mark.parametrize(
    "refresh_age, sent", [(8, [0, 3, 6, 8, 9, 10, 11, 12]), (0, [0, 3, 6, 9, 12])]
)
def test_the_sensor_sends_every_period_while_its_packet_is_old(refresh_age, sent):
    """At rest (no noise, no disturbance) the trigger (13) never fires: the sensor sends
    every max_silent = 3 periods, and every period once its newest packet (answering
    sample 0) is refresh_age periods old, so that a lost answer is retried at once."""
    import dataclasses

    from common.wire import ControlPacket, encode

    cfg = load_config()
    cfg["trigger"]["refresh_age"] = refresh_age
    sc = dataclasses.replace(resolve_scenario(cfg, "e"), noise=False, disturbance=False)
    system = build_system(sc)
    node = Tap(SensorNode(system, 1))
    hN, T = system.h * system.N, system.T_ns
    ks = []
    for slot in range(0, 2 * 12 + 1):
        if node.sample(slot * T) is not None:
            ks.append(slot // system.N)
        if slot == 0:
            pkt = ControlPacket.from_array("ugv1", 0, 0, 0, np.zeros((hN, 2)), system.N)
            node.receive_datagram(encode(pkt), 1)
        node.actuate(slot * T)
    assert ks == sent
