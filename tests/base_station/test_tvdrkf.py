"""TVDRKF, section 3.3, eqs. (16)-(21).

The gains are checked against scipy's Riccati solver on the lifted system, and the
filter against a simulated plant (sensor_node/plant.py) with a disturbance.
"""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np
import pytest
import scipy.linalg

from base_station.tvdrkf import TVDRKF
from common.config import load_config, resolve_scenario
from common.system import build_system, measurement_cov
from sensor_node.plant import UGVPlant


@pytest.fixture(scope="module")
def system():
    return build_system(resolve_scenario(load_config(), "d"))


@pytest.fixture(scope="module")
def model(system):
    return system.model


def _lifted_noise_cov(model, Nbar, W, q_motor):
    """sum_j A^j Q A^jt, Q = W Bw Bw^t + q_motor on the motor states (independent of the code)."""
    Q = W * model.Bw @ model.Bw.T
    Q[0, 0] += q_motor
    Q[1, 1] += q_motor
    We = np.zeros_like(Q)
    Aj = np.eye(model.n)
    for _ in range(Nbar):
        We += Aj @ Q @ Aj.T
        Aj = model.A @ Aj
    return We


@pytest.mark.parametrize("W_scale, q_motor", [(1.0, 0.0), (4.0, 1e-5)])
@pytest.mark.parametrize("Nbar", [2, 6])
def test_gain_is_the_stationary_kalman_gain_of_the_lifted_system(system, model, W_scale,
                                                                    q_motor, Nbar):
    V = measurement_cov(system)
    W = model.W * W_scale
    kf = TVDRKF(model, V, W=W, q_motor=q_motor)
    A_N = np.linalg.matrix_power(model.A, Nbar)
    We = _lifted_noise_cov(model, Nbar, W, q_motor)
    C = model.C
    P = scipy.linalg.solve_discrete_are(A_N.T, C.T, We, V)
    K_ref = P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
    np.testing.assert_allclose(kf.gain(Nbar), K_ref, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(kf.prior_cov(Nbar), P, rtol=1e-6, atol=1e-12)


def test_gain_is_a_fixed_point_of_the_recursion_18(system, model):
    V = measurement_cov(system)
    kf = TVDRKF(model, V)
    Nbar = system.N
    A_N = np.linalg.matrix_power(model.A, Nbar)
    We = _lifted_noise_cov(model, Nbar, model.W, 0.0)
    C = model.C
    M = np.eye(model.n)
    for _ in range(3000):
        S = C @ M @ C.T + V
        M = A_N @ M @ A_N.T + We - A_N @ M @ C.T @ np.linalg.solve(S, C @ M @ A_N.T)
    K_iter = M @ C.T @ np.linalg.inv(C @ M @ C.T + V)
    np.testing.assert_allclose(kf.gain(Nbar), K_iter, rtol=1e-5, atol=1e-8)


def test_gains_are_cached_per_nbar(system, model):
    kf = TVDRKF(model, measurement_cov(system))
    assert kf.gain(4) is kf.gain(4)
    assert kf.gain(4) is not kf.gain(6)
    shared: dict = {}
    a = TVDRKF(model, measurement_cov(system), cache=shared)
    b = TVDRKF(model, measurement_cov(system), cache=shared)
    assert a.gain(8) is b.gain(8)
    # A different design W must not reuse the cached gains.
    c = TVDRKF(model, measurement_cov(system), W=4 * model.W, cache=shared)
    assert not np.allclose(c.gain(8), a.gain(8))


def test_gain_changes_with_nbar_and_trusts_the_measurement_more_for_long_gaps(system, model):
    fc = system.cfg["filter"]
    kf = TVDRKF(model, measurement_cov(system), W=model.W * fc["W_scale"], q_motor=fc["q_motor"])
    nbars = [1, 2, 4, 8, 20, 40]
    gains = [kf.gain(nb) for nb in nbars]
    for a, b in pairwise(gains):
        assert not np.allclose(a, b)
    # The disturbance part of K grows with N-bar: the prior of d is more uncertain after a
    # long gap, so a measurement moves d-hat further.
    dist_norm = [np.linalg.norm(g[2:, :]) for g in gains]
    assert all(b > a for a, b in pairwise(dist_norm))
    d_gain = [float(np.sum(model.Cbar @ g)) for g in gains]
    assert d_gain[-1] > d_gain[1] > d_gain[0] > 0
    # Also the motor states lean more on the measurement.
    assert gains[-1][0, 0] > gains[0][0, 0]


def test_invalid_arguments_raise(system, model):
    with pytest.raises(ValueError):
        TVDRKF(model, np.eye(3))
    kf = TVDRKF(model, measurement_cov(system))
    with pytest.raises(ValueError):
        kf.gain(0)


def test_predict_is_the_recursion_20(system, model):
    kf = TVDRKF(model, measurement_cov(system))
    rng = np.random.default_rng(5)
    x0 = rng.normal(size=model.n)
    u = rng.normal(0.0, 4.0, size=(7, 2))
    xs = kf.predict(x0, u)
    assert xs.shape == (8, model.n)
    x = x0.copy()
    np.testing.assert_array_equal(xs[0], x0)
    for i in range(7):
        x = model.A @ x + model.B @ u[i]
        np.testing.assert_allclose(xs[i + 1], x, rtol=1e-12, atol=1e-14)


def test_correct_is_17(system, model):
    kf = TVDRKF(model, measurement_cov(system))
    x = np.array([0.5, 0.4, 0.1, -0.2])
    y = np.array([0.6, 0.3])
    K = kf.gain(4)
    np.testing.assert_allclose(kf.correct(x, y, 4), x + K @ (y - x[:2]), rtol=1e-12)


def test_output_is_C_and_disturbance_is_C_bar(system, model):
    kf = TVDRKF(model, measurement_cov(system))
    # The scaled disturbance state is |C_d| times the published one, so with C_d = [0, 1e5]
    # the published d = 1e5 x_d2 is the scaled state's last entry.
    x = np.array([5.0, 7.0, 0.3, -0.2])
    np.testing.assert_allclose(kf.output(x), [5.0, 7.0])
    assert kf.disturbance(x)[0] == pytest.approx(-0.2, rel=1e-12)
    xs = np.array([x, 2 * x, 3 * x])
    np.testing.assert_allclose(kf.disturbance(xs), [[-0.2, -0.4, -0.6]], rtol=1e-12)


def test_mask_only_changes_the_motor_states(system, model):
    kf = TVDRKF(model, measurement_cov(system))
    x = np.array([0.5, 0.4, 0.1, -0.2])
    y = np.array([0.9, 0.1])
    full = kf.correct(x, y, 6)
    masked = kf.correct(x, y, 6, mask=np.array([1.0, 1.0, 0.0, 0.0]))
    assert not np.allclose(full[2:], x[2:])  # unmasked, the disturbance would move
    np.testing.assert_array_equal(masked[2:], x[2:])
    np.testing.assert_allclose(masked[:2], full[:2], rtol=1e-12)


@pytest.mark.parametrize("seed", [1, 2])
def test_filter_tracks_the_disturbance_of_a_simulated_plant(system, model, seed):
    cfg = system.cfg
    rng_n, rng_d = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    plant = UGVPlant(system.motor, system.disturbance, cfg["robot"]["wheel_radius"],
                     cfg["robot"]["axle_length"], (0.0, 0.0, 0.0), rng_n, rng_d,
                     noise_std=cfg["noise"]["std"], disturbance=True)
    fc = cfg["filter"]
    kf = TVDRKF(model, measurement_cov(system), W=model.W * fc["W_scale"], q_motor=fc["q_motor"])
    N = system.N
    periods = 150  # 30 s
    x = np.zeros(model.n)
    x[:2] = plant.measure()
    err, ref = [], []
    for k in range(1, periods + 1):
        # Known, varying inputs (as the actuator would apply them), held over T.
        u = np.array([[6.0 + 2.0 * math.sin(0.3 * (k * N + i)), 5.0 - 1.0 * math.cos(0.2 * k)]
                      for i in range(N)])
        for i in range(N):
            plant.step(u[i])
        x = kf.correct(kf.predict(x, u)[-1], plant.measure(), N)
        if k * N * system.T >= 2.0:
            err.append(kf.disturbance(x)[0] - plant.d)
            ref.append(plant.d)
    ratio = math.sqrt(np.mean(np.square(err))) / math.sqrt(np.mean(np.square(ref)))
    assert ratio < 0.3, ratio
