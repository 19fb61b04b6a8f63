"""The base station's TVDRKF is honest after long gaps (section 3.3, eqs. (16)-(19)).

After a gap of m sensing periods the station corrects with K(N-bar), N-bar = m N (16),
and the filter's own claim for the wheel-speed estimate y-hat = C x(k|k) is then the
covariance C P(N-bar) C', P = (I - K C) M of (18). If the station used a wrong N-bar,
the estimate after a long gap would be worse than the filter says. So, in a run where
the network loses every measurement but one in ten (gaps of m >= 10), the normalized
estimation error squared (NEES) of y-hat against the true wheel speeds must stay
within the chi-square bounds, in its mean and in its tail. Only upper bounds are
asserted: the shipped design is deliberately cautious (``filter.W_scale`` = 4), so its
NEES is well below the chi-square mean.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.stats import binom, chi2

from common.config import load_config, resolve_scenario
from common.system import build_system
from tests.harness import Loop

EVERY = 10  # the station gets samples 0..4 (start-up), then every 10th only
SEEDS = range(1, 21)


@functools.cache
def _system():
    return build_system(resolve_scenario(load_config(), "d"))


def _nees_after_long_gaps(seed: int) -> list[float]:
    """NEES of y-hat at every correction that ends a gap of >= EVERY sensing periods."""
    system = _system()
    lp = Loop(system, seed, lose_sample=lambda k: k >= 5 and k % EVERY != 0).run(20.0)
    kf, N = lp.station.kf, system.N
    C = kf.model.C
    out, prev = [], None
    for step in lp.steps:
        m = None if prev is None else step.k - prev
        prev = step.k
        if m is None or m < EVERY or step.input_gap:
            continue
        Nbar = m * N  # (16), from the samples the station committed
        P = (np.eye(kf.model.n) - kf.gain(Nbar) @ C) @ kf.prior_cov(Nbar)
        e = np.asarray(lp.slots[step.k * N].w) - np.asarray(step.y_hat)
        out.append(float(e @ np.linalg.solve(C @ P @ C.T, e)))
    return out


def test_wheel_speed_estimate_after_long_gaps_is_as_good_as_the_filter_claims():
    nees = np.concatenate([_nees_after_long_gaps(s) for s in SEEDS])
    n = len(nees)
    assert n >= 50  # enough long gaps for the statistic to mean something
    # Sum of n chi-square(2) variables: the 99.5 % quantile of chi-square(2 n).
    bound = chi2.ppf(0.995, 2 * n) / n
    assert nees.mean() <= bound, f"mean NEES {nees.mean():.2f} > {bound:.2f} over {n} gaps"
    # The tail: a consistent filter exceeds the chi-square(2) 95 % quantile in 5 % of the
    # corrections (binomial); a wrong N-bar gives a few large errors, well beyond that.
    over = int(np.sum(nees > chi2.ppf(0.95, 2)))
    most = int(binom.ppf(0.995, n, 0.05))
    assert over <= most, f"{over} of {n} corrections beyond the 95 % quantile (at most {most})"
