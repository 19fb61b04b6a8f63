"""Controller design (37)-(39), (46)-(49) and the Fig. 5 structure (section 3.5, 5.1).

The published coefficients are checked against the design derived by the code, and
both against closed forms built here with scipy (ZOH via cont2discrete, forward
Euler by hand), so that a wrong derivation and a wrong comparison cannot cancel out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from base_station.dual_rate import (
    ControllerState,
    DualRateController,
    design_controller,
    make_controller,
    tf_coeffs,
)
from common import paper
from common.models import motor_model

K, TAU, T, N = 0.1276, 0.1235, 0.1, 2
KP, TI = 6.0, 0.12
RTOL = paper.COEFF_RTOL


@pytest.fixture(scope="module")
def motor():
    return motor_model(K, TAU, T)


@pytest.fixture(scope="module")
def design(motor):
    return design_controller(motor, KP, TI, N, "eq38")


def _M_s():
    """M(s) = C Gp / (1 + C Gp) with C = Kp (Ti s + 1) / (Ti s), Gp = K / (tau s + 1)."""
    num = np.array([KP * K * TI, KP * K])
    den = np.polyadd(np.polymul([TI, 0.0], [TAU, 1.0]), num)
    return num / den[0], den / den[0]


def _zoh(num, den, h):
    n, d, _ = scipy.signal.cont2discrete((num, den), h, method="zoh")
    n = np.trim_zeros(np.atleast_1d(np.squeeze(n)), "f")
    return n / d[0], np.asarray(d) / d[0]


def _close(a, b, rtol=RTOL):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= rtol * np.abs(b)))


# -- (46)-(48): derived == published ---------------------------------------------------------
@pytest.mark.parametrize("name, attr", [("Gr_NT", "Gr_NT"), ("Gr_T", "Gr_T"), ("G1", "G1")])
def test_derived_controllers_match_the_published_46_to_48(design, name, attr):
    got = tf_coeffs(getattr(design, attr))
    pub = paper.COEFFS[name]
    assert _close(got["num"], pub["num"]), (got, pub)
    assert _close(got["den"], pub["den"]), (got, pub)


def _decimals(x):
    text = repr(float(x))
    return len(text.split(".")[1]) if "." in text else 0


@pytest.mark.parametrize("name, attr", [("Gr_NT", "Gr_NT"), ("Gr_T", "Gr_T"), ("G1", "G1"),
                                        ("G2", "G2_eq38")])
def test_derived_coefficients_round_to_the_printed_digits(design, name, attr):
    """Stricter than COEFF_RTOL: each derived value rounds to the digits the paper prints."""
    got = tf_coeffs(getattr(design, attr))
    pub = paper.COEFFS[name]
    for part in ("num", "den"):
        for i, (g, p) in enumerate(zip(got[part], pub[part], strict=True)):
            if name == "G2" and part == "den" and i == 1:
                continue  # the transposed digit, see below
            assert abs(g - p) <= 0.5 * 10.0 ** -_decimals(p) + 1e-12, (part, i, g, p)


def test_single_rate_pi_is_forward_euler_by_hand(design):
    # Kp (1 + h / (Ti (z - 1))) = (Kp z - Kp + Kp h / Ti) / (z - 1).
    for h, attr in ((N * T, "Gr_NT"), (T, "Gr_T")):
        c = tf_coeffs(getattr(design, attr))
        np.testing.assert_allclose(c["num"], [KP, -KP + KP * h / TI], rtol=1e-9)
        np.testing.assert_allclose(c["den"], [1.0, -1.0], rtol=1e-9)


def test_G1_is_37_by_scipy(design):
    # G1 = 1 / (1 - M(z^N)) = den_M / (den_M - num_M), M by ZOH at NT.
    n, d = _zoh(*_M_s(), N * T)
    exp_den = np.polysub(d, n)
    c = tf_coeffs(design.G1)
    np.testing.assert_allclose(c["num"], d / exp_den[0], rtol=1e-7)
    np.testing.assert_allclose(c["den"], exp_den / exp_den[0], rtol=1e-7)


# -- (49) is (38) with a transposed digit --------------------------------------------------
def test_G2_by_38_matches_49_except_a_transposed_digit(design):
    pub = paper.COEFFS["G2"]
    got = tf_coeffs(design.G2_eq38)
    # Independent (38): M(z) / Gp(z) with Gp(z) = Bp / (z - Ap), M by ZOH at T.
    Ap = math.exp(-T / TAU)
    Bp = K * (1.0 - Ap)
    n, d = _zoh(*_M_s(), T)
    exp_num = np.polymul(n, [1.0, -Ap]) / Bp
    np.testing.assert_allclose(got["num"], exp_num, rtol=1e-7)
    np.testing.assert_allclose(got["den"], d, rtol=1e-7)
    # Numerator and the constant term of the denominator agree with the print.
    assert _close(got["num"], pub["num"])
    assert got["den"][0] == 1.0 and pub["den"][0] == 1.0
    assert _close(got["den"][2], pub["den"][2])
    # The z^1 coefficient does not: printed -0.9578, derived -0.9758 (digits 5 and 7 swapped).
    assert not _close(got["den"][1], pub["den"][1])
    assert got["den"][1] == pytest.approx(-0.9758, abs=5e-5)
    assert pub["den"][1] == pytest.approx(-0.9578, abs=1e-12)


def test_G2_by_39_is_not_49(design):
    pub = paper.COEFFS["G2"]
    got = tf_coeffs(design.G2_eq39)
    # Independent (39): Gr_T / (1 + Gr_T Gp) = (6z - 1)(z - Ap) / ((z - 1)(z - Ap) + Bp (6z - 1)).
    Ap = math.exp(-T / TAU)
    Bp = K * (1.0 - Ap)
    gr = [KP, -KP + KP * T / TI]
    num = np.polymul(gr, [1.0, -Ap])
    den = np.polyadd(np.polymul([1.0, -1.0], [1.0, -Ap]), Bp * np.array(gr))
    np.testing.assert_allclose(got["num"], num / den[0], rtol=1e-7)
    np.testing.assert_allclose(got["den"], den / den[0], rtol=1e-7)
    assert not _close(got["num"], pub["num"])
    assert not _close(got["den"], pub["den"])


def test_g2_design_selects_the_equation(motor):
    d38 = design_controller(motor, KP, TI, N, "eq38")
    d39 = design_controller(motor, KP, TI, N, "eq39")
    assert tf_coeffs(d38.G2) == tf_coeffs(d38.G2_eq38)
    assert tf_coeffs(d39.G2) == tf_coeffs(d39.G2_eq39)
    assert tf_coeffs(d38.G2) != tf_coeffs(d39.G2)


# -- closed loop: model matching at NT ---------------------------------------------------------
def _dual_rate_step_response(G1, G2, periods):
    """Fig. 5 on the plant Gp(z) with a unit step reference; y at multiples of NT."""
    ctl = DualRateController(G1, G2, N)
    st = ctl.initial_state()
    Ap = math.exp(-T / TAU)
    Bp = K * (1.0 - Ap)
    x = np.zeros(2)
    ys = []
    for _ in range(periods):
        ys.append(x[0])
        u, st = ctl.step(st, np.ones(2) - x)
        for i in range(N):
            x = Ap * x + Bp * u[i]
    return np.array(ys)


def test_dual_rate_loop_with_38_matches_M_at_NT(design):
    periods = 30
    y = _dual_rate_step_response(design.G1, design.G2_eq38, periods)
    t = N * T * np.arange(periods)
    _, y_M = scipy.signal.step(_M_s(), T=t)
    assert np.max(np.abs(y - y_M)) < 1e-8
    assert y[-1] == pytest.approx(1.0, abs=1e-4)  # integral action: no offset


def test_dual_rate_loop_with_39_does_not_match_M_exactly(design):
    # The ripple-free design trades exact model matching for smoothness between samples.
    periods = 30
    y = _dual_rate_step_response(design.G1, design.G2_eq39, periods)
    _, y_M = scipy.signal.step(_M_s(), T=N * T * np.arange(periods))
    assert np.max(np.abs(y - y_M)) > 1e-3
    assert y[-1] == pytest.approx(1.0, abs=1e-3)


# -- the Fig. 5 structure -------------------------------------------------------------------
@pytest.mark.parametrize("which", ["eq38", "eq39", "single"])
def test_folded_step_equals_step_reference(design, which):
    if which == "single":
        ctl = make_controller(design, "single_rate", N)
    else:
        ctl = DualRateController(design.G1, getattr(design, "G2_" + which), N)
    rng = np.random.default_rng(11)
    for _ in range(20):
        st = ctl.initial_state()
        st.g1[:] = rng.normal(size=st.g1.shape)
        st.g2[:] = rng.normal(size=st.g2.shape)
        e = rng.normal(size=2)
        out_f, nxt_f = ctl.step(st.copy(), e)
        out_r, nxt_r = ctl.step_reference(st.copy(), e)
        assert out_f.shape == (N, 2)
        np.testing.assert_allclose(out_f, out_r, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(nxt_f.g1, nxt_r.g1, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(nxt_f.g2, nxt_r.g2, rtol=1e-10, atol=1e-12)


def test_state_copy_is_independent(design):
    ctl = DualRateController(design.G1, design.G2, N)
    st = ctl.initial_state()
    cp = st.copy()
    ctl.step(st, np.ones(2))
    cp.g1 += 1.0
    assert not np.allclose(cp.g1, st.g1)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_single_rate_is_N_copies_of_the_PI(motor, n):
    d = design_controller(motor, KP, TI, n)
    ctl = make_controller(d, "single_rate", n)
    h = n * T
    # (Kp z + Kp (h/Ti - 1)) / (z - 1): u_k = u_(k-1) + Kp e_k + Kp (h/Ti - 1) e_(k-1).
    b0, b1 = KP, KP * (h / TI - 1.0)
    rng = np.random.default_rng(n)
    st = ctl.initial_state()
    u_prev, e_prev = np.zeros(2), np.zeros(2)
    for _ in range(25):
        e = rng.normal(size=2)
        out, st = ctl.step(st, e)
        u = u_prev + b0 * e + b1 * e_prev
        assert out.shape == (n, 2)
        for i in range(n):
            np.testing.assert_allclose(out[i], u, rtol=1e-9, atol=1e-12)
        u_prev, e_prev = u, e


def test_wheels_are_independent_channels(design):
    ctl = DualRateController(design.G1, design.G2, N)
    st = ctl.initial_state()
    out, _ = ctl.step(st, np.array([1.0, 0.0]))
    assert np.all(out[:, 1] == 0.0) and np.any(out[:, 0] != 0.0)


@pytest.mark.parametrize("kp, ti, g2", [(0.0, TI, "eq39"), (-1.0, TI, "eq39"), (KP, 0.0, "eq39"),
                                        (KP, -0.1, "eq39"), (KP, TI, "eq40")])
def test_design_rejects_bad_arguments(motor, kp, ti, g2):
    with pytest.raises(ValueError):
        design_controller(motor, kp, ti, N, g2)


def test_make_controller_rejects_unknown_mode(design):
    with pytest.raises(ValueError):
        make_controller(design, "triple_rate", N)


@pytest.mark.parametrize("which", ["design", "controller"])
def test_N_below_one_raises(motor, design, which):
    with pytest.raises(ValueError):
        if which == "design":
            design_controller(motor, KP, TI, 0)
        else:
            DualRateController(design.G1, design.G2, 0)


# -- tracking what was played (observer-based anti-windup, docs/design.md) ------------------
@pytest.mark.parametrize("g2", ["eq39", "eq38"])
def test_tracking_makes_the_state_that_of_the_controller_that_played(motor, g2):
    """A controller whose actions are replaced, period after period, by those of another
    run of the same controller (on the same errors, from another state) converges to that
    controller's state; without tracking it keeps its own (e.g. wound-up) state."""
    ctl = make_controller(design_controller(motor, KP, TI, N, g2), "dual_rate", N)
    rng = np.random.default_rng(4)
    errors = rng.normal(0.0, 0.5, (40, 2))
    ref = ctl.initial_state()
    wound = ControllerState(ref.g1 + 30.0, ref.g2 - 10.0)  # e.g. integrated while at rest
    tracked, free = wound, wound
    for e in errors:
        played, ref = ctl.step(ref, e)
        out, nxt = ctl.step(tracked, e)
        tracked = ctl.track(nxt, played - out)
        _, free = ctl.step(free, e)
    gap = lambda s: max(np.abs(s.g1 - ref.g1).max(), np.abs(s.g2 - ref.g2).max())  # noqa: E731
    assert gap(tracked) < 1e-9 * gap(wound)
    assert gap(free) > 1.0
    # No difference, no correction.
    out, nxt = ctl.step(ref, errors[0])
    same = ctl.track(nxt, np.zeros_like(out))
    np.testing.assert_array_equal(same.g1, nxt.g1)
    np.testing.assert_array_equal(same.g2, nxt.g2)


def test_tracking_gain_is_stable_for_the_paper_design(motor):
    ctl = make_controller(design_controller(motor, KP, TI, N, "eq39"), "dual_rate", N)
    n = ctl._n1 + ctl._n2
    poles = np.linalg.eigvals(ctl._Phi[:, :n] - ctl._L @ ctl._Psi[:, :n])
    assert np.abs(poles).max() < 0.45
