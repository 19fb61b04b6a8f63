"""The t-interval of a mean (common/stats.py ``interval``), the 95 % interval of Table 1,
against scipy.stats.t directly: n - 1 degrees of freedom, the sample standard deviation
(ddof 1), the standard error sqrt(n), the level as given; non-finite values left out; and
the percentile summary against numpy on seeded data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from common.stats import interval, percentile_summary


@pytest.mark.parametrize("n", [2, 3, 5, 10, 30])
@pytest.mark.parametrize("level", [0.95, 0.9, 0.99])
def test_the_interval_is_scipys_t_interval_with_n_minus_1_dof(n, level):
    x = np.random.default_rng(n).normal(3.0, 2.0, n)
    got = interval(list(x), level)
    lo, hi = sps.t.interval(level, n - 1, loc=x.mean(), scale=sps.sem(x))
    assert got["n"] == n and got["mean"] == pytest.approx(x.mean(), rel=1e-12)
    assert got["lo"] == pytest.approx(lo, rel=1e-12)
    assert got["hi"] == pytest.approx(hi, rel=1e-12)


def test_the_dof_are_n_minus_1_not_n():
    # For n = 3 the t quantiles of 2 and 3 dof differ by a quarter: no tolerance hides it.
    x = [1.0, 2.0, 4.0]
    half = interval(x)["hi"] - np.mean(x)
    se = np.std(x, ddof=1) / math.sqrt(3)
    assert half / se == pytest.approx(sps.t.ppf(0.975, 2), rel=1e-12)
    assert abs(half / se - sps.t.ppf(0.975, 3)) > 0.5


def test_non_finite_values_are_left_out_and_short_series_have_no_width():
    x = [1.0, float("nan"), 2.0, None, float("inf"), 4.0]
    assert interval(x) == interval([1.0, 2.0, 4.0])
    assert interval([]) == {"mean": None, "lo": None, "hi": None, "n": 0}
    assert interval([5.0, float("nan")]) == {"mean": 5.0, "lo": 5.0, "hi": 5.0, "n": 1}


def test_the_percentile_summary_is_numpys():
    x = np.random.default_rng(7).exponential(1.0, 1001)
    s = percentile_summary(x, 1e3)
    assert s["n"] == 1001
    assert s["p50"] == pytest.approx(np.percentile(x * 1e3, 50), rel=1e-12)
    assert s["p99"] == pytest.approx(np.percentile(x * 1e3, 99), rel=1e-12)
    assert (s["min"], s["max"]) == (x.min() * 1e3, x.max() * 1e3)
    assert s["mean"] == pytest.approx(x.mean() * 1e3, rel=1e-12)
