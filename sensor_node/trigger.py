"""Periodic event trigger at the sensor node, section 3.2, eqs. (12)-(13).

Evaluated every NT. The measurement y_k is sent (beta_k = 1) when

    ||y-bar_(k-1) - y_k||^2 > sigma_s ||y_k||^2 + delta_s,                 (13)

with y-bar the last sent measurement (12). Sample 0 is always sent (y-bar_0 = y_0).

Beyond the paper, and as periodic event-triggered designs usually have, the
trigger also fires when ``max_silent`` periods have passed since the last send:
with sigma_s = 0 the threshold is absolute, so on a straight segment (constant
wheel speeds) the sensor could otherwise stay silent for longer than a control
packet's hN actions last, and the actuator would run dry.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from common.system import System


class PeriodicOutputTrigger:
    """Eqs. (12)-(13) plus a maximum silent interval; ``enabled=False`` sends every sample.

    The paper's :class:`common.plugins.SensorTrigger`, entry point ``petc`` of
    ``wsn_ugv.sensor_triggers``; its constants are in the config's ``[trigger]``.
    """

    #: No ``[sensor_trigger.params]``: delta_s, sigma_s and max_silent are in [trigger].
    PARAMS: ClassVar[dict[str, Any]] = {}

    @classmethod
    def from_config(cls, system: System, params: dict[str, Any]) -> PeriodicOutputTrigger:
        """The trigger (13) with the scenario's [trigger] constants (time-triggered
        scenarios send every sample)."""
        tr = system.cfg["trigger"]
        return cls(
            tr["delta_s"], tr["sigma_s"], tr["max_silent"],
            enabled=system.scenario.event_triggered,
        )

    def __init__(
        self, delta: float, sigma: float, max_silent: int | None = None, enabled: bool = True
    ) -> None:
        if not (delta >= 0 and sigma >= 0):
            raise ValueError(f"trigger constants must be >= 0 (delta={delta}, sigma={sigma})")
        if max_silent is not None and max_silent < 1:
            raise ValueError(f"max_silent must be >= 1 periods (got {max_silent})")
        self.delta = float(delta)
        self.sigma = float(sigma)
        self.max_silent = max_silent
        self.enabled = enabled
        self.y_bar: np.ndarray | None = None
        self.k_last: int | None = None

    def decide(self, k: int, y: np.ndarray, force: bool = False) -> bool:
        """beta_k for sample k with measurement y; updates y-bar as (12) says.

        ``force`` sends regardless (the node uses it while it has no control packet
        yet: a robot at rest would otherwise stay silent for max_silent periods).
        """
        y = np.asarray(y, dtype=float)
        if self.y_bar is None or not self.enabled or force:
            send = True
        elif self.max_silent is not None and k - self.k_last >= self.max_silent:
            send = True
        else:
            diff = self.y_bar - y
            send = float(diff @ diff) > self.sigma * float(y @ y) + self.delta
        if send:
            self.y_bar = y.copy()
            self.k_last = k
        return send
