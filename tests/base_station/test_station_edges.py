"""The base station at the edges its normal runs never reach, in virtual time: a sample
taken late does not tighten the time reference of ``plausible``; one far-ahead measurement
delivered twice (the network's duplication, without a key) is not a second one on its
timeline; a late measurement exactly ``filter.history`` back is re-run, one further back is
stale; the inputs expected until sample k's packet plays come from an earlier packet, never
from k's own. docs/design.md "Failure semantics", "Degradation past NT"."""

from __future__ import annotations

import numpy as np
import pytest

from base_station.inputs import ActuatorLedger
from base_station.station import BaseStation
from common.actuation import SafetyRule, applied_action
from common.wire import Measurement, encode
from tests.base_station.test_station import _system
from tests.cores import Tap

S = 1_000_000_000


@pytest.fixture
def station() -> BaseStation:
    return Tap(BaseStation(_system("d")))


def _m(st: BaseStation, k: int, t_ns: int | None = None, seq: int | None = None) -> bytes:
    P = st.N * st.system.T_ns
    return encode(Measurement("ugv1", k if seq is None else seq, k,
                              k * P if t_ns is None else t_ns, (0.1, 0.1)))


def test_a_sample_taken_late_leaves_the_time_reference_where_it_was(station):
    # Sample 1 taken 10 s late (the sensor node stalled), then an on-time one once the node
    # caught up: t0 is the smallest t_ns - kNT seen, so the late one cannot tighten it and
    # the on-time sample is plausible.
    st = station
    P = st.N * st.system.T_ns
    assert st.answer(_m(st, 0), 1)
    assert st.answer(_m(st, 1, P + 10 * S), 2)
    assert st.answer(_m(st, 60), 3)
    assert st.stats.implausible == 0 and st.committed.k == 60


def test_one_far_ahead_measurement_twice_is_not_a_timeline(station):
    # Without a key nothing refuses a duplicate (netem's duplication delivers one twice):
    # a corrupted k that arrives twice is the same measurement, not a second one on its
    # timeline, so it is refused both times and the time reference is not loosened.
    st = station
    assert st.answer(_m(st, 0), 1)
    ahead = _m(st, 300, 1 * S, seq=1)
    assert st.answer(ahead, 2) == []
    assert st.answer(ahead, 3) == []
    assert st.stats.implausible == 2 and st.committed.k == 0
    # Live traffic goes on, judged against the old reference.
    assert st.answer(_m(st, 2), 4)
    assert st.stats.implausible == 2 and st.committed.k == 2


@pytest.mark.parametrize("after, rerun", [(8, True), (9, False)])
def test_a_late_measurement_is_re_run_back_to_exactly_filter_history(station, after, rerun):
    # Sample 1 arrives after `after` later ones: with filter.history = 8 the measurement
    # right after it (sample 2, whose commit started before 1) is still held when 8 came
    # after, and gone with 9.
    st = station
    assert st.history_len == 8
    st.receive_datagram(_m(st, 0), 0)
    for k in range(2, 2 + after):
        st.receive_datagram(_m(st, k), k)
    assert st.answer(_m(st, 1), 99) == []
    assert (st.stats.out_of_order, st.stats.stale) == ((1, 0) if rerun else (0, 1))


def test_the_inputs_expected_before_a_packet_plays_are_an_earlier_packets():
    system = _system("e")
    cfg = system.cfg
    N = system.N
    led = ActuatorLedger(N, cfg["packet"]["dry_policy"],
                         SafetyRule.from_config(cfg, system.T, packet_based=True),
                         cfg["packet"]["arrival_quantile"])
    plans = {q: np.full((4 * N, 2), float(q)) + np.arange(4 * N)[:, None] for q in (1, 4, 6)}
    led.sent = dict(plans)
    # Sample 4's own packet is in `sent` (a re-run of its correction after a late one): the
    # actuator plays packet 1 until 4's arrives.
    got = led.expected(4, 3)
    want = [applied_action(plans[1], 1, 4 * N + i, N, led.dry_policy)[0] for i in range(3)]
    np.testing.assert_array_equal(got, want)
    assert led.expected(1, 3).tolist() == [[0.0, 0.0]] * 3  # nothing earlier: 0 V
    np.testing.assert_array_equal(led.expected(9, 1), [plans[6][9 * N - 6 * N]])
