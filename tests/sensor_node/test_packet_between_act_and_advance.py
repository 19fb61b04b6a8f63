"""A control packet that arrives between ``act()`` and ``advance()`` (the wall-clock shell
acts first, then reads the network) is for the next slot (sensor_node/node.py): the
watchdog's fresh-packet timer starts there, and a plan whose last entry is the slot just
acted is wholly in the past (expired), not a command."""

from __future__ import annotations

import numpy as np

from common.config import load_config, resolve_scenario
from common.system import build_system
from common.wire import ControlPacket, encode
from sensor_node.node import SensorNode
from tests.cores import Tap


def _system():
    return build_system(resolve_scenario(load_config(), "e"))


def _to(node: SensorNode, slot: int) -> None:
    """Run the node through the slots before ``slot`` (sample, act, advance), then act at
    ``slot`` without advancing."""
    while node.slot < slot:
        node.sample(node.get_timer())
        node.actuate(node.get_timer())
    node.sample(node.get_timer())
    node.act(node.get_timer())


def _pkt(system, k: int, seq: int) -> bytes:
    plan = np.full((system.h * system.N, 2), 1.0)
    return encode(ControlPacket.from_array("ugv1", seq, k, 0, plan, system.N))


def test_a_packet_read_after_the_act_starts_the_watchdog_at_the_next_slot():
    system = _system()
    node = Tap(SensorNode(system, 1))
    _to(node, 2)
    assert node.receive(_pkt(system, 1, 0), node.get_timer()) is not None
    assert node.watchdog.fresh_slot == 3
    node.advance()
    node.sample(node.get_timer())  # slot 3: between advance and act, for this slot
    assert node.receive(_pkt(system, 1, 1), node.get_timer()) is not None
    assert node.stats.control_stale == 1  # the same packet: stale, the timer unchanged
    assert node.watchdog.fresh_slot == 3
    assert node.receive(_pkt(system, 0, 2), node.get_timer()) is not None
    assert node.stats.control_stale == 2


def test_a_plan_ending_at_the_slot_just_acted_is_expired():
    system = _system()
    L = system.h * system.N
    node = Tap(SensorNode(system, 1))
    _to(node, L - 1)  # packet 0 covers slots 0 .. L - 1
    assert node.receive(_pkt(system, 0, 0), node.get_timer()) is not None
    assert node.stats.control_expired == 1 and node.buffer.newest_kp is None
    # One slot earlier it still had its last entry to play.
    node = Tap(SensorNode(system, 1))
    _to(node, L - 2)
    node.receive_datagram(_pkt(system, 0, 0), node.get_timer())
    assert node.stats.control_expired == 0
