"""Delays past NT at the base station: the play delay from the switch logs, the plan that
starts where it takes effect, and late measurements folded in (docs/design.md,
"Degradation past NT")."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest

from base_station.play_delay import PlayDelay
from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.system import build_system
from common.wire import ControlPacket, Decoder, Measurement, encode
from tests.cores import Tap

PERIOD_NS = 200_000_000


@functools.cache
def _system(name: str = "e", **over: object):
    cfg = load_config()
    for key, v in over.items():
        sec, leaf = key.split("__")
        cfg[sec][leaf] = v
    return build_system(resolve_scenario(cfg, name))


def _meas(k: int, w=(0.5, 0.5), log=(), ack=-1) -> bytes:
    return encode(Measurement("ugv1", k, k, k * PERIOD_NS, w, ack=ack, log=log))


def _packet(out: list[bytes]) -> np.ndarray:
    (data,) = out
    return Decoder(ControlPacket).decode(data).array()


# -- PlayDelay -----------------------------------------------------------------------------
def test_play_delay_is_first_slot_minus_kp_N_and_counts_each_packet_once():
    pd = PlayDelay(quantile=0.5, window=8)
    assert pd.slots() == 1  # nothing seen yet: the initial estimate
    pd.observe(0, 5, 2)  # packet 0 started at slot 5: 5 slots after sample 0 (slot 0)
    pd.observe(0, 5, 2)  # the next report repeats the switch in force: not a new delay
    pd.observe(3, 9, 2)  # 9 - 6 = 3
    pd.observe(2, 8, 2)  # older than one seen (an out-of-order report): ignored
    assert pd.samples == (5, 3)
    pd.observe(4, 15, 2)  # 7
    assert pd.slots() == 5  # the median of 3, 5, 7


def test_play_delay_quantile_is_an_observed_value_and_the_window_forgets():
    pd = PlayDelay(quantile=0.5, window=4)
    for kp, d in enumerate([9, 1, 1, 1, 1]):
        pd.observe(kp, kp * 2 + d, 2)
    assert pd.samples == (1, 1, 1, 1)  # the 9 has left the window
    assert pd.slots() == 1
    pd.observe(5, 10 + 9, 2)
    pd.observe(6, 12 + 8, 2)
    assert pd.samples == (1, 1, 9, 8) and pd.slots() == 8  # sorted (1, 1, 8, 9)[ceil(1.5)]


@pytest.mark.parametrize(
    "kw", [{"quantile": -0.1}, {"quantile": 1.5}, {"quantile": 0.5, "window": 0}]
)
def test_play_delay_rejects_bad_parameters(kw):
    with pytest.raises(ValueError):
        PlayDelay(**kw)


# -- the plan starts where it takes effect -------------------------------------------------
@pytest.mark.parametrize("D", [3, 5, 7])
def test_past_nt_the_plan_starts_at_the_measured_play_delay(D):
    """Packet 0 is reported to have started playing D slots after its sample. The plan for
    sample 4 then repeats, for its first D slots, what packet 0 plays there (the actuator
    plays it until the new packet arrives), and is its own from slot 4N + D on."""
    st = Tap(BaseStation(_system()))
    N = st.N
    pkt0 = _packet(st.answer(_meas(0, w=(0.0, 0.0)), 1))
    out = st.answer(_meas(4, log=((0, D),), ack=0), 4 * PERIOD_NS + 1)
    assert st.play_delay.slots() == D and st.past_nt()
    plan = _packet(out)
    np.testing.assert_array_equal(plan[:D], pkt0[4 * N : 4 * N + D])
    # From slot 4N + D on, the plan's own actions, computed from the state there.
    assert np.all(np.abs(plan[D : D + 4] - pkt0[4 * N + D : 4 * N + D + 4]).max(axis=1) > 1e-6)


def test_within_nt_or_with_plan_start_never_the_plan_starts_at_the_sample():
    N = 2
    for system, D in ((_system(), 2), (_system(packet__plan_start="never"), 5)):
        st = Tap(BaseStation(system))
        pkt0 = _packet(st.answer(_meas(0, w=(0.0, 0.0)), 1))
        plan = _packet(st.answer(_meas(4, log=((0, D),), ack=0), 4 * PERIOD_NS + 1))
        assert not np.array_equal(plan[:D], pkt0[4 * N : 4 * N + D])


# -- late measurements ---------------------------------------------------------------------
def _feed(st: BaseStation, order: list[int]) -> None:
    speeds = {0: (0.0, 0.0), 1: (0.3, 0.31), 2: (0.62, 0.6), 3: (0.78, 0.8), 4: (0.83, 0.79),
              5: (0.81, 0.86), 6: (0.8, 0.8)}
    for k in order:
        # Packet 0 started at slot 1 and is still playing (so that both orders rebuild the
        # same inputs without the packets that only one of them sent).
        log = ((0, 1),) if k > 0 else ()
        st.receive_datagram(_meas(k, w=speeds[k], log=log, ack=0 if k > 0 else -1),
                            max(order) * PERIOD_NS + k)


def test_a_late_measurement_gives_the_estimate_of_the_in_order_run():
    """Sample 4 arrives after sample 5: re-running the corrections from the commit at 3
    gives exactly what the station would have had with the two in order."""
    in_order, late, dropped = (Tap(BaseStation(_system())) for _ in range(3))
    dropped.history_len = 0
    _feed(in_order, [0, 1, 2, 3, 4, 5])
    _feed(late, [0, 1, 2, 3, 5, 4])
    _feed(dropped, [0, 1, 2, 3, 5, 4])
    assert late.stats.out_of_order == 1 and late.stats.stale == 0
    assert dropped.stats.stale == 1 and dropped.stats.out_of_order == 0
    a, b = in_order.committed, late.committed
    assert a.k == b.k == 5
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.ctrl.g1, b.ctrl.g1)
    assert (a.pose, a.progress) == (b.pose, b.progress)
    assert in_order.odometry == late.odometry and in_order.d_hat == late.d_hat
    # Dropping it (the paper's station, and this one before) leaves another estimate.
    assert np.abs(dropped.committed.x - a.x).max() > 1e-4
    # No packet answers the late measurement: the one for sample 5 is already out.
    assert late.stats.sent == late.stats.received - 1


def test_too_old_or_duplicate_measurements_are_still_stale():
    st = Tap(BaseStation(_system()))
    st.history_len = 2
    _feed(st, [0, 1, 2, 3, 4, 5, 6])
    x = st.committed.x.copy()
    _feed(st, [2])  # older than the two kept
    _feed(st, [6])  # a duplicate
    assert st.stats.stale == 2 and st.stats.out_of_order == 0
    np.testing.assert_array_equal(st.committed.x, x)


def test_without_the_filter_a_late_measurement_is_stale():
    st = Tap(BaseStation(_system("c_net")))
    _feed(st, [0, 1, 3, 2])
    assert st.stats.stale == 1 and st.stats.out_of_order == 0


def test_the_rerun_does_not_change_the_history_it_replays():
    st = Tap(BaseStation(_system()))
    _feed(st, [0, 1, 2, 3, 5])
    kept = copy.deepcopy([(m.k, b.k if b else None) for m, b in st._history])
    _feed(st, [4])
    assert [(m.k, b.k if b else None) for m, b in st._history] == kept[:4] + [(4, 3), (5, 4)]
