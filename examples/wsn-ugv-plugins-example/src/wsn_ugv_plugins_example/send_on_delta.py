"""Send-on-delta (Lebesgue) sampling at the sensor: a :class:`common.plugins.SensorTrigger`.

Sample k is sent when any wheel's speed has moved more than ``delta`` (rad/s) from the
value last sent, i.e. ``max_i |y_k,i - y-bar_i| > delta`` (the paper's (13) uses the
squared Euclidean norm with a relative term instead). ``max_silent`` > 0 also sends
after that many silent periods (0: never, pure send-on-delta).

Config::

    [sensor_trigger]
    kind = "send_on_delta"
    [sensor_trigger.params]
    delta = 0.05
    max_silent = 3
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np


class SendOnDelta:
    """Send when a wheel speed changed by more than ``delta`` since the last send."""

    #: The schema and defaults of ``[sensor_trigger.params]``.
    PARAMS: ClassVar[dict[str, Any]] = {"delta": 0.05, "max_silent": 0}

    def __init__(self, delta: float, max_silent: int = 0) -> None:
        if not delta >= 0:
            raise ValueError(f"delta must be >= 0 rad/s (got {delta})")
        if max_silent < 0:
            raise ValueError(f"max_silent must be >= 0 periods (got {max_silent})")
        self.delta = float(delta)
        self.max_silent = int(max_silent)
        self.y_bar: np.ndarray | None = None
        self.k_last: int | None = None

    @classmethod
    def from_config(cls, system: Any, params: dict[str, Any]) -> SendOnDelta:  # noqa: ANN401
        """From ``[sensor_trigger.params]`` (already validated against :attr:`PARAMS`)."""
        return cls(params["delta"], params["max_silent"])

    def decide(self, k: int, y: np.ndarray, force: bool = False) -> bool:
        """Whether sample ``k`` with wheel speeds ``y`` is sent (and remembered)."""
        y = np.asarray(y, dtype=float)
        if self.y_bar is None or force:
            send = True
        elif self.max_silent and k - self.k_last >= self.max_silent:
            send = True
        else:
            send = bool(np.max(np.abs(y - self.y_bar)) > self.delta)
        if send:
            self.y_bar = y.copy()
            self.k_last = k
        return send
