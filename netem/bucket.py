"""A token bucket on a time that is passed in, sans-IO (docs/design.md, "Saturation").

The netem service refuses arrivals beyond ``--max-rate HZ`` (or the rate it found it can
hold) with one: a bucket of HZ tokens a second holding at most 50 ms of them, one token per
datagram. It also rations its release spin with one (tokens are nanoseconds of spinning,
accruing at a share of the wall time). Both are the same logic, here, under a fake clock in
the tests (tests/netem/test_rate_bucket.py); the service only passes ``now_ns`` in.
"""

from __future__ import annotations

import math

__all__ = ["TokenBucket"]


class TokenBucket:
    """Tokens accrue at ``rate_per_s`` a second of ``now_ns`` up to ``burst``; full at the
    start (``now_ns``). :meth:`take` spends ``cost`` of them if they are there.

    Time only moves forward for the bucket: a ``now_ns`` before the latest one seen (a
    stamp of another socket's batch, read after this one's) adds nothing and leaves the
    reference where it was, so no interval is credited twice and none taken back.
    """

    __slots__ = ("rate_per_s", "burst", "tokens", "_t_ns")

    def __init__(self, rate_per_s: float, burst: float, now_ns: int) -> None:
        if not (math.isfinite(rate_per_s) and rate_per_s > 0):
            raise ValueError(f"rate must be a positive number of tokens a second, got "
                             f"{rate_per_s!r}")
        if not (math.isfinite(burst) and burst >= 0):
            raise ValueError(f"burst must be a finite number >= 0, got {burst!r}")
        self.rate_per_s = float(rate_per_s)
        self.burst = float(burst)
        self.tokens = self.burst
        self._t_ns = int(now_ns)

    def refill(self, now_ns: int) -> float:
        """The tokens at ``now_ns`` (what accrued since the latest time seen, capped)."""
        dt = now_ns - self._t_ns
        if dt > 0:
            self.tokens = min(self.tokens + dt * self.rate_per_s / 1e9, self.burst)
            self._t_ns = now_ns
        return self.tokens

    def take(self, now_ns: int, cost: float = 1.0) -> bool:
        """Spend ``cost`` tokens at ``now_ns`` if the bucket holds them; False (nothing
        spent) otherwise."""
        if self.refill(now_ns) < cost:
            return False
        self.tokens -= cost
        return True
