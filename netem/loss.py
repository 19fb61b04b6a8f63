"""Packet-dropout model of the seed paper, section 2.1, eqs. (3)-(4).

Dropouts on the sensor-to-controller and controller-to-actuator links are independent Bernoulli
processes with dropout probabilities p_sc and p_ca in [0, 1).  Sans-IO: randomness only comes
from the Generator passed in.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.stats

__all__ = ["BernoulliLoss"]


class BernoulliLoss:
    """Eqs. (3)-(4): each datagram independently dropped with probability p in [0, 1).

    A drop is decided by inversion of ``scipy.stats.bernoulli(p)`` applied to one uniform draw,
    so every decision consumes exactly one double whatever p is (streams stay aligned when p is
    reconfigured), and with a common uniform a larger p drops a superset of the datagrams.
    """

    def __init__(self, p: float) -> None:
        try:
            pf = float(p)
        except (TypeError, ValueError):
            raise ValueError(f"loss probability p must be a number, got {p!r}") from None
        if not math.isfinite(pf) or not 0.0 <= pf < 1.0:
            # p = 1 is excluded by eqs. (3)-(4): a link that never delivers is no network.
            raise ValueError(f"loss probability p must be in [0, 1) (eqs. (3)-(4)), got {p!r}")
        self.p: float = pf
        self._dist = _frozen_bernoulli(pf)

    @property
    def dist(self):  # noqa: ANN201 - scipy frozen distributions have no public type
        """The frozen ``scipy.stats.bernoulli(p)``; 1 means dropped."""
        return self._dist

    def drops(self, u: np.ndarray) -> np.ndarray:
        """Vectorised decisions for uniforms ``u`` in [0, 1): True where dropped."""
        # ppf(u) is 1 exactly when u > 1 - p, so P(drop) = p; ppf(0) is -1 in scipy, not 1.
        return np.asarray(self._dist.ppf(u)) == 1

    def drop(self, rng: np.random.Generator) -> bool:
        """Decide one datagram, consuming exactly one ``rng.random()`` draw."""
        return bool(self.drops(np.asarray(rng.random()))[()])

    def __repr__(self) -> str:
        return f"BernoulliLoss(p={self.p!r})"


@functools.lru_cache(maxsize=64)
def _frozen_bernoulli(p: float):  # noqa: ANN202 - scipy frozen distributions have no type
    # One frozen distribution per p serves every link of every run (ppf keeps no state);
    # freezing costs about a millisecond.
    return scipy.stats.bernoulli(p)
