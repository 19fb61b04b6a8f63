"""common.stats: the bounded reservoir of long runs against the exact percentile summary."""

from __future__ import annotations

import numpy as np
import pytest

from common.stats import Reservoir, percentile_summary


def test_a_reservoir_is_exact_while_it_holds_the_whole_series():
    x = np.random.default_rng(1).exponential(3.0, 1000)
    r = Reservoir(capacity=1000)
    for v in x:
        r.append(float(v))
    assert r.summary(1e-3) == percentile_summary(x, 1e-3)
    assert percentile_summary(r) == percentile_summary(x)  # a reservoir is a series too
    assert len(r) == 1000 and r.last == x[-1]


def test_past_its_capacity_it_keeps_a_fixed_buffer_and_exact_counts():
    rng = np.random.default_rng(2)
    x = rng.exponential(1.0, 200_000)
    r = Reservoir(capacity=4096, seed=3)
    buf = r._buf
    for v in x:
        r.append(float(v))
    assert r._buf is buf and buf.size == 4096  # no growth
    s, exact = r.summary(), percentile_summary(x)
    assert s["n"] == exact["n"] == 200_000
    assert s["max"] == exact["max"] and s["min"] == exact["min"]
    assert s["mean"] == pytest.approx(exact["mean"], rel=1e-9)
    # A uniform sample of 4096: p50 and p99 within a few standard errors.
    assert s["p50"] == pytest.approx(exact["p50"], rel=0.05)
    assert s["p99"] == pytest.approx(exact["p99"], rel=0.1)
    # ... and the late values are in it as much as the early ones (uniform, not first-N).
    kept = r.sample()
    assert 0.4 < np.mean(np.isin(kept, x[100_000:])) < 0.6


def test_an_empty_reservoir_reports_nothing():
    assert Reservoir().summary() == percentile_summary([])
