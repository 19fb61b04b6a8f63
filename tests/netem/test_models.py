"""Eq. (2) delay and eqs. (3)-(4) loss models."""

import math

import numpy as np
import pytest
import scipy.stats

from netem.delay import ShiftedExponentialDelay
from netem.loss import BernoulliLoss

N = 20000


def _samples(model, seed=1, n=N):
    rng = np.random.default_rng(seed)
    return np.array([model.sample(rng) for _ in range(n)])


def test_sampler_matches_scipy_dist_uncapped():
    m = ShiftedExponentialDelay(0.02, 0.01)
    x = _samples(m)
    assert scipy.stats.kstest(x, m.dist.cdf).pvalue >= 0.01
    # Also against the textbook eq. (2), independently of how dist is built.
    assert scipy.stats.kstest(x, "expon", args=(0.02, 0.01)).pvalue >= 0.01
    assert x.min() >= 0.02


def test_mean_variance_eq2():
    m = ShiftedExponentialDelay(0.02, 0.01)
    assert m.mean() == pytest.approx(0.03)
    assert m.var() == pytest.approx(1e-4)
    x = _samples(m, seed=2)
    # 5 standard errors: the mean's SE is phi/sqrt(N); the variance's is ~phi^2 sqrt(8/N).
    assert abs(x.mean() - 0.03) < 5 * 0.01 / math.sqrt(N)
    assert abs(x.var() - 1e-4) < 5 * 1e-4 * math.sqrt(8 / N)


def test_sampler_matches_scipy_dist_capped_no_atom():
    m = ShiftedExponentialDelay(0.02, 0.01, cap=0.035)
    assert m.max() == 0.035
    x = _samples(m, seed=3)
    assert x.max() <= 0.035
    assert scipy.stats.kstest(x, m.dist.cdf).pvalue >= 0.01
    ref = scipy.stats.truncexpon(b=1.5, loc=0.02, scale=0.01)
    assert scipy.stats.kstest(x, ref.cdf).pvalue >= 0.01
    # A clamp would put P(tau > cap) = exp(-1.5) ~ 22% of samples on the cap itself.
    assert np.mean(x >= 0.035 - 1e-9) < 0.001
    assert np.mean(x > 0.0345) < 0.05
    assert m.mean() < 0.03
    assert m.mean() == pytest.approx(ref.mean())


def test_constant_delay_when_phi_zero():
    m = ShiftedExponentialDelay(0.05, 0.0)
    assert m.dist is None
    rng = np.random.default_rng(0)
    assert {m.sample(rng) for _ in range(10)} == {0.05}
    assert m.mean() == 0.05 and m.var() == 0.0 and m.max() == 0.05
    assert m.quantile(0.99) == 0.05


def test_quantile_and_max():
    m = ShiftedExponentialDelay(0.02, 0.01)
    assert m.max() == math.inf
    assert m.quantile(0.0) == pytest.approx(0.02)
    assert m.quantile(0.5) == pytest.approx(0.02 + 0.01 * math.log(2))
    with pytest.raises(ValueError):
        m.quantile(1.5)


def test_from_median_mean_paper_and_exact():
    m = ShiftedExponentialDelay.from_median_mean(0.03, 0.04)
    assert (m.eta, m.phi, m.cap) == (0.03, pytest.approx(0.01), None)
    e = ShiftedExponentialDelay.from_median_mean(0.03, 0.04, cap=0.2, exact=True)
    assert e.cap == 0.2
    u = ShiftedExponentialDelay(e.eta, e.phi)
    assert u.quantile(0.5) == pytest.approx(0.03)
    assert u.mean() == pytest.approx(0.04)
    with pytest.raises(ValueError, match="mean_s must be >= median_s"):
        ShiftedExponentialDelay.from_median_mean(0.05, 0.04)


@pytest.mark.parametrize(
    "args, match",
    [
        ((-0.01, 0.01), "eta"),
        ((0.01, -0.01), "phi"),
        ((math.nan, 0.01), "finite"),
        ((0.01, math.inf), "finite"),
        ((0.02, 0.01, 0.02), "cap must be greater than eta"),
        ((0.02, 0.01, 0.01), "cap must be greater than eta"),
        ((0.02, 0.01, math.inf), "finite"),
        (("x", 0.01), "number"),
    ],
)
def test_delay_validation(args, match):
    with pytest.raises(ValueError, match=match):
        ShiftedExponentialDelay(*args)


def test_loss_rate_within_binomial_99_interval():
    p, n = 0.3, 20000
    loss = BernoulliLoss(p)
    rng = np.random.default_rng(7)
    k = sum(loss.drop(rng) for _ in range(n))
    lo, hi = scipy.stats.binom.interval(0.99, n, p)
    assert lo <= k <= hi


def test_loss_zero_never_drops():
    loss = BernoulliLoss(0.0)
    rng = np.random.default_rng(0)
    assert not any(loss.drop(rng) for _ in range(1000))
    assert not loss.drops(np.array([0.0, 0.5, np.nextafter(1.0, 0)])).any()


@pytest.mark.parametrize("p", [-0.1, 1.0, 1.5, math.nan, "a"])
def test_loss_validation(p):
    with pytest.raises(ValueError, match=r"\[0, 1\)|number"):
        BernoulliLoss(p)


def test_models_deterministic_per_seed():
    m = ShiftedExponentialDelay(0.01, 0.02, cap=0.1)
    assert np.array_equal(_samples(m, seed=5, n=100), _samples(m, seed=5, n=100))
    assert not np.array_equal(_samples(m, seed=5, n=100), _samples(m, seed=6, n=100))
