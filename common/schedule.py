"""The applied-action schedule of packet-based control, section 2.2 item (vii).

A control packet answering sample kp carries actions for the fast slots kp*N, ...,
kp*N + L - 1 (L = hN). :func:`applied_action` says what such a packet puts on the
motors at a slot. The actuator (``sensor_node.actuator_buffer``) plays it and the base
station (``base_station.station``) rebuilds from it what was applied, so both sides
agree by construction.
"""

from __future__ import annotations

import numpy as np

from common.limits import MAX_LOG

#: Actuator switches kept and reported in a measurement: the wire format's bound.
LOG_LEN = MAX_LOG

DRY_POLICIES = ("hold", "zero")


def applied_action(
    actions: np.ndarray | None, kp: int | None, slot: int, N: int, dry_policy: str = "hold"
) -> tuple[np.ndarray, int | None, bool]:
    """The action that packet (kp, actions) puts on the motors at ``slot``.

    Shared by the actuator and by the base station's reconstruction of what the
    actuator applied, so that both sides agree by construction.
    """
    if actions is None or kp is None:
        return np.zeros(2), None, False
    entry = slot - kp * N
    L = actions.shape[0]
    if entry < 0:
        # A packet only ever answers a sample already taken, so this means a clock
        # mismatch; play its first entry rather than anything from the future.
        entry = 0
    if entry >= L:
        if dry_policy == "zero":
            return np.zeros(2), L - 1, True
        return actions[L - 1].copy(), L - 1, True
    return actions[entry].copy(), entry, False
