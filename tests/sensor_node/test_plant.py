"""The true plant (sensor_node/plant.py) against closed forms of (44) and (22)-(25)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.models import disturbance_model, motor_model
from sensor_node.plant import UGVPlant

K, TAU, T = 0.1276, 0.1235, 0.1
R, L = 0.1, 0.2
AD = [[0.9993, 0.09994], [-0.0142, 0.9985]]
BD = [3.769e-5, 0.7535e-3]
CD = [0.0, 1.0e5]
W = 1.7567e-07  # gives an RMS of d of about 0.8 V


def make(pose0=(0.0, 0.0, 0.0), noise=0.0, disturbance=False, seed=0, substeps=20):
    rn, rd = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    return UGVPlant(motor_model(K, TAU, T), disturbance_model(AD, BD, CD, W, T), R, L, pose0,
                    rn, rd, noise_std=noise, disturbance=disturbance, substeps=substeps)


def _travel(u, t):
    """Distance of a wheel from rest under a constant u: r K u (t - tau (1 - e^(-t/tau)))."""
    return R * K * u * (t - TAU * (1.0 - math.exp(-t / TAU)))


def test_constant_input_converges_to_K_u_along_the_first_order_response():
    p = make()
    u = np.array([5.0, -3.0])
    for n in range(1, 41):
        p.step(u)
        np.testing.assert_allclose(p.w, K * u * (1 - math.exp(-n * T / TAU)), rtol=1e-10)
    np.testing.assert_allclose(p.w, K * u, rtol=1e-12)
    assert p.t == pytest.approx(4.0)
    assert p.slot == 40


@pytest.mark.parametrize("theta0", [0.0, math.pi / 3, -2.5])
def test_straight_motion_follows_the_integral_of_v(theta0):
    p = make(pose0=(1.0, 2.0, theta0))
    u = 6.0
    for n in range(1, 31):
        p.step(np.array([u, u]))
        s = _travel(u, n * T)
        # 20 trapezoid substeps per T: a few micrometres at most.
        assert p.x == pytest.approx(1.0 + s * math.cos(theta0), abs=5e-6)
        assert p.y == pytest.approx(2.0 + s * math.sin(theta0), abs=5e-6)
        assert p.theta == pytest.approx(theta0, abs=1e-12)
    assert _travel(u, 3.0) > 0.2  # it really moved


def test_equal_and_opposite_speeds_rotate_in_place():
    p = make(pose0=(0.3, -0.4, 0.2))
    u = 5.0
    for n in range(1, 31):
        p.step(np.array([u, -u]))
        assert p.x == pytest.approx(0.3, abs=1e-12)
        assert p.y == pytest.approx(-0.4, abs=1e-12)
        # omega = r (w_r - w_l) / l: theta = 2 travel / l.
        assert p.theta == pytest.approx(0.2 + 2 * _travel(u, n * T) / L, abs=5e-5)


def test_pose_integration_converges_to_the_closed_form():
    errs = []
    for sub in (5, 50):
        p = make(substeps=sub)
        for _ in range(20):
            p.step(np.array([6.0, 6.0]))
        errs.append(abs(p.x - _travel(6.0, 2.0)))
    assert errs[1] < errs[0] / 50  # second order in the substep
    assert errs[1] < 1e-6


def test_constant_curvature_arc_in_steady_state():
    """Once at steady state, different speeds drive a circle of radius (l/2)(wr+wl)/(wr-wl)."""
    p = make()
    u = np.array([8.0, 4.0])
    for _ in range(60):
        p.step(u)
    x0, y0, th0 = p.x, p.y, p.theta
    wr, wl = K * u
    v, om = R * (wr + wl) / 2, R * (wr - wl) / L
    for n in range(1, 21):
        p.step(u)
        th = th0 + om * n * T
        assert p.theta == pytest.approx(th, abs=1e-9)
        assert p.x == pytest.approx(x0 + v / om * (math.sin(th) - math.sin(th0)), abs=1e-9)
        assert p.y == pytest.approx(y0 - v / om * (math.cos(th) - math.cos(th0)), abs=1e-9)


def test_measurement_noise_std():
    p = make(noise=0.05, seed=4)
    for _ in range(30):
        p.step(np.array([6.0, 3.0]))
    ys = np.array([p.measure() for _ in range(4000)])
    assert np.std(ys[:, 0] - p.w[0], ddof=1) == pytest.approx(0.05, rel=0.1)
    assert np.std(ys[:, 1] - p.w[1], ddof=1) == pytest.approx(0.05, rel=0.1)
    np.testing.assert_allclose(ys.mean(axis=0), p.w, atol=0.005)
    # Independent per wheel.
    assert abs(np.corrcoef(ys.T)[0, 1]) < 0.1


def test_no_noise_measures_the_true_speed():
    p = make()
    p.step(np.array([6.0, 3.0]))
    np.testing.assert_array_equal(p.measure(), p.w)


def test_disturbance_off_is_zero():
    p = make(disturbance=False, seed=3)
    for _ in range(50):
        p.step(np.array([1.0, 1.0]))
        assert p.d == 0.0
    np.testing.assert_allclose(p.w, K * 1.0 * (1 - math.exp(-5.0 / TAU)), rtol=1e-10)


def test_disturbance_enters_both_wheels_like_the_input():
    p = make(disturbance=True, seed=5)
    Ap, Bp = math.exp(-T / TAU), K * (1 - math.exp(-T / TAU))
    w = np.zeros(2)
    ds = []
    u = np.array([2.0, -1.0])
    for _ in range(200):
        d = p.d
        ds.append(d)
        p.step(u)
        w = Ap * w + Bp * (u + d)  # eq. (5) with x_p = w
        np.testing.assert_allclose(p.w, w, rtol=1e-9, atol=1e-12)
    assert np.std(ds) > 0.01  # a real disturbance was applied


def test_same_seed_same_trajectory_other_seed_differs():
    def run(seed):
        p = make(noise=0.01, disturbance=True, seed=seed)
        ys = []
        for k in range(100):
            ys.append(p.measure())
            p.step(np.array([6.0 + math.sin(k / 5), 5.0]))
        return np.array(ys), (p.x, p.y, p.theta), p.d

    a, b, c = run(9), run(9), run(10)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1] and a[2] == b[2]
    assert not np.array_equal(a[0], c[0])
    assert a[1] != c[1]


def test_sample_reports_the_truth():
    p = make(pose0=(1.0, 2.0, 0.5))
    p.step(np.array([3.0, 3.0]))
    s = p.sample()
    assert s.t == pytest.approx(T)
    np.testing.assert_array_equal(s.w, p.w)
    assert s.pose == (p.x, p.y, p.theta)
    assert s.d == 0.0


def test_substeps_must_be_positive():
    with pytest.raises(ValueError):
        make(substeps=0)


def _reference_step(w0, u, pose, substeps=20):
    """One T by the definition: the exact speeds at the substep ends, their trapezoid mean,
    the exact arc per substep and its small-angle limit below 1e-9 rad (plain floats)."""
    a, b = motor_model(K, TAU, T).substep(T / substeps)
    h = T / substeps
    x, y, th = pose
    ss = [b / (1.0 - a) * ui for ui in u]
    ws = [[a**j * w + (1 - a**j) * s for w, s in zip(w0, ss, strict=True)]
          for j in range(substeps + 1)]
    for j in range(substeps):
        wr, wl = ((p + q) / 2 for p, q in zip(ws[j], ws[j + 1], strict=True))
        v, om = R * (wr + wl) / 2, R * (wr - wl) / L
        dth = om * h
        if abs(dth) < 1e-9:
            x += v * h * math.cos(th + dth / 2)
            y += v * h * math.sin(th + dth / 2)
        else:
            x += v * h * (math.sin(th + dth) - math.sin(th)) / dth
            y -= v * h * (math.cos(th + dth) - math.cos(th)) / dth
        th += dth
    return x, y, th


@pytest.mark.parametrize("om0, zero_at", [(1.0, 5), (-2.0, 12), (0.5, None), (0.0, None)])
def test_a_turn_that_reverses_inside_T_is_the_definition(om0, zero_at):
    # The turn rate goes from om0 to the steady one along the first-order response; with
    # zero_at it crosses zero exactly in that substep (the small-angle limit there), else it
    # keeps its sign or starts from a straight line.
    a, _ = motor_model(K, TAU, T).substep(T / 20)
    c = (a**zero_at + a ** (zero_at + 1)) / 2 if zero_at is not None else 0.5
    om_ss = -c / (1 - c) * om0 if zero_at is not None else 3.0 * om0 + 0.4
    w0 = (10.0 + om0 * L / R / 2, 10.0 - om0 * L / R / 2)
    w_ss = (10.0 + om_ss * L / R / 2, 10.0 - om_ss * L / R / 2)
    u = (w_ss[0] / K, w_ss[1] / K)
    p = make(pose0=(0.5, -0.2, 0.7))
    p.w = np.array(w0)
    p.step(np.array(u))
    want = _reference_step(w0, u, (0.5, -0.2, 0.7))
    assert (p.x, p.y, p.theta) == pytest.approx(want, rel=0.0, abs=1e-12)
    assert p.x != 0.5  # it moved
