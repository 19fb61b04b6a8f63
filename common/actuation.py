"""What reaches the motors: the applied-action schedule of packet-based control (section
2.2 item (vii)) and the actuator's safety rule beyond the paper (:class:`SafetyRule`,
:func:`safe_action`).

A control packet answering sample kp carries actions for the fast slots kp*N, ...,
kp*N + L - 1 (L = hN). :func:`applied_action` says what such a packet puts on the
motors at a slot. The actuator (``sensor_node.actuator_buffer``) plays it and the base
station (``base_station.station``) rebuilds from it what was applied, so both sides
agree by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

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


# ------------------------------------------------------------------------------ the watchdog


@dataclass(frozen=True)
class SafetyRule:
    """The actuator watchdog's rule, in T-slots (``[safety]`` in defaults.toml).

    The watchdog acts at the first slot at which the packet in force has been playing for
    ``open_slots`` slots with no fresh packet since (``safety.max_open_loop``), or, with
    packet-based control (``stop_when_dry``), at the first slot past the packet's last entry
    (the buffer runs dry), whichever comes first. From there it ramps the drive down linearly
    to zero over ``ramp_slots`` slots (``safety.ramp_time``) and then holds the motors braked
    until the next fresh packet. It is a function of the packet in force and the slot only, so
    the base station, which knows both from the switch log, rebuilds exactly what it did.
    """

    open_slots: int
    ramp_slots: int
    stop_when_dry: bool

    def __post_init__(self) -> None:
        if self.open_slots < 1 or self.ramp_slots < 1:
            raise ValueError("open_slots and ramp_slots must be >= 1")

    @classmethod
    def from_config(cls, cfg: dict, T: float, packet_based: bool) -> SafetyRule:
        """The rule of a configuration at the fast period T (seconds rounded to whole slots)."""
        s = cfg["safety"]
        return cls(
            open_slots=max(1, round(s["max_open_loop"] / T)),
            ramp_slots=max(1, math.ceil(s["ramp_time"] / T - 1e-9)),
            stop_when_dry=packet_based,
        )

    def trigger_slot(self, kp: int, first_slot: int, L: int, N: int) -> int:
        """The first slot at which the watchdog acts on packet ``kp`` (L entries), which
        started playing at ``first_slot``."""
        t = first_slot + self.open_slots
        if self.stop_when_dry:
            # The actuator never takes a packet that is already exhausted, so this is after
            # first_slot and the slot before it was played normally.
            t = min(t, max(kp * N + L, first_slot + 1))
        return t

    def scale(self, slot: int, trigger: int) -> float:
        """The drive scale at ``slot``: 1 before ``trigger``, then down by 1/ramp_slots per
        slot to 0 (braked)."""
        if slot < trigger:
            return 1.0
        return max(0, self.ramp_slots - (slot - trigger + 1)) / self.ramp_slots


class SafeAction(NamedTuple):
    """The action at one slot under the watchdog (:func:`safe_action`).

    Attributes
    ----------
    u : numpy.ndarray
        The voltages (2,) to play.
    entry : int or None
        The packet's entry for the slot (None: no packet).
    dry : bool
        The packet had no entry left for the slot.
    scale : float
        1 when the packet plays; < 1 when the watchdog is in control (``u`` is then the
        action of the slot before it took over, times ``scale``; 0 is the braked robot).
    """

    u: np.ndarray
    entry: int | None
    dry: bool
    scale: float


def safe_action(
    actions: np.ndarray | None,
    kp: int | None,
    first_slot: int | None,
    slot: int,
    N: int,
    dry_policy: str,
    rule: SafetyRule | None,
) -> SafeAction:
    """:func:`applied_action` under the watchdog, as a :class:`SafeAction`.

    ``scale`` < 1 means the watchdog is in control: ``u`` is then the action of the slot
    before it took over, times ``scale``, and the plant's whole drive (the input-referred
    disturbance included: the duty cycle of the motor bridge goes down) is scaled by it; 0 is
    the braked robot at rest.
    """
    u, entry, dry = applied_action(actions, kp, slot, N, dry_policy)
    if rule is None or actions is None or kp is None or first_slot is None:
        return SafeAction(u, entry, dry, 1.0)
    trigger = rule.trigger_slot(kp, first_slot, actions.shape[0], N)
    if slot < trigger:
        return SafeAction(u, entry, dry, 1.0)
    u0, _, _ = applied_action(actions, kp, trigger - 1, N, dry_policy)
    s = rule.scale(slot, trigger)
    return SafeAction(u0 * s, entry, dry, s)
