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
    """n, mean, p50, p99, max and min of ``values * scale`` (None for an empty series).

    ``values`` may be a :class:`Reservoir` (a long series kept in bounded memory).
    """
    if isinstance(values, Reservoir):
        return values.summary(scale)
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


class Reservoir:
    """A long series summarised in bounded memory: what :func:`percentile_summary` reports.

    ``n``, mean, min and max are exact for any length. The percentiles come from a uniform
    sample of at most ``capacity`` values (Vitter's algorithm R, seeded, so a run is
    reproducible): while ``n <= capacity`` the sample is the whole series and every
    statistic equals :func:`percentile_summary` of the full list, bit for bit. Past it the
    p50/p99 are estimates (the p99 of a 32768-value sample has a standard error of about
    0.06 percentile points). The buffer is allocated and touched up front, so the
    resident size does not change as the run grows.
    """

    def __init__(self, capacity: int = 1 << 15, seed: int = 0) -> None:
        import random

        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._buf = np.full(capacity, 0.0)
        self.n = 0
        self._sum = 0.0
        self._min = math.inf
        self._max = -math.inf
        self.last: float | None = None
        self._rng = random.Random(seed)

    def append(self, v: float) -> None:
        """Add one value."""
        self.last = v
        n = self.n
        if n < self.capacity:
            self._buf[n] = v
        else:
            j = self._rng.randrange(n + 1)
            if j < self.capacity:
                self._buf[j] = v
        self.n = n + 1
        self._sum += v
        if v < self._min:
            self._min = v
        if v > self._max:
            self._max = v

    def __len__(self) -> int:
        """How many values were added (not how many are kept)."""
        return self.n

    def sample(self) -> np.ndarray:
        """The kept values (all of them while n <= capacity), in insertion order until then."""
        return self._buf[: min(self.n, self.capacity)].copy()

    def summary(self, scale: float = 1.0) -> dict[str, float | int | None]:
        """n, mean, p50, p99, max and min, scaled, as :func:`percentile_summary`."""
        if self.n <= self.capacity:
            return percentile_summary(self._buf[: self.n], scale)
        a = self._buf * scale
        return {
            "n": self.n,
            "mean": self._sum / self.n * scale,
            "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)),
            "max": self._max * scale,
            "min": self._min * scale,
        }
