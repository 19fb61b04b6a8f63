"""Sensor-side periodic event trigger, eqs. (12)-(13), plus max_silent."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sensor_node.trigger import PeriodicOutputTrigger


def y(a, b=0.0):
    return np.array([a, b])


def test_sample_zero_is_always_sent():
    tr = PeriodicOutputTrigger(delta=100.0, sigma=100.0)
    assert tr.decide(0, y(0.0)) is True
    np.testing.assert_array_equal(tr.y_bar, [0.0, 0.0])


def test_the_first_sample_is_sent_whatever_its_index():
    tr = PeriodicOutputTrigger(delta=100.0, sigma=0.0)
    assert tr.decide(7, y(1.0)) is True


def test_strictly_greater_than_the_threshold():
    # Values exact in binary: ||y-bar - y||^2 = 0.25 = delta exactly -> not sent.
    tr = PeriodicOutputTrigger(delta=0.25, sigma=0.0)
    tr.decide(0, y(0.0))
    assert tr.decide(1, y(0.5)) is False
    assert tr.decide(2, y(0.0, 0.5)) is False
    assert tr.decide(3, y(0.5, 0.001)) is True  # just above


def test_sigma_term_is_relative_to_the_new_sample():
    tr = PeriodicOutputTrigger(delta=0.0, sigma=0.5)
    tr.decide(0, y(1.0))
    assert tr.decide(1, y(2.0)) is False  # 1 <= 0.5 * 4
    assert tr.decide(2, y(3.0)) is False  # 4 <= 0.5 * 9
    assert tr.decide(3, y(-1.0)) is True  # 4 > 0.5 * 1
    np.testing.assert_array_equal(tr.y_bar, [-1.0, 0.0])


def test_with_zero_constants_any_change_is_sent_and_no_change_is_not():
    tr = PeriodicOutputTrigger(delta=0.0, sigma=0.0)
    tr.decide(0, y(1.0))
    assert tr.decide(1, y(1.0)) is False
    assert tr.decide(2, y(1.0 + 1e-6)) is True


def test_y_bar_only_updates_when_sent():
    # Steps of 0.15 are each below sqrt(delta) = 0.5, but the drift from the last SENT value
    # crosses it: with y-bar updated on every sample nothing would ever be sent.
    tr = PeriodicOutputTrigger(delta=0.25, sigma=0.0)
    tr.decide(0, y(0.0))
    sent = [tr.decide(k, y(0.15 * k)) for k in range(1, 8)]
    assert sent == [False, False, False, True, False, False, False]
    np.testing.assert_allclose(tr.y_bar, [0.6, 0.0])
    assert tr.k_last == 4


@pytest.mark.parametrize("max_silent", [1, 3, 5])
def test_max_silent_forces_a_send_after_exactly_max_silent_periods(max_silent):
    tr = PeriodicOutputTrigger(delta=1.0, sigma=0.0, max_silent=max_silent)
    sent = [k for k in range(16) if tr.decide(k, y(0.2))]
    assert sent == list(range(0, 16, max_silent))


def test_max_silent_counts_from_the_last_send():
    tr = PeriodicOutputTrigger(delta=0.25, sigma=0.0, max_silent=3)
    assert tr.decide(0, y(0.0))
    assert not tr.decide(1, y(0.0))
    assert tr.decide(2, y(1.0))  # sent by (13)
    assert not tr.decide(3, y(1.0))
    assert not tr.decide(4, y(1.0))
    assert tr.decide(5, y(1.0))  # three periods after k = 2


def test_without_max_silent_a_constant_signal_is_never_resent():
    tr = PeriodicOutputTrigger(delta=0.01, sigma=0.0)
    assert [tr.decide(k, y(1.0)) for k in range(50)] == [True] + [False] * 49


def test_disabled_trigger_sends_every_sample():
    tr = PeriodicOutputTrigger(delta=10.0, sigma=10.0, enabled=False)
    assert all(tr.decide(k, y(1.0)) for k in range(10))


def test_force_sends_and_updates_y_bar():
    tr = PeriodicOutputTrigger(delta=10.0, sigma=0.0)
    tr.decide(0, y(0.0))
    assert tr.decide(1, y(1.0)) is False
    assert tr.decide(2, y(1.0), force=True) is True
    np.testing.assert_array_equal(tr.y_bar, [1.0, 0.0])
    assert tr.k_last == 2


def test_decide_does_not_alias_the_callers_array():
    tr = PeriodicOutputTrigger(delta=0.25, sigma=0.0)
    a = y(0.0)
    tr.decide(0, a)
    a[0] = 5.0
    np.testing.assert_array_equal(tr.y_bar, [0.0, 0.0])


@pytest.mark.parametrize("kw", [dict(delta=-0.1, sigma=0.0), dict(delta=0.0, sigma=-1.0),
                                dict(delta=math.nan, sigma=0.0), dict(delta=0.0, sigma=0.0,
                                                                      max_silent=0)])
def test_invalid_constants_raise(kw):
    with pytest.raises(ValueError):
        PeriodicOutputTrigger(**kw)
