"""The station's estimation step over a gap and its counters, on the sans-IO parts: what the
TVDRKF may learn from a gap whose inputs are unknown or under the watchdog, and what a re-run
of a late measurement counts."""

from __future__ import annotations

import numpy as np
import pytest

from base_station.intermediates import AppliedInputs
from base_station.station import BaseStation
from common.wire import Measurement, encode
from tests.base_station.test_station import _system
from tests.cores import Tap


@pytest.mark.parametrize("gap, watchdog", [(True, False), (False, True), (False, False)])
def test_a_gap_of_unknown_or_watchdog_inputs_corrects_only_the_motors(gap, watchdog):
    # Unknown inputs (or the watchdog's ramp) must not be read as disturbance: the
    # correction (17) then leaves the disturbance states as predicted (20).
    planner = Tap(BaseStation(_system("e"))).planner
    kf, N = planner.kf, planner.N
    rng = np.random.default_rng(5)
    x = rng.normal(0.0, 1.0, kf.model.n)
    n = 3 * N
    u = rng.normal(0.0, 2.0, (n, 2))
    scales = np.ones(n)
    if watchdog:
        scales[-N:] = 0.5
    applied = AppliedInputs(u, gap, scales, scales < 1.0)
    y = kf.output(x) + 3.0  # far from the prediction: every state would move
    xs = planner.filter_gap(x, applied, y, n)
    pred = kf.predict(x, u, scales if watchdog else None)
    np.testing.assert_array_equal(xs[:-1], pred[:-1])
    assert (xs[-1][:2] != pred[-1][:2]).all()
    if gap or watchdog:
        np.testing.assert_array_equal(xs[-1][2:], pred[-1][2:])
    else:
        assert (xs[-1][2:] != pred[-1][2:]).any()


def test_a_late_measurement_counts_its_own_gap_once_and_no_other():
    # The actuator played packet 0 from slot 1 and nothing after it: the watchdog took
    # over. Sample 30 (its gap under the watchdog) is counted; then sample 20 arrives late:
    # its re-run counts its own gap, not sample 30's again.
    system = _system("e")
    st = Tap(BaseStation(system))
    P = system.N * system.T_ns

    def m(seq, k, log=()):
        return encode(Measurement("ugv1", seq, k, k * P, (0.5, 0.5), log=log))

    assert st.answer(m(0, 0), 1)
    st.receive_datagram(m(1, 1, ((0, 1),)), P + 1)
    st.receive_datagram(m(2, 30, ((0, 1),)), 30 * P + 1)
    assert st.stats.watchdog_gaps == 1 and st.committed.k == 30
    st.receive_datagram(m(3, 20, ((0, 1),)), 30 * P + 2)
    assert st.stats.out_of_order == 1
    assert st.stats.watchdog_gaps == 2 and st.stats.input_gaps == 0


def test_a_bounded_station_keeps_every_packet_that_can_still_start_playing():
    # With keep the station forgets old packets, but not one sent less than h + keep periods
    # ago: a packet that travelled long (or sat behind lost ones) can still start playing
    # then, and the filter must know what it played.
    system = _system("d")
    st = Tap(BaseStation(system, keep=1))
    N, P = system.N, system.N * system.T_ns

    def m(seq, k, log):
        return encode(Measurement("ugv1", seq, k, k * P, (0.5, 0.5), log=log))

    st.receive_datagram(m(0, 0, ()), 1)
    for k in range(1, 41):
        st.receive_datagram(m(k, k, ((0, 1),)), k * P + 1)
    assert 25 in st.sent
    played = 40 * N + 1
    st.receive_datagram(m(41, 41, ((0, 1), (25, played))), 41 * P + 1)
    assert st.stats.input_gaps == 0
