"""How many fast slots a control packet takes to start playing, from the switch logs.

The paper assumes tau_max < NT (section 2.1): a plan computed for sample k then starts
playing at slot kN + 1 at the latest, so computing it from slot kN on (section 2.2 (vi))
loses at most its first action. Past NT the packet starts playing several slots later,
and the actions the plan assumed for those slots were never played: the older packet's
were. To start the plan where it takes effect, the base station needs the delay from a
sample to the first play of the packet answering it, tau_sc + tau_c + tau_ca in (1)
rounded up to a slot. It needs no clock shared with the sensor node: every measurement's
switch log says at which slot each packet started playing (``first``), and the packet
answering sample kp was computed from the slot kp N, so

    D = first - kp N

is that delay in slots, on the sensor node's own clock. :class:`PlayDelay` keeps the last
``window`` of them and gives a quantile (sans-IO: no clock, no I/O).
"""

from __future__ import annotations

import math
from collections import deque


class PlayDelay:
    """Recent sample-to-first-play delays, in slots, and their ``quantile``.

    ``initial`` is the estimate before any switch has been seen: 1 slot (over a network
    a packet cannot play at its own sample's slot; within the paper's tau_max < NT most
    play at the next one).
    """

    def __init__(self, quantile: float, window: int = 32, initial: int = 1) -> None:
        if not 0.0 <= quantile <= 1.0:
            raise ValueError(f"quantile must be in [0, 1] (got {quantile})")
        if window < 1 or initial < 0:
            raise ValueError(f"window must be >= 1 and initial >= 0 (got {window}, {initial})")
        self.quantile = float(quantile)
        self.initial = int(initial)
        self.window = int(window)
        self._seen: deque[int] = deque(maxlen=window)
        self._last_kp = -1

    def observe(self, kp: int, first_slot: int, N: int) -> None:
        """A switch from a report: packet kp started playing at ``first_slot``.

        Each packet starts playing once and reports repeat switches, so only a packet
        newer than every one seen so far counts (a report that arrives out of order
        repeats older switches).
        """
        if kp <= self._last_kp:
            return
        self._last_kp = kp
        self._seen.append(max(0, int(first_slot) - int(kp) * int(N)))

    @property
    def samples(self) -> tuple[int, ...]:
        """The delays D kept, oldest first, in slots."""
        return tuple(self._seen)

    @property
    def last_kp(self) -> int:
        """The newest packet whose switch was counted (-1: none)."""
        return self._last_kp

    def restore(self, samples: list[int], last_kp: int) -> None:
        """Continue from a checkpoint's :attr:`samples` and :attr:`last_kp`."""
        self._seen.clear()
        self._seen.extend(samples)
        self._last_kp = int(last_kp)

    def slots(self) -> int:
        """The quantile of the recent delays, an observed value (the initial one if none)."""
        if not self._seen:
            return self.initial
        s = sorted(self._seen)
        return s[math.ceil(self.quantile * (len(s) - 1))]
