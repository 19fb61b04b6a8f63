"""The actuator's packet buffer, section 2.2 item (vii) (packet-based control).

A control packet answering sample kp carries actions for the fast slots
kp*N, kp*N + 1, ..., kp*N + L - 1 (L = hN). The actuator plays them under ZOH at
the instants kNT + lT. Rules:

* at each slot the actuator plays the newest packet it holds, entry slot - kp*N;
* a packet that arrives between two slots takes effect at the next slot;
* a newer packet replaces the current one; an older (or equal) one is discarded,
  so a reordered network never rolls the actuator back;
* **when the buffer runs dry** (slot past the packet's last entry) the actuator
  keeps holding the last entry, i.e. ZOH simply continues (``dry_policy="hold"``),
  and counts the slot as dry; ``dry_policy="zero"`` applies 0 V instead, a safe stop.
  Before any packet has arrived it applies 0 V.

It keeps a log of its switches (kp, first slot played) so that the sensor can
tell the base station exactly what was applied (see :class:`ActuatorBuffer.report_log`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from common.actuation import LOG_LEN, applied_action


@dataclass(frozen=True)
class Applied:
    """What the actuator did at one slot."""

    slot: int
    u: np.ndarray
    kp: int | None
    entry: int | None
    dry: bool
    scale: float = 1.0  # the watchdog's drive scale (1: not in control; 0: braked)
    safe: bool = False  # the safety watchdog holds the actuator (sensor_node/watchdog.py)


class ActuatorBuffer:
    """Holds the newest control packet and plays it slot by slot."""

    def __init__(
        self, N: int, u_max: float, dry_policy: str = "hold", log_len: int = LOG_LEN
    ) -> None:
        if dry_policy not in ("hold", "zero"):
            raise ValueError(f"dry_policy must be 'hold' or 'zero' (got {dry_policy!r})")
        self.N = int(N)
        self.u_max = float(u_max)
        self.dry_policy = dry_policy
        self._pending: tuple[int, np.ndarray] | None = None
        self.kp: int | None = None
        self.actions: np.ndarray | None = None
        self.log: deque[tuple[int, int]] = deque(maxlen=log_len)
        self.accepted = 0
        self.stale = 0
        self.dry_slots = 0
        self.superseded = 0

    @property
    def newest_kp(self) -> int | None:
        """The sample index of the newest packet accepted (pending or playing), or None."""
        if self._pending is not None:
            return self._pending[0]
        return self.kp

    def offer(self, kp: int, actions: np.ndarray) -> bool:
        """A packet arrived. Returns False (and discards it) if it is not newer."""
        newest = self.newest_kp
        if newest is not None and kp <= newest:
            self.stale += 1
            return False
        a = np.clip(np.asarray(actions, dtype=float), -self.u_max, self.u_max)
        if self._pending is not None:
            # Two packets between slots: the older one never played.
            self.superseded += 1
        self._pending = (kp, a)
        self.accepted += 1
        return True

    def act(self, slot: int) -> Applied:
        """The action to hold from this slot to the next (ZOH)."""
        if self._pending is not None:
            self.kp, self.actions = self._pending
            self._pending = None
            self.log.append((self.kp, slot))
        u, entry, dry = applied_action(self.actions, self.kp, slot, self.N, self.dry_policy)
        if dry:
            self.dry_slots += 1
        return Applied(slot=slot, u=u, kp=self.kp, entry=entry, dry=dry)

    def report_log(
        self, since_slot: int, before_slot: int | None = None
    ) -> tuple[tuple[int, int], ...]:
        """Switches with since_slot <= first slot (< before_slot), plus the one in force at
        since_slot.

        With the one in force included, the base station can reconstruct every slot from
        since_slot on without any other knowledge.
        """
        out: list[tuple[int, int]] = []
        for kp, first in reversed(self.log):
            if before_slot is not None and first >= before_slot:
                continue
            out.append((kp, first))
            if first <= since_slot:
                break
        out.reverse()
        return tuple(out)
