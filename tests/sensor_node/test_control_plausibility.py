"""The sensor node's plausibility checks on a received control packet (sensor_node/node.py):
the base station clips every plan to the motor supply, so a voltage beyond u_max (by any
margin, not only a huge one) is a corrupted packet and none of it plays; a packet for
another boot, a sample not taken yet, another N or another length is refused too, and
counted once under ``control_implausible``."""

from __future__ import annotations

import numpy as np
import pytest

from common.config import load_config, resolve_scenario
from common.system import build_system
from common.wire import ControlPacket, encode
from sensor_node.node import SensorNode
from tests.cores import Tap


@pytest.fixture(scope="module")
def system():
    return build_system(resolve_scenario(load_config(), "e"))


def _node(system) -> SensorNode:
    node = Tap(SensorNode(system, 1, epoch=3))
    node.sample(0)
    node.actuate(0)
    return node


def _plan(system, v: float) -> np.ndarray:
    return np.full((system.h * system.N, 2), v)


@pytest.mark.parametrize("factor", [1.0 + 1e-6, 1.01, 1.5, 1.99, 2.5])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_plan_beyond_u_max_by_any_margin_plays_none_of_it(system, factor, sign):
    u_max = system.cfg["plant"]["u_max"]
    node = _node(system)
    plan = _plan(system, 1.0)
    plan[3, 0] = sign * factor * u_max  # one action only
    pkt = ControlPacket.from_array("ugv1", 0, 0, 0, plan, system.N, sensor_epoch=3)
    assert node.receive(encode(pkt), 1) is None
    assert node.stats.control_implausible == 1 and node.refused()["control_implausible"] == 1
    assert node.buffer.actions is None and node.buffer.newest_kp is None
    assert node.stats.round_trips == 0


@pytest.mark.parametrize("factor", [1.0, 0.999, 0.0])
def test_a_plan_within_u_max_plays(system, factor):
    u_max = system.cfg["plant"]["u_max"]
    node = _node(system)
    plan = _plan(system, factor * u_max)
    pkt = ControlPacket.from_array("ugv1", 0, 0, 0, plan, system.N, sensor_epoch=3)
    assert node.receive(encode(pkt), 1) is not None
    assert node.stats.control_implausible == 0
    assert list(node.play(system.T_ns).u) == [factor * u_max] * 2


def test_packets_of_another_shape_boot_or_sample_are_implausible(system):
    node = _node(system)
    hN = system.h * system.N
    bad = [
        ControlPacket.from_array("ugv1", 0, 0, 0, _plan(system, 1.0), system.N,
                                 sensor_epoch=4),  # a boot that has not happened
        ControlPacket.from_array("ugv1", 1, 1, 0, _plan(system, 1.0), system.N,
                                 sensor_epoch=3),  # sample 1 is not taken yet
        ControlPacket.from_array("ugv1", 2, 0, 0, _plan(system, 1.0), 2 * system.N,
                                 sensor_epoch=3),  # another N
        ControlPacket.from_array("ugv1", 3, 0, 0, np.ones((hN - system.N, 2)), system.N,
                                 sensor_epoch=3),  # one period short
    ]
    for i, pkt in enumerate(bad, 1):
        assert node.receive(encode(pkt), i) is None
        assert node.stats.control_implausible == i
    old = ControlPacket.from_array("ugv1", 9, 0, 0, _plan(system, 1.0), system.N,
                                   sensor_epoch=2)
    assert node.receive(encode(old), 9) is None
    assert node.stats.control_old_epoch == 1 and node.stats.control_implausible == 4
    assert node.stats.control_received == 5 and node.buffer.newest_kp is None
