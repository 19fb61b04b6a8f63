"""Summary statistics shared by every report: percentiles, the t-interval of a mean,
and the JSON-safe cleaning of results (NaN and inf become null)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def clean(x: Any) -> Any:
    """JSON-safe: NaN/inf become null, numpy scalars and arrays become Python values."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean(x.tolist())
    if isinstance(x, (np.floating, np.integer)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def percentile_summary(values: Any, scale: float = 1.0) -> dict[str, float | int | None]:
    """n, mean, p50, p99, max and min of ``values * scale`` (None for an empty series)."""
    a = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float)
    if a.size == 0:
        return {"n": 0, "mean": None, "p50": None, "p99": None, "max": None, "min": None}
    a = a * scale
    return {
        "n": int(a.size),
        "mean": float(a.mean()),
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "min": float(a.min()),
    }


def percentiles_ms(values_ns: Any) -> dict[str, float | int | None]:
    """:func:`percentile_summary` of durations in ns, in ms."""
    return percentile_summary(values_ns, 1e-6)


def interval(values: list[float], level: float = 0.95) -> dict[str, float | None]:
    """Mean and the t-based confidence interval of the mean (non-finite values ignored)."""
    from scipy import stats

    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if len(x) == 0:
        return {"mean": None, "lo": None, "hi": None, "n": 0}
    m = float(np.mean(x))
    if len(x) < 2:
        return {"mean": m, "lo": m, "hi": m, "n": 1}
    half = float(stats.t.ppf(0.5 + level / 2, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x)))
    return {"mean": m, "lo": m - half, "hi": m + half, "n": int(len(x))}
