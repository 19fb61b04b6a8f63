"""Plant, disturbance, augmented and lifted models (section 3.1, eqs. 5-11, 19).

Every expected value is computed here independently of common/models.py: closed
forms of the first-order ZOH discretization, scipy's Lyapunov solver, step-by-step
simulation and Monte Carlo.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from common.config import load_defaults
from common.models import (
    augmented_model,
    disturbance_model,
    lifted,
    motor_model,
    paper_lifted_We,
)
from common.system import disturbance_W_for_rms

# Section 5.1: eq. (44) and the disturbance matrices (50)-(51), typed in from the paper.
K, TAU, T = 0.1276, 0.1235, 0.1
AD = [[0.9993, 0.09994], [-0.0142, 0.9985]]
BD = [3.769e-5, 0.7535e-3]
CD = [0.0, 1.0e5]


@pytest.fixture(scope="module")
def motor():
    return motor_model(K, TAU, T)


@pytest.fixture(scope="module")
def dist():
    return disturbance_model(AD, BD, CD, 1.0, T)


@pytest.fixture(scope="module")
def model(motor, dist):
    return augmented_model(motor, dist)


# -- motor (44), (5)-(6) ---------------------------------------------------------------
@pytest.mark.parametrize("k, tau, t", [(K, TAU, T), (2.0, 0.5, 0.05), (-1.5, 0.01, 0.3)])
def test_zoh_discretization_matches_first_order_closed_form(k, tau, t):
    m = motor_model(k, tau, t)
    a = math.exp(-t / tau)
    assert m.Ap == pytest.approx(a, rel=1e-12)
    assert m.Bp == pytest.approx(k * (1.0 - a), rel=1e-10)
    assert m.Cp == pytest.approx(1.0, rel=1e-12)


def test_models_match_python_control_bit_for_bit(motor, dist):
    """The floor discretizes without python-control, with the same arithmetic as its
    c2d (ZOH) and similarity_transform, so the results agree exactly (Table 1 depends
    on it to the last digit)."""
    import control as ct

    ss = ct.similarity_transform(
        ct.tf2ss(ct.tf([K], [TAU, 1.0])), np.atleast_2d(ct.tf2ss(ct.tf([K], [TAU, 1.0])).C[0, 0])
    )
    d = ct.c2d(ss, T, method="zoh")
    assert (motor.Ap, motor.Bp, motor.Cp) == (d.A[0, 0], d.B[0, 0], d.C[0, 0])
    for n in (3, 20):
        s = ct.c2d(ss, T / n, method="zoh")
        assert motor.substep(T / n) == (s.A[0, 0], s.B[0, 0])
    pub = ct.ss(np.array(AD), np.array(BD).reshape(-1, 1), np.array(CD).reshape(1, -1), 0, T)
    scaled = ct.similarity_transform(pub, np.linalg.norm(CD) * np.eye(2))
    assert (dist.Ad == scaled.A).all() and (dist.Bd == scaled.B).all()
    assert (dist.Cd == scaled.C).all()
    assert (dist.stationary_cov() == ct.dlyap(dist.Ad, dist.W * dist.Bd @ dist.Bd.T)).all()


def test_gp_z_has_the_zoh_pole_and_the_dc_gain_of_44(motor):
    import control as ct

    from base_station.dual_rate import motor_tf

    Gz = ct.sample_system(motor_tf(motor), T, method="zoh")
    poles = np.atleast_1d(ct.poles(Gz))
    assert poles.shape == (1,)
    assert poles[0].real == pytest.approx(math.exp(-T / TAU), rel=1e-12)
    assert abs(poles[0].imag) < 1e-12
    # The DC gain of a ZOH discretization equals that of G_p(s): K.
    assert float(np.real(ct.dcgain(Gz))) == pytest.approx(K, rel=1e-10)
    assert Gz.dt == pytest.approx(T)


def test_substeps_compose_to_one_period(motor):
    for n in (1, 2, 7, 20):
        a, b = motor.substep(T / n)
        assert a == pytest.approx(math.exp(-T / (n * TAU)), rel=1e-12)
        # n substeps with the input held: x_n = a^n x_0 + b (1 + a + ... + a^(n-1)) u.
        x, u = 0.37, 4.2
        for _ in range(n):
            x = a * x + b * u
        assert x == pytest.approx(motor.Ap * 0.37 + motor.Bp * u, rel=1e-11)


@pytest.mark.parametrize("kw", [dict(K=K, tau=0.0, T=T), dict(K=K, tau=-1.0, T=T),
                                dict(K=K, tau=TAU, T=0.0), dict(K=math.inf, tau=TAU, T=T)])
def test_motor_model_rejects_bad_parameters(kw):
    with pytest.raises(ValueError):
        motor_model(**kw)


# -- disturbance (7), (50)-(51) ----------------------------------------------------------
def test_scaled_realisation_gives_the_published_d_sequence(dist):
    """Same w~ into the published (50)-(51) and into the scaled realisation: same d."""
    rng = np.random.default_rng(7)
    w = rng.normal(0.0, 1.0e-3, size=3000)
    A, B, C = np.array(AD), np.array(BD), np.array(CD)
    x = np.zeros(2)
    d_pub = np.empty(w.size)
    for i, wi in enumerate(w):
        d_pub[i] = C @ x
        x = A @ x + B * wi
    xs = np.zeros(2)
    d_scaled = np.empty(w.size)
    for i, wi in enumerate(w):
        d_scaled[i] = (dist.Cd @ xs)[0]
        xs = dist.Ad @ xs + dist.Bd[:, 0] * wi
    assert np.max(np.abs(d_pub)) > 1.0  # the test signal is not trivially zero
    np.testing.assert_allclose(d_scaled, d_pub, rtol=1e-9, atol=1e-9 * np.max(np.abs(d_pub)))
    # The published model object itself is (50)-(51).
    np.testing.assert_array_equal(dist.A, A)


def test_stationary_rms_matches_lyapunov_and_monte_carlo(dist):
    # Independent closed form: scipy's discrete Lyapunov solver on the published matrices.
    A, B, C = np.array(AD), np.array(BD).reshape(2, 1), np.array(CD).reshape(1, 2)
    P = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T)
    rms_lyap = math.sqrt((C @ P @ C.T)[0, 0])
    assert dist.stationary_rms() == pytest.approx(rms_lyap, rel=1e-6)
    # Monte Carlo: many independent chains from rest, run far past the correlation time
    # (|lambda| ~ 0.9996 per T, so ~2500 steps); d^2 averaged over chains and late steps.
    rng = np.random.default_rng(2024)
    chains, steps = 3000, 9000
    x = np.zeros((2, chains))
    acc, cnt = 0.0, 0
    for i in range(steps):
        x = A @ x + B @ rng.normal(0.0, 1.0, size=(1, chains))
        if i >= steps - 400 and i % 100 == 0:
            acc += float(np.mean((C @ x) ** 2))
            cnt += 1
    rms_mc = math.sqrt(acc / cnt)
    assert rms_mc == pytest.approx(dist.stationary_rms(), rel=0.06)


def test_stationary_rms_scales_with_sqrt_W():
    a = disturbance_model(AD, BD, CD, 1.0, T).stationary_rms()
    b = disturbance_model(AD, BD, CD, 9.0, T).stationary_rms()
    assert b == pytest.approx(3.0 * a, rel=1e-9)


@pytest.mark.parametrize(
    "args",
    [
        ([[1.0, 0.1], [0.0, 1.0]], BD, CD, 1.0),  # marginally stable
        ([[1.01]], [1.0], [1.0], 1.0),  # unstable
        (AD, [1.0, 2.0, 3.0], CD, 1.0),  # Bd does not fit
        (AD, BD, [1.0], 1.0),  # Cd does not fit
        (AD, BD, CD, -1.0),  # negative variance
    ],
)
def test_disturbance_model_rejects_bad_input(args):
    with pytest.raises(ValueError):
        disturbance_model(*args, T)


# -- augmented model (8)-(10) --------------------------------------------------------------
def test_augmented_model_blocks(model, motor, dist):
    Ap, Bp = math.exp(-T / TAU), K * (1 - math.exp(-T / TAU))
    A, B, Bw, C, Cb = model.A, model.B, model.Bw, model.C, model.Cbar
    assert A.shape == (4, 4) and B.shape == (4, 2) and Bw.shape == (4, 1)
    assert C.shape == (2, 4) and Cb.shape == (1, 4)
    # Motor blocks on the diagonal, no coupling between the wheels.
    np.testing.assert_allclose(A[:2, :2], Ap * np.eye(2), rtol=1e-12)
    # Both wheels see the SAME disturbance through B_p C_d (one shared d, section 2.2 (v)).
    np.testing.assert_allclose(A[0, 2:], Bp * dist.Cd[0], rtol=1e-10)
    np.testing.assert_array_equal(A[0, 2:], A[1, 2:])
    np.testing.assert_array_equal(A[2:, :2], np.zeros((2, 2)))
    np.testing.assert_array_equal(A[2:, 2:], dist.Ad)
    np.testing.assert_allclose(B, [[Bp, 0], [0, Bp], [0, 0], [0, 0]], rtol=1e-10, atol=0)
    np.testing.assert_array_equal(Bw[:2], np.zeros((2, 1)))
    np.testing.assert_array_equal(Bw[2:], dist.Bd)
    np.testing.assert_array_equal(C, [[1, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_array_equal(Cb[0, :2], [0, 0])
    np.testing.assert_array_equal(Cb[0, 2:], dist.Cd[0])


def test_augmented_model_reproduces_5_with_the_shared_disturbance(model, dist):
    """x_p(k+1) = A_p x_p + B_p (u + d), d from (7): simulated apart, then together."""
    Ap, Bp = math.exp(-T / TAU), K * (1 - math.exp(-T / TAU))
    rng = np.random.default_rng(3)
    n = 200
    u = rng.normal(0.0, 5.0, size=(n, 2))
    w = rng.normal(0.0, 1e-3, size=n)
    A, B, C = np.array(AD), np.array(BD), np.array(CD)
    xd = np.array([1e-6, -2e-6])
    wp = np.array([0.5, -0.2])
    x = np.concatenate([wp, 1e5 * xd])  # the scaled state is |C_d| times the published one
    for i in range(n):
        d = C @ xd
        wp = Ap * wp + Bp * (u[i] + d)
        xd = A @ xd + B * w[i]
        x = model.A @ x + model.B @ u[i] + model.Bw[:, 0] * w[i]
        np.testing.assert_allclose(model.C @ x, wp, rtol=1e-9, atol=1e-12)
        assert (model.Cbar @ x)[0] == pytest.approx(C @ xd, rel=1e-9, abs=1e-12)


def test_one_wheel_is_exactly_8(motor, dist):
    m1 = augmented_model(motor, dist, n_wheels=1)
    Ap, Bp = motor.Ap, motor.Bp
    expect_A = np.block([[np.array([[Ap]]), Bp * dist.Cd], [np.zeros((2, 1)), dist.Ad]])
    np.testing.assert_allclose(m1.A, expect_A, rtol=1e-12)
    np.testing.assert_allclose(m1.B, [[Bp], [0], [0]])
    np.testing.assert_array_equal(m1.C, [[1, 0, 0]])


# -- lifted (11) and W_e (19) ----------------------------------------------------------------
@pytest.mark.parametrize("Nbar", [1, 2, 5, 13])
def test_lifted_matches_step_by_step_simulation(model, Nbar):
    A_N, Gamma, _ = lifted(model, Nbar)
    rng = np.random.default_rng(Nbar)
    x0 = rng.normal(size=4)
    u = rng.normal(0.0, 3.0, size=(Nbar, 2))
    x = x0.copy()
    for c in range(Nbar):
        x = model.A @ x + model.B @ u[c]
    lifted_x = A_N @ x0 + sum(Gamma[c] @ u[c] for c in range(Nbar))
    np.testing.assert_allclose(lifted_x, x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(A_N, np.linalg.matrix_power(model.A, Nbar), rtol=1e-12)
    assert Gamma.shape == (Nbar, 4, 2)


def test_lifted_rejects_nbar_below_one(model):
    with pytest.raises(ValueError):
        lifted(model, 0)


def _mc_lifted_noise_cov(model, Nbar, samples, seed):
    """Cov of x_(k+Nbar) - A^Nbar x_k for white w~ of variance W, by simulation."""
    rng = np.random.default_rng(seed)
    w = rng.normal(0.0, math.sqrt(model.W), size=(Nbar, samples))
    x = np.zeros((model.n, samples))
    for c in range(Nbar):
        x = model.A @ x + model.Bw @ w[c:c + 1]
    return x @ x.T / samples


@pytest.mark.parametrize("Nbar", [4, 10])
def test_lifted_We_is_the_monte_carlo_covariance_and_19_is_not(Nbar):
    cfg = load_defaults()
    W = disturbance_W_for_rms(cfg["disturbance"], T)
    m = augmented_model(motor_model(K, TAU, T), disturbance_model(AD, BD, CD, W, T))
    _, _, We = lifted(m, Nbar)
    mc = _mc_lifted_noise_cov(m, Nbar, 40000, seed=Nbar)
    scale = np.sqrt(np.outer(np.diag(mc), np.diag(mc)))
    # Ours: every entry within a few % of the diagonal scale (sampling error ~ 1/sqrt(40000)).
    assert np.max(np.abs(We - mc) / scale) < 0.05
    # The paper's printed (19) is rank one and far too large: not the covariance.
    We_paper = paper_lifted_We(m, Nbar)
    assert np.max(np.abs(We_paper - mc) / scale) > 1.0
    assert np.linalg.matrix_rank(We_paper, tol=1e-12 * np.max(We_paper)) == 1
    # With one step both coincide (a single term).
    np.testing.assert_allclose(paper_lifted_We(m, 1), lifted(m, 1)[2], rtol=1e-12)


# -- system.disturbance_W_for_rms ----------------------------------------------------------
@pytest.mark.parametrize("rms", [0.8, 0.25, 2.0])
def test_disturbance_W_for_rms_gives_the_configured_rms(rms):
    dc = dict(load_defaults()["disturbance"], rms=rms)
    W = disturbance_W_for_rms(dc, T)
    A, B, C = np.array(dc["Ad"]), np.array(dc["Bd"]).reshape(2, 1), np.array(dc["Cd"])
    P = scipy.linalg.solve_discrete_lyapunov(A, W * B @ B.T)
    assert math.sqrt(C @ P @ C) == pytest.approx(rms, rel=1e-6)


def test_disturbance_W_for_zero_rms_is_zero():
    dc = dict(load_defaults()["disturbance"], rms=0.0)
    assert disturbance_W_for_rms(dc, T) == 0.0
