"""The token bucket of ``--max-rate`` and of the release spin (netem/bucket.py) under a fake
clock: its rate, its burst, its refill, a clock that goes backwards and a huge gap; and the
netem service refusing what exceeds --max-rate through it, with arrival times of the test's
own (no wall clock decides a count). docs/design.md "Saturation"."""

from __future__ import annotations

import asyncio
import time

import pytest

from netem.bucket import TokenBucket
from netem.delay import ShiftedExponentialDelay
from netem.engine import NetemEngine
from netem.link import Link
from netem.loss import BernoulliLoss
from netem.shell.service import RATE_BUCKET_S, NetemService

MS = 1_000_000
S = 1_000_000_000


def _passed(bucket: TokenBucket, times_ns) -> int:
    return sum(bucket.take(t) for t in times_ns)


def test_a_steady_flood_passes_the_burst_and_the_rate():
    # 2000/s for 1 s against 500/s with 25 tokens: the 25 of the burst, then one each 2 ms.
    b = TokenBucket(500.0, 25.0, 0)
    passed = _passed(b, [i * S // 2000 for i in range(2000)])
    assert passed == 25 + 500 - 1  # the last refill (at 1 s) is due after the last arrival


def test_the_rate_holds_at_the_scale_of_every_rate():
    for rate in (10.0, 500.0, 40_000.0):
        b = TokenBucket(rate, 1.0, 0)
        assert b.take(0) and not b.take(0)
        period = S / rate
        assert not b.take(int(period) - 1)  # not a whole token yet
        assert b.take(int(period) + 1)
        assert not b.take(int(period) + 2)


def test_the_burst_is_what_a_full_bucket_passes_at_one_instant():
    b = TokenBucket(500.0, 500.0 * RATE_BUCKET_S, 7 * S)
    assert _passed(b, [7 * S] * 100) == 25
    assert b.tokens == 0.0


def test_a_refusal_spends_nothing_and_tokens_accrue_between():
    b = TokenBucket(1000.0, 2.0, 0)
    assert _passed(b, [0, 0, 0]) == 2
    assert not b.take(MS // 2)  # half a token
    assert b.refill(MS // 2) == pytest.approx(0.5)
    assert b.take(MS)  # the refused one did not spend its half
    assert b.refill(MS) == pytest.approx(0.0)
    assert b.refill(10 * S) == 2.0  # never more than the burst


def test_a_cost_takes_that_many_tokens_or_none():
    # The spin's use: tokens are nanoseconds of spinning at a fifth of the wall time.
    b = TokenBucket(0.2 * S, 20 * MS, 0)
    assert b.take(0, 15 * MS)
    assert not b.take(0, 6 * MS)
    assert b.tokens == 5 * MS
    assert b.take(5 * MS, 6 * MS)  # 5 ms of wall time gave 1 ms of spin
    assert b.tokens == pytest.approx(0.0)


def test_a_clock_going_backwards_adds_nothing_and_credits_no_interval_twice():
    b = TokenBucket(1000.0, 5.0, 0)
    assert _passed(b, [10 * MS] * 5) == 5  # emptied at 10 ms
    assert not b.take(4 * MS)  # back 6 ms: nothing accrues, nothing is taken back
    assert b.tokens == 0.0
    # On again to 12 ms: the 2 ms after the latest time seen, not the 8 ms after 4 ms.
    assert _passed(b, [12 * MS] * 5) == 2
    assert not b.take(11 * MS)
    assert b.take(13 * MS)


def test_a_huge_gap_refills_the_burst_exactly():
    b = TokenBucket(500.0, 25.0, 0)
    assert _passed(b, [0] * 30) == 25
    far = 2**62
    assert _passed(b, [far] * 30) == 25
    assert _passed(b, [far + 2 * MS]) == 1


@pytest.mark.parametrize("rate, burst", [(0.0, 1.0), (-1.0, 1.0), (float("inf"), 1.0),
                                         (float("nan"), 1.0), (1.0, -1.0), (1.0, float("inf"))])
def test_a_bucket_that_cannot_work_is_refused(rate, burst):
    with pytest.raises(ValueError):
        TokenBucket(rate, burst, 0)


def test_the_service_refuses_what_exceeds_max_rate_and_counts_it():
    """The service at --max-rate 500 fed 2000 arrivals 0.5 ms apart, with stamps of the
    test's own after its start: the bucket's count, the rest to the link."""

    async def main():
        link = Link("sc", ShiftedExponentialDelay(0.0, 0.0), BernoulliLoss(0.0), 1, 0)
        svc = NetemService(NetemEngine([link]), {"sc": lambda d: None}, stall_monitor=False,
                           host_probe=False, max_rate_hz=500.0, auto_refuse=False)
        t0 = time.monotonic_ns() + S  # after the bucket was made, however slow the host
        for i in range(2000):
            svc.arrive("sc", b"x", t0 + i * S // 2000)
        refused, received = svc.refused.get("sc", 0), link.stats()["received"]
        svc.close()
        return refused, received

    refused, received = asyncio.run(main())
    want = TokenBucket(500.0, 500.0 * RATE_BUCKET_S, 0)
    passed = _passed(want, [i * S // 2000 for i in range(2000)])
    assert received == passed and refused == 2000 - passed
