"""The paper's network model of one direction as a plug-in (common.plugins.LinkModel):
the shifted exponential delay (2) and the Bernoulli dropouts (3)-(4).

Kept apart from :mod:`netem.link` so that loading the configuration (which reads every
selected plug-in's schema, in every process, the robot's included) does not import
scipy.stats; the models are imported when a link is built.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from netem.delay import ShiftedExponentialDelay
    from netem.loss import BernoulliLoss

__all__ = ["PaperLinkModel"]


class PaperLinkModel:
    """The paper's network model of one direction as a :class:`common.plugins.LinkModel`:
    the shifted exponential delay (2), truncated at ``cap``, and the Bernoulli dropouts
    (3)-(4). Entry point ``shifted_exp_bernoulli`` of ``wsn_ugv.links``; its values are
    ``eta``, ``phi``, ``cap`` and ``loss`` of ``[network.sc]``/``[network.ca]`` (or the
    proxy's flags), so it has no ``[link.params]``."""

    PARAMS: ClassVar[dict[str, Any]] = {}

    def __init__(self, delay: ShiftedExponentialDelay, loss: BernoulliLoss) -> None:
        self.delay = delay
        self.loss = loss

    @classmethod
    def from_config(
        cls, params: dict[str, Any], direction: str, network: dict[str, Any]
    ) -> PaperLinkModel:
        """From the direction's ``eta``, ``phi``, ``cap`` (None: uncapped) and ``loss``."""
        from netem.delay import ShiftedExponentialDelay
        from netem.loss import BernoulliLoss

        return cls(
            ShiftedExponentialDelay(network["eta"], network["phi"], network["cap"]),
            BernoulliLoss(network["loss"]),
        )

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF of (2)."""
        return self.delay.ppf(u)

    def drops(self, u: np.ndarray) -> np.ndarray:
        """(3)-(4): True where u > 1 - p."""
        return self.loss.drops(u)
