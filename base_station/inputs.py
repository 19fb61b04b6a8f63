"""What the base station knows of the actuator, and the inputs it rebuilds from that
(section 2.2 (ii); docs/design.md "Degradation past NT").

The actuator plays the packets the station sent, each from the slot its switch log reports
(a :class:`~common.wire.Measurement`'s ``log``), by the rule of
:func:`common.actuation.safe_action` (dry policy, safety watchdog). :class:`ActuatorLedger`
keeps the packets sent, the switches reported and the play delays seen, and rebuilds from
them the inputs applied over a gap (:meth:`ActuatorLedger.applied`, what the TVDRKF (20)
predicts with) and those expected until a new packet arrives
(:meth:`ActuatorLedger.expected`, where a plan past NT starts).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from base_station.intermediates import AppliedInputs
from base_station.play_delay import PlayDelay
from common.actuation import SafetyRule, applied_action, safe_action

__all__ = ["ActuatorLedger", "Switches"]


@dataclass
class Switches:
    """Known actuator switches: first slot -> packet kp, from the reports."""

    slots: list[int] = field(default_factory=list)
    kps: list[int] = field(default_factory=list)

    def add(self, kp: int, first: int) -> None:
        """Packet kp started playing at slot ``first`` (a later report of it wins)."""
        i = bisect.bisect_left(self.slots, first)
        if i < len(self.slots) and self.slots[i] == first:
            self.kps[i] = kp
        else:
            self.slots.insert(i, first)
            self.kps.insert(i, kp)

    def in_force(self, slot: int) -> int | None:
        """The packet playing at ``slot``, or None before the first known switch."""
        i = bisect.bisect_right(self.slots, slot) - 1
        return self.kps[i] if i >= 0 else None

    def in_force_since(self, slot: int) -> tuple[int, int] | None:
        """The packet in force at ``slot`` and the slot it started playing at."""
        i = bisect.bisect_right(self.slots, slot) - 1
        return (self.kps[i], self.slots[i]) if i >= 0 else None

    def prune(self, before_slot: int) -> None:
        """Drop switches that can no longer matter (keep the one in force at before_slot)."""
        i = bisect.bisect_right(self.slots, before_slot) - 1
        if i > 0:
            del self.slots[:i]
            del self.kps[:i]


class ActuatorLedger:
    """One mission's view of the actuator: the packets sent (``sent``: sample k -> its hN x 2
    actions), the switches the reports name (``switches``) and the sample-to-play delays
    they show (``play_delay``). ``N`` slots per sensing period; ``dry_policy`` and
    ``safety`` are the actuator's own rules (common/actuation.py)."""

    def __init__(
        self, N: int, dry_policy: str, safety: SafetyRule, arrival_quantile: float
    ) -> None:
        self.N = N
        self.dry_policy = dry_policy
        self.safety = safety
        self.sent: dict[int, np.ndarray] = {}
        self.switches = Switches()
        # Sample-to-play delays from the switch logs (the plan start past NT).
        self.play_delay = PlayDelay(arrival_quantile)

    def observe(self, log: list[tuple[int, int]], k: int) -> None:
        """The switch log of the measurement of sample k: (packet kp, first slot) pairs."""
        N = self.N
        for kp, first in log:
            # A switch can only be to a packet answering an earlier sample, played
            # from a slot after that sample and before this one.
            if kp <= k and kp * N <= first <= k * N:
                self.switches.add(kp, first)
                self.play_delay.observe(kp, first, N)

    def applied(self, s0: int, s1: int, truncated: bool) -> AppliedInputs:
        """The actuator's inputs at slots s0..s1-1, rebuilt from the reports.

        Returns :class:`AppliedInputs` (inputs, gap, scale, open_loop). ``gap`` is True when
        some slot's packet is unknown: the report was truncated (its log is bounded) or names
        a packet this station no longer has. Such slots use the station's best guess, the
        newest packet it sent for an earlier sample. Slots before any known switch had no
        packet: 0 V.
        ``scale[i]`` < 1: the actuator's safety watchdog held slot s0 + i with that drive
        scale (the same rule as the actuator's, from the packet in force and the slot it
        started at). ``open_loop[i]``: no command of this station drove that slot for the
        watchdog's open-loop time (the watchdog held it, or no packet has played yet for that
        long).
        """
        n = s1 - s0
        out = np.zeros((n, 2))
        gap = truncated
        scales = np.ones(n)
        rule = self.safety
        sent, switches, N = self.sent, self.switches, self.N
        for i, s in enumerate(range(s0, s1)):
            sw = switches.in_force_since(s)
            kp, first = sw if sw is not None else (None, None)
            if kp is not None and kp not in sent:
                gap = True
                older = [q for q in sent if q * N < s]
                kp = max(older) if older else None
            acts = sent.get(kp) if kp is not None else None
            out[i], _, _, scales[i] = safe_action(acts, kp, first, s, N, self.dry_policy, rule)
        open_loop = scales < 1.0
        if not switches.slots or switches.slots[0] >= s1:
            # No packet has played yet: from slot open_slots on, the loop has been open as long
            # as the watchdog allows.
            open_loop |= np.arange(s0, s1) >= rule.open_slots
        return AppliedInputs(out, gap, scales, open_loop)

    def expected(self, k: int, D: int) -> np.ndarray:
        """What the actuator is expected to play at slots kN..kN+D-1 until the packet for
        sample k arrives: the newest packet sent for an earlier sample (0 V if none), by
        the actuator's own rule."""
        out = np.zeros((D, 2))
        older = [q for q in self.sent if q < k]
        if not older or D <= 0:
            return out
        q = max(older)
        for i in range(D):
            out[i], _, _ = applied_action(self.sent[q], q, k * self.N + i, self.N, self.dry_policy)
        return out

    def prune(self, k: int, bound_k: int | None) -> None:
        """Forget the packets and switches no reconstruction from the commit at sample k can
        need. ``bound_k``: also a packet sent before that sample that is neither in force nor
        the newest (None: keep those)."""
        s = k * self.N
        self.switches.prune(s)
        keep = self.switches.in_force(s)
        sent = self.sent
        if bound_k is not None and len(sent) > 1:
            newest = max(sent)
            for q in [q for q in sent if q < bound_k and q not in (newest, keep)]:
                del sent[q]
        if keep is None:
            # No switch known yet: any packet sent so far may still be waiting in the
            # actuator (it shows up in the next measurement's log), so keep them all.
            return
        for q in [q for q in sent if q < keep]:
            del sent[q]
