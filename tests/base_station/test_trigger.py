"""Controller-side event trigger, eqs. (14)-(15), plus max_age."""

from __future__ import annotations

import math

import numpy as np
import pytest

from base_station.trigger import ControlSignalTrigger


def u(a, b=0.0):
    return np.array([a, b])


def test_the_first_packet_is_always_sent():
    tr = ControlSignalTrigger(delta=100.0, sigma=100.0)
    assert tr.decide(u(0.0), actuator_age=0) is True
    np.testing.assert_array_equal(tr.u_bar, [0.0, 0.0])


def test_strictly_greater_than_the_threshold():
    tr = ControlSignalTrigger(delta=0.5, sigma=0.0)
    tr.decide(u(1.0), 0)
    assert tr.decide(u(1.5, 0.5), 1) is False  # 0.25 + 0.25 = 0.5, not > 0.5
    assert tr.decide(u(1.0, -0.5), 1) is False  # 0.25 <= 0.5
    assert tr.decide(u(1.75), 1) is True  # 0.5625 > 0.5


def test_sigma_term():
    tr = ControlSignalTrigger(delta=0.0, sigma=0.25)
    tr.decide(u(4.0), 0)
    assert tr.decide(u(6.0), 1) is False  # 4 <= 0.25 * 36
    assert tr.decide(u(2.0), 1) is True  # 4 > 0.25 * 4
    np.testing.assert_array_equal(tr.u_bar, [2.0, 0.0])


def test_u_bar_only_updates_when_sent():
    tr = ControlSignalTrigger(delta=1.0, sigma=0.0)
    tr.decide(u(0.0), 0)
    sent = [tr.decide(u(0.4 * i), 1) for i in range(1, 6)]
    # |0.4 i - 0|^2 > 1 first at i = 3 (1.44); then from 1.2: 0.16, 0.64 -> not sent.
    assert sent == [False, False, True, False, False]
    np.testing.assert_allclose(tr.u_bar, [1.2, 0.0])


def test_max_age_forces_a_send():
    tr = ControlSignalTrigger(delta=10.0, sigma=0.0, max_age=3)
    tr.decide(u(1.0), 0)
    assert tr.decide(u(1.0), 1) is False
    assert tr.decide(u(1.0), 2) is False
    assert tr.decide(u(1.0), 3) is True
    assert tr.decide(u(1.0), 7) is True


def test_without_max_age_an_old_packet_is_not_refreshed():
    tr = ControlSignalTrigger(delta=10.0, sigma=0.0)
    tr.decide(u(1.0), 0)
    assert tr.decide(u(1.0), 1000) is False


def test_no_packet_at_the_actuator_sends():
    tr = ControlSignalTrigger(delta=10.0, sigma=0.0, max_age=3)
    tr.decide(u(1.0), 0)
    assert tr.decide(u(1.0), None) is True


def test_disabled_trigger_always_sends():
    tr = ControlSignalTrigger(delta=10.0, sigma=10.0, enabled=False)
    assert all(tr.decide(u(1.0), 0) for _ in range(10))


@pytest.mark.parametrize("kw", [dict(delta=-0.5, sigma=0.0), dict(delta=0.5, sigma=-0.1),
                                dict(delta=math.nan, sigma=0.0),
                                dict(delta=0.5, sigma=0.0, max_age=0)])
def test_invalid_constants_raise(kw):
    with pytest.raises(ValueError):
        ControlSignalTrigger(**kw)
