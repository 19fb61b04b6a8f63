"""Controller-side event trigger, section 3.2, eqs. (14)-(15).

Evaluated only when a measurement reaches the base station. The new control
packet is sent (gamma_k = 1) when

    ||u-bar_(k-1) - u-hat_k||^2 > sigma_c ||u-hat_k||^2 + delta_c,          (15)

where u-bar is the first action of the last packet sent (14). The first packet is
always sent (u-bar_0 = u-hat_0).

Beyond the paper: the packet is also sent when the actuator's current packet is
``max_age`` or more sensing periods old (the base station knows which packet the
actuator plays from the measurement's report), so that the actuator's buffer of
hN future actions is refreshed before it can run dry.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from common.system import System


class ControlSignalTrigger:
    """Eqs. (14)-(15) plus a maximum packet age; ``enabled=False`` sends every time.

    The paper's :class:`common.plugins.ControllerTrigger`, entry point ``petc`` of
    ``wsn_ugv.controller_triggers``; its constants are in the config's ``[trigger]``.
    """

    #: No ``[controller_trigger.params]``: delta_c, sigma_c and max_age are in [trigger].
    PARAMS: ClassVar[dict[str, Any]] = {}

    @classmethod
    def from_config(cls, system: System, params: dict[str, Any]) -> ControlSignalTrigger:
        """The trigger (15) with the scenario's [trigger] constants (time-triggered
        scenarios send every packet)."""
        tr = system.cfg["trigger"]
        return cls(
            tr["delta_c"], tr["sigma_c"], tr["max_age"],
            enabled=system.scenario.event_triggered,
        )

    def __init__(
        self, delta: float, sigma: float, max_age: int | None = None, enabled: bool = True
    ) -> None:
        if not (delta >= 0 and sigma >= 0):
            raise ValueError(f"trigger constants must be >= 0 (delta={delta}, sigma={sigma})")
        if max_age is not None and max_age < 1:
            raise ValueError(f"max_age must be >= 1 periods (got {max_age})")
        self.delta = float(delta)
        self.sigma = float(sigma)
        self.max_age = max_age
        self.enabled = enabled
        self.u_bar: np.ndarray | None = None

    def decide(self, u_first: np.ndarray, actuator_age: int | None) -> bool:
        """gamma_k for the new packet whose first action is u_first.

        ``actuator_age`` is how many periods old the packet that the actuator is
        playing is (None when it plays none yet).
        """
        u = np.asarray(u_first, dtype=float)
        if self.u_bar is None or not self.enabled or actuator_age is None:
            send = True
        elif self.max_age is not None and actuator_age >= self.max_age:
            send = True
        else:
            diff = self.u_bar - u
            send = float(diff @ diff) > self.sigma * float(u @ u) + self.delta
        if send:
            self.u_bar = u.copy()
        return send
