"""The timing report's actuation section at the short budget: it runs the real sensor node
and base station and reports the lateness beside the host of the same run. Only what holds
on any host is asserted (it completes, every slot is counted, the figures are named and sit
beside a same-run host), and gross guards: the figures themselves are measurements."""

from __future__ import annotations

import pytest

from wsn_ugv.app.selftest import Context
from wsn_ugv.app.selftest.actuation import NAME, SECONDS, measure

# Gross guard on the median actuation lateness and its wake-up (us): a shell that sleeps
# 100 ms past its deadlines fails it; the product reaches tens of us here, a few ms under
# stress-ng --cpu 2 without SCHED_FIFO.
GROSS_P50_US = 50_000.0


@pytest.mark.wallclock
def test_the_actuation_section_measures_the_sensor_beside_its_host(tmp_path):
    s = measure(Context("short", tmp_path))
    print(s.to_json()["figures"], s.facts)
    assert s.error is None and s.name == NAME
    figs = {f.name: f for f in s.figures}
    assert set(figs) == {"actuation_lateness", "timer_wake", "slot_work"}
    # Every slot of the run, one lateness each (T = 0.1 s: 10 slots a second).
    n = s.facts["slots"]
    assert 0.5 * 10 * SECONDS <= n <= 10 * SECONDS + 1
    assert all(f.n == n for f in figs.values())
    # The same-run host: the probe the sensor ran beside it, read by every figure.
    assert s.host is not None and "error" not in s.host
    hp = s.host["timer_wake_us"]
    assert hp["n"] > 0 and all(f.base_p99 == hp["p99"] for f in figs.values())
    lat, wake = figs["actuation_lateness"], figs["timer_wake"]
    assert 0 <= lat.p50 <= lat.p99 <= lat.max and 0 <= wake.p50 <= wake.p99
    assert lat.p50 <= GROSS_P50_US and wake.p50 <= GROSS_P50_US
    # The report can carry it.
    assert s.to_json()["figures"][0]["name"] == "actuation_lateness"
