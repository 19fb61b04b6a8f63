"""The actuator's safety watchdog: when the commands stop, the robot stops.

Packet-based control (section 2.2 (vii)) plays a packet's h N actions open loop; the
watchdog bounds how long:

* it **acts** when no fresh control packet has arrived for ``safety.max_open_loop``, or
  (packet-based control only) when the buffer runs dry, whichever comes first;
* it **ramps** the drive down linearly to zero over ``safety.ramp_time`` from the action the
  motors held when it took over (both wheels by the same factor, so the robot slows along the
  arc it was on instead of swerving), then keeps the motors **braked**;
* it **resumes** at the next fresh packet (one the buffer accepts: newer than any it holds),
  which plays from the next slot as usual.

The node calls :meth:`SafetyWatchdog.feed` only for a packet the buffer accepted (stale,
replayed or old-epoch ones never reset the timer). The rule, :func:`common.actuation.safe_action`,
is shared with the base station, which rebuilds what the actuator applied. Sans-IO.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.actuation import SafeAction, SafetyRule, safe_action
from common.events import SafeStop, WatchdogKind, WatchdogReason


@dataclass
class SafetyWatchdog:
    """Bookkeeping around :func:`common.actuation.safe_action`: the fresh-packet timer, the
    state (``active``: the watchdog holds the actuator), the counts and the events."""

    rule: SafetyRule
    N: int
    T_ns: int
    fresh_slot: int | None = None  # the slot the newest fresh packet plays from
    fresh_ns: int | None = None  # when it arrived
    active: bool = False
    safe_stops: int = 0  # times the watchdog took over
    safe_stop_slots: int = 0  # slots under the watchdog (ramping or braked)
    events: list[SafeStop] = field(default_factory=list)  # its stops and resumes, in order

    def feed(self, next_slot: int, now_ns: int) -> None:
        """A fresh packet was accepted at ``now_ns``; it plays from ``next_slot``: restart the
        timer."""
        self.fresh_slot = next_slot
        self.fresh_ns = now_ns

    @property
    def stopped_at(self) -> int | None:
        """The slot at which the current stop began (None: the watchdog is not acting)."""
        if not self.active or not self.events or self.events[-1].kind is not WatchdogKind.STOP:
            return None
        return self.events[-1].slot

    @property
    def safe_stop_s(self) -> float:
        """Time spent under the watchdog, s."""
        return self.safe_stop_slots * self.T_ns / 1e9

    def apply(
        self,
        actions: np.ndarray | None,
        kp: int | None,
        slot: int,
        t_ns: int,
        dry_policy: str,
    ) -> SafeAction:
        """The action at ``slot`` of packet ``(kp, actions)`` under the watchdog (a
        :class:`common.actuation.SafeAction`, see :func:`common.actuation.safe_action`)."""
        act = safe_action(actions, kp, self.fresh_slot, slot, self.N, dry_policy, self.rule)
        dry = act.dry
        on = act.scale < 1.0
        if on and not self.active:
            self.safe_stops += 1
            # Which limit it was: the buffer ran dry first, or the open-loop time.
            reason = WatchdogReason.DRY if dry else WatchdogReason.OPEN_LOOP
            self.events.append(
                SafeStop(t_ns, slot, WatchdogKind.STOP, reason, self.fresh_ns)
            )
        elif self.active and not on:
            self.events.append(SafeStop(
                t_ns, slot, WatchdogKind.RESUME, WatchdogReason.FRESH_PACKET, self.fresh_ns
            ))
        self.active = on
        if on:
            self.safe_stop_slots += 1
        return act
