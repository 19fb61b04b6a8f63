"""Gilbert-Elliott burst loss, with the parameters of tc netem's ``loss gemodel p r 1-h 1-k``.

Beyond the paper's independent dropouts (eqs. (3)-(4)): a two-state Markov chain over the
datagrams of one direction.  In the good state G a datagram is lost with probability 1-k, in
the bad state B with probability 1-h; after each datagram the chain moves G -> B with
probability p and B -> G with probability r.  The chain starts in G.

* Mean sojourn in B, the mean burst length when 1-h = 1 and 1-k = 0: 1/r datagrams (the
  sojourn is geometric, P(L = n) = (1 - r)^(n-1) r); mean sojourn in G: 1/p.
* Stationary probability of B: p / (p + r); stationary loss:
  (r (1-k) + p (1-h)) / (p + r).

Probabilities, not tc's percentages.  As in tc-netem(8), ``r`` defaults to 1-p, ``1-h`` to 1
and ``1-k`` to 0, so ``gemodel p`` alone is a memoryless loss of probability p.  Sans-IO: each
decision takes two uniforms from the caller (transition, loss), whatever the parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["GilbertElliottLoss"]


def _prob(name: str, v: float) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"gemodel {name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or not 0.0 <= f <= 1.0:
        raise ValueError(f"gemodel {name} must be a probability in [0, 1], got {v!r}")
    return f


class GilbertElliottLoss:
    """The Gilbert-Elliott chain of tc netem's ``loss gemodel p r 1-h 1-k`` (module doc).

    ``decide(u_transition, u_loss)`` returns whether the current datagram is lost (by the
    current state), then moves the chain, as Linux's ``loss_gilb_ell`` does.
    """

    def __init__(
        self,
        p: float,
        r: float | None = None,
        one_minus_h: float = 1.0,
        one_minus_k: float = 0.0,
    ) -> None:
        self.p: float = _prob("p", p)
        self.r: float = 1.0 - self.p if r is None else _prob("r", r)
        self.one_minus_h: float = _prob("1-h", one_minus_h)
        self.one_minus_k: float = _prob("1-k", one_minus_k)
        if self.p > 0 and self.r == 0 and self.one_minus_h == 1.0:
            # Like p = 1 for eqs. (3)-(4): a link that ends up never delivering is no network.
            raise ValueError("gemodel r = 0 with 1-h = 1: the bad state would lose everything "
                             "forever (use r > 0)")
        if self.one_minus_k == 1.0 and (self.p == 0 or self.one_minus_h == 1.0):
            raise ValueError("gemodel 1-k = 1: the link would never deliver")
        self.bad: bool = False

    @classmethod
    def from_params(cls, params: Sequence[float]) -> GilbertElliottLoss:
        """From ``[p]``, ``[p, r]``, ``[p, r, 1-h]`` or ``[p, r, 1-h, 1-k]`` (tc's defaults)."""
        vals = list(params)
        if not 1 <= len(vals) <= 4:
            raise ValueError(f"gemodel takes 1 to 4 values (p, r, 1-h, 1-k), got {len(vals)}")
        p = vals[0]
        r = vals[1] if len(vals) > 1 else None
        h = vals[2] if len(vals) > 2 else 1.0
        k = vals[3] if len(vals) > 3 else 0.0
        return cls(p, r, h, k)

    @property
    def params(self) -> list[float]:
        """``[p, r, 1-h, 1-k]``."""
        return [self.p, self.r, self.one_minus_h, self.one_minus_k]

    @property
    def enabled(self) -> bool:
        """False when the chain can never lose a datagram (p = 0 and 1-k = 0)."""
        return not (self.p == 0.0 and self.one_minus_k == 0.0)

    def decide(self, u_transition: float, u_loss: float) -> bool:
        """Lose the current datagram? (by the current state; then step the chain)."""
        if self.bad:
            lost = u_loss < self.one_minus_h
            if u_transition < self.r:
                self.bad = False
        else:
            lost = u_loss < self.one_minus_k
            if u_transition < self.p:
                self.bad = True
        return lost

    def mean_burst_length(self) -> float:
        """Mean sojourn in the bad state, 1/r datagrams (inf if r = 0)."""
        return math.inf if self.r == 0 else 1.0 / self.r

    def stationary_bad(self) -> float:
        """Long-run fraction of datagrams seen in the bad state, p / (p + r)."""
        return 0.0 if self.p == 0 else self.p / (self.p + self.r)

    def stationary_loss(self) -> float:
        """Long-run loss probability, (r (1-k) + p (1-h)) / (p + r)."""
        b = self.stationary_bad()
        return (1.0 - b) * self.one_minus_k + b * self.one_minus_h

    def __repr__(self) -> str:
        return (f"GilbertElliottLoss(p={self.p!r}, r={self.r!r}, one_minus_h="
                f"{self.one_minus_h!r}, one_minus_k={self.one_minus_k!r})")
