"""The example plug-ins on their own: the send-on-delta rule and the steady-state gain."""

from __future__ import annotations

import numpy as np
import pytest
from wsn_ugv_plugins_example import SendOnDelta, SteadyStateKF

from common import plugins
from common.config import load_config, resolve_scenario
from common.system import build_system


def test_send_on_delta_sends_the_first_sample_then_only_past_delta():
    t = SendOnDelta(delta=0.1)
    assert t.decide(0, np.array([1.0, 1.0]))
    assert not t.decide(1, np.array([1.09, 0.91]))  # each wheel within delta
    assert t.decide(2, np.array([1.0, 1.11]))  # one wheel past it is enough
    assert not t.decide(3, np.array([1.0, 1.11]))


def test_send_on_delta_measures_from_the_last_value_sent_not_the_last_seen():
    """A slow drift, below delta per period, is sent once it adds up to delta."""
    t = SendOnDelta(delta=0.1)
    sent = [t.decide(k, np.array([0.04 * k, 0.0])) for k in range(8)]
    assert sent == [True, False, False, True, False, False, True, False]


def test_send_on_delta_force_and_max_silent():
    t = SendOnDelta(delta=1.0, max_silent=3)
    y = np.zeros(2)
    assert t.decide(0, y)
    assert [t.decide(k, y) for k in (1, 2, 3)] == [False, False, True]
    assert t.decide(4, y, force=True)
    never = SendOnDelta(delta=1.0)  # max_silent = 0: pure send-on-delta
    never.decide(0, y)
    assert not any(never.decide(k, y) for k in range(1, 50))


def test_send_on_delta_meets_the_sensor_trigger_contract():
    assert isinstance(SendOnDelta(0.1), plugins.SensorTrigger)
    with pytest.raises(ValueError, match="delta"):
        SendOnDelta(-0.1)


@pytest.fixture(scope="module")
def system():
    return build_system(resolve_scenario(load_config(), "e"))


def test_steady_kf_gain_solves_the_riccati_equation(system):
    kf = SteadyStateKF.from_config(system, dict(SteadyStateKF.PARAMS))
    A_N = np.linalg.matrix_power(system.model.A, system.N)
    C = system.model.C
    M = kf.prior
    V = max(system.cfg["noise"]["std"], 1e-4) ** 2 * np.eye(2)
    # M = A_N (M - M C' (C M C' + V)^-1 C M) A_N' + Q_N: the a-posteriori covariance
    # propagated one sensing period gives the prior back.
    P = M - M @ C.T @ np.linalg.inv(C @ M @ C.T + V) @ C @ M
    Q_N = M - A_N @ P @ A_N.T
    assert np.allclose(Q_N, Q_N.T) and np.min(np.linalg.eigvalsh(Q_N)) > -1e-12
    assert np.all(np.abs(np.linalg.eigvals(A_N - A_N @ kf.K @ C)) < 1)  # a stable filter


def test_steady_kf_equals_the_tvdrkf_at_the_nominal_interval_only(system):
    """With every sample delivered (N-bar = N) the TVDRKF's K(N) is the stationary gain,
    so the two agree; after a gap the TVDRKF uses K(N-bar), this filter the same K."""
    fc = system.cfg["filter"]
    params = {"W_scale": fc["W_scale"], "q_motor": fc["q_motor"], "periods": 1}
    kf = SteadyStateKF.from_config(system, params)
    tv = plugins.build("estimator", system)
    N = system.N
    assert np.allclose(kf.gain(N), tv.gain(N), rtol=1e-6, atol=1e-9)
    assert np.array_equal(kf.gain(3 * N), kf.gain(N))
    assert not np.allclose(tv.gain(3 * N), kf.gain(3 * N), rtol=1e-3)


def test_steady_kf_predicts_and_estimates_like_the_model(system):
    kf = SteadyStateKF.from_config(system, dict(SteadyStateKF.PARAMS))
    assert isinstance(kf, plugins.Estimator)
    m = system.model
    x = np.array([0.3, -0.2, 0.01, 0.002])[: m.n]
    u = np.ones((5, 2))
    xs = kf.predict(x, u)
    assert xs.shape == (6, m.n)
    assert np.allclose(xs[1], m.A @ x + m.B @ u[0])
    # A measurement equal to the prediction leaves the state as it is.
    assert np.allclose(kf.correct(xs[-1], kf.output(xs[-1]), 10), xs[-1])
    tv = plugins.build("estimator", system)
    assert np.array_equal(kf.disturbance(xs), tv.disturbance(xs))
    # The watchdog's scale 0 removes the disturbance's effect on the motors.
    zero = kf.predict(x, u, np.zeros(5))
    A0 = m.A.copy()
    A0[:2, 2:] = 0
    assert np.allclose(zero[1], A0 @ x + m.B @ u[0])


def test_steady_kf_from_config_refuses_a_zero_interval(system):
    with pytest.raises(ValueError, match="periods"):
        SteadyStateKF.from_config(system, {"W_scale": 4.0, "q_motor": 0.0, "periods": 0})



def test_lognormal_link_has_its_median_and_never_exceeds_its_cap():
    from wsn_ugv_plugins_example import LogNormalLink

    m = LogNormalLink(median=0.03, sigma=0.5, cap=0.095, loss=0.2)
    assert isinstance(m, plugins.LinkModel)
    u = np.random.default_rng(1).random(200_000)
    d = m.ppf(u)
    assert d.max() <= 0.095 and d.min() > 0
    # Truncation moves the median a little below the law's: F^-1(0.5 F(cap)).
    assert abs(np.median(d) - 0.03) < 0.002
    assert abs(m.drops(u).mean() - 0.2) < 0.005
    uncapped = LogNormalLink(median=0.03, sigma=0.5, cap=0.0, loss=0.0)
    assert uncapped.ppf(np.array([0.5]))[0] == pytest.approx(0.03)
    assert not uncapped.drops(u).any()
