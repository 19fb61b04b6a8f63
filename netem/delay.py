"""Network-induced delay model of the seed paper, section 2.1, eq. (2).

The paper approximates the UDP delay of the WSN by a generalized (shifted) exponential
distribution::

    P[tau] = (1/phi) exp(-(tau - eta)/phi)   for tau >= eta, 0 otherwise        (2)

with E[tau] = eta + phi and V[tau] = phi^2.  To emulate a network that guarantees a maximum
delay (the paper's tau_max < NT condition that rules out packet disorder), the model can
optionally be *truncated* at a cap, i.e. conditioned on tau <= cap, which keeps a density with
no atom at the cap (clamping would put the whole tail mass on a single value).

Sans-IO: nothing here reads a clock; randomness only comes from the Generator passed in.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.stats

__all__ = ["ShiftedExponentialDelay"]


def _check_finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


class ShiftedExponentialDelay:
    """Eq. (2): generalized (shifted) exponential, tau = eta + Exp(scale=phi).

    Without a cap, E[tau] = eta + phi and V[tau] = phi^2 (section 2.1).  With ``cap`` the
    distribution is ``scipy.stats.truncexpon`` (tau conditioned on tau <= cap): its mean and
    variance are then smaller than eta + phi and phi^2, and there is no atom at the cap.
    ``phi == 0`` is the constant delay eta (``dist`` is then ``None``).

    Sampling is by inversion of the scipy distribution (``dist.ppf`` of one uniform draw), so
    every sample consumes exactly one double from the Generator whatever the parameters: this
    keeps seeded streams aligned across reconfigurations, and lets the Link draw its uniforms
    in blocks.
    """

    def __init__(self, eta: float, phi: float, cap: float | None = None) -> None:
        eta_f = _check_finite("eta", eta)
        phi_f = _check_finite("phi", phi)
        if eta_f < 0:
            raise ValueError(f"eta (minimum delay, eq. (2)) must be >= 0 s, got {eta_f}")
        if phi_f < 0:
            raise ValueError(f"phi (exponential scale, eq. (2)) must be >= 0 s, got {phi_f}")
        cap_f: float | None = None
        if cap is not None:
            cap_f = _check_finite("cap (use None for no cap)", cap)
            if not cap_f > eta_f:
                raise ValueError(
                    f"cap must be greater than eta (the support of eq. (2) starts at eta), "
                    f"got cap={cap_f} <= eta={eta_f}"
                )
        #: eq. (2)'s parameters, seconds (the names of common.link_params.LinkParams).
        self.eta: float = eta_f
        self.phi: float = phi_f
        self.cap: float | None = cap_f
        self._dist = self._make_dist()

    def _make_dist(self):  # noqa: ANN202 - scipy frozen distributions have no public type
        return _frozen_delay(self.eta, self.phi, self.cap)

    @property
    def dist(self):  # noqa: ANN201 - scipy frozen distributions have no public type
        """The frozen scipy.stats distribution of eq. (2) (truncated if capped).

        ``None`` when phi == 0: scipy has no continuous point mass; callers must treat the
        delay as the constant ``eta``.
        """
        return self._dist

    def ppf(self, u: np.ndarray | float) -> np.ndarray | float:
        """Inverse CDF of eq. (2) (vectorised); the constant eta when phi == 0."""
        if self._dist is None:
            if np.ndim(u) == 0:
                return self.eta
            return np.full(np.shape(u), self.eta)
        return self._dist.ppf(u)

    def sample(self, rng: np.random.Generator) -> float:
        """One delay in seconds, drawn from eq. (2) with exactly one ``rng.random()`` draw."""
        return float(self.ppf(rng.random()))

    def mean(self) -> float:
        """E[tau] = eta + phi (section 2.1); the truncated mean when capped."""
        if self._dist is None:
            return self.eta
        return float(self._dist.mean())

    def var(self) -> float:
        """V[tau] = phi^2 (section 2.1); the truncated variance when capped."""
        if self._dist is None:
            return 0.0
        return float(self._dist.var())

    def max(self) -> float:
        """The largest possible delay: the cap, or inf (eta when phi == 0)."""
        if self._dist is None:
            return self.eta
        return self.cap if self.cap is not None else math.inf

    def quantile(self, q: float) -> float:
        """The q-quantile of eq. (2) (of the truncated law when capped)."""
        q = _check_finite("q", q)
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"quantile q must be in [0, 1], got {q}")
        return float(self.ppf(q))

    @classmethod
    def from_median_mean(
        cls,
        median_s: float,
        mean_s: float,
        cap: float | None = None,
        *,
        exact: bool = False,
    ) -> ShiftedExponentialDelay:
        """Fit eq. (2) from an experimental median and mean E[tau].

        Default (the paper's suggestion, section 2.1): "the median of the delay may be a viable
        choice for eta, and phi can be deduced from eta and an experimental value of E", i.e.
        eta = median and phi = E - eta.  Note this is a heuristic: the median of eq. (2) is
        really eta + phi ln 2, so the fitted model has a larger median than the data.
        ``exact=True`` instead solves eta + phi ln 2 = median, eta + phi = E, which reproduces
        both statistics (ignoring the cap).
        """
        median = _check_finite("median_s", median_s)
        mean = _check_finite("mean_s", mean_s)
        if mean < median:
            raise ValueError(
                f"mean_s must be >= median_s for a shifted exponential, got mean_s={mean} "
                f"< median_s={median}"
            )
        if exact:
            phi = (mean - median) / (1.0 - math.log(2.0))
            eta = mean - phi
            if eta < 0:
                raise ValueError(
                    f"median_s={median} and mean_s={mean} imply eta = {eta} < 0 "
                    "(median too small for the mean)"
                )
            return cls(eta, phi, cap)
        return cls(median, mean - median, cap)

    def __repr__(self) -> str:
        return (
            f"ShiftedExponentialDelay(eta={self.eta!r}, phi={self.phi!r}, "
            f"cap={self.cap!r})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ShiftedExponentialDelay):
            return NotImplemented
        return (self.eta, self.phi, self.cap) == (other.eta, other.phi, other.cap)

    def __hash__(self) -> int:
        return hash((self.eta, self.phi, self.cap))


@functools.lru_cache(maxsize=64)
def _frozen_delay(eta: float, phi: float, cap: float | None):  # noqa: ANN202 - see dist
    # Freezing a scipy distribution costs about a millisecond (it builds docstrings); one
    # per parameter set serves every link of every run (only ppf, mean and var are used,
    # none of which keeps state).
    if phi == 0.0:
        return None
    if cap is None:
        return scipy.stats.expon(loc=eta, scale=phi)
    b = (cap - eta) / phi
    return scipy.stats.truncexpon(b=b, loc=eta, scale=phi)
