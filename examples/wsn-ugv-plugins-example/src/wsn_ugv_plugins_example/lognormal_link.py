"""Log-normal one-way delays with the paper's Bernoulli dropouts: a
:class:`common.plugins.LinkModel`.

Measured WSN and Wi-Fi delays often have a heavier body than the shifted exponential
(2); a log-normal with a given median and shape ``sigma`` is a common fit. The delay is
conditioned on ``<= cap`` (inverse CDF of the truncated law, so no atom at the cap), and
the loss is the direction's ``loss`` of ``[network.sc]``/``[network.ca]`` (3)-(4).

Config::

    [link]
    kind = "lognormal"
    [link.params]
    median = 0.03   # s
    sigma = 0.5
    cap = 0.095     # s; 0: no cap

or the proxy: ``wsn-ugv netem ... --link lognormal --link-params '{"median": 0.03}'``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import scipy.stats


class LogNormalLink:
    """Delay ~ LogNormal(median, sigma) conditioned on <= cap; Bernoulli loss p."""

    #: The schema and defaults of ``[link.params]``.
    PARAMS: ClassVar[dict[str, Any]] = {"median": 0.03, "sigma": 0.5, "cap": 0.095}

    def __init__(self, median: float, sigma: float, cap: float, loss: float) -> None:
        if not (median > 0 and sigma > 0 and cap >= 0):
            raise ValueError(f"median and sigma must be > 0 and cap >= 0 (got median={median}, "
                             f"sigma={sigma}, cap={cap})")
        if not 0 <= loss < 1:
            raise ValueError(f"loss must be in [0, 1) (got {loss})")
        self.median, self.sigma, self.cap, self.loss = median, sigma, cap, loss
        self._dist = scipy.stats.lognorm(s=sigma, scale=median)
        self._F_cap = float(self._dist.cdf(cap)) if cap > 0 else 1.0
        if self._F_cap <= 0:
            raise ValueError(f"cap = {cap} s leaves no delay below it")

    @classmethod
    def from_config(cls, params: dict[str, Any], direction: str,
                    network: dict[str, Any]) -> LogNormalLink:
        """From ``[link.params]`` and the direction's ``loss``."""
        return cls(params["median"], params["sigma"], params["cap"], network["loss"])

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Delays (s) for uniforms ``u``: the truncated law's inverse CDF."""
        return self._dist.ppf(np.asarray(u) * self._F_cap)

    def drops(self, u: np.ndarray) -> np.ndarray:
        """Dropped where u > 1 - loss, as the paper's Bernoulli model."""
        return np.asarray(u) > 1.0 - self.loss

    def __repr__(self) -> str:
        return (f"LogNormalLink(median={self.median!r}, sigma={self.sigma!r}, "
                f"cap={self.cap!r}, loss={self.loss!r})")
