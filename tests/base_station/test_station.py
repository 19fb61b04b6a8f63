"""The sans-IO base station wired to a sensor node over lossy, delaying links.

The runs use the shared in-memory loop of ``tests/harness.py`` (the virtual-time
runner's wiring), which records every datagram on each link and every rebuild the
station makes of the actuator's inputs (its ``InputsRebuilt`` events), so a test can
check each rebuild against what the actuator really played, and inject stale and
garbage datagrams.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.events import InputsRebuilt
from common.system import build_system
from common.wire import ControlPacket, Decoder, Measurement, encode
from netem.delay import ShiftedExponentialDelay
from netem.link import Link
from netem.loss import BernoulliLoss
from tests.cores import Tap
from tests.harness import Loop


@functools.cache
def _build(name, net):
    cfg = load_config()
    for d, loss in net:
        cfg["network"][d]["loss"] = loss
    return build_system(resolve_scenario(cfg, name))


def _system(name, **net):
    """One System per configuration: its cached filter gains are shared by the runs."""
    return _build(name, tuple(sorted(net.items())))


def _check_reconstruction(lp):
    """Every rebuild equals what the actuator played, and the rebuilds leave no slot out.

    Returns (slots rebuilt, longest rebuild).
    """
    slots = lp.slots
    assert lp.rebuilds, "the station never rebuilt the applied inputs"
    n_slots, longest = 0, 0
    ends = {lp.rebuilds[0].s0}
    for i, r in enumerate(lp.rebuilds):
        assert not r.gap, f"unknown inputs in [{r.s0}, {r.s1})"
        # Each rebuild starts where the last one ended (at the last committed sample), or,
        # when a late measurement re-runs the corrections, where an earlier one ended.
        assert i == 0 or r.s0 == lp.rebuilds[i - 1].s1 or r.s0 in ends, r
        ends.add(r.s1)
        for s in range(r.s0, r.s1):
            assert slots[s].slot == s
            np.testing.assert_array_equal(r.u[s - r.s0], slots[s].u, err_msg=f"slot {s}")
        n_slots += r.s1 - r.s0
        longest = max(longest, r.s1 - r.s0)
    # ... up to the newest sample the station committed.
    assert lp.rebuilds[-1].s1 == lp.station.committed.k * lp.system.N
    assert lp.station.stats.input_gaps == 0
    return n_slots, longest


@pytest.mark.parametrize(
    "name, seed, net",
    [
        ("d", 1, {}),
        ("d", 2, {"sc": 0.4, "ca": 0.6}),
        ("e", 3, {"sc": 0.3, "ca": 0.5}),
    ],
)
def test_reconstruction_equals_what_the_actuator_applied(name, seed, net):
    """The filter must know what the actuator applied: every slot between received samples."""
    h = Loop(_system(name, **net), seed).run(20.0)
    n_slots, longest = _check_reconstruction(h)
    N = h.system.N
    assert len(h.rebuilds) > 30
    assert longest >= 3 * N  # measurements were lost: the gaps span several periods
    assert n_slots > 150
    # The actuator really switched packets and played more than one entry of some.
    kps = {s.kp for s in h.slots if s.kp is not None}
    assert len(kps) > 10
    assert max(s.entry for s in h.slots if s.entry is not None) >= 2 * N
    assert any(np.any(np.asarray(s.u) != 0.0) for s in h.slots)


def test_reconstruction_survives_reordering_in_both_directions():
    sys_ = _system("d", sc=0.2, ca=0.3)
    slow = ShiftedExponentialDelay(0.01, 0.25, 1.5)  # often longer than NT: disorder
    net = sys_.cfg["network"]
    h = Loop(
        sys_,
        8,
        sc_link=Link("sc", slow, BernoulliLoss(net["sc"]["loss"]), seed=8, stream=0),
        ca_link=Link("ca", ShiftedExponentialDelay(0.01, 0.25, 1.5),
                     BernoulliLoss(net["ca"]["loss"]), seed=8, stream=1),
    ).run(20.0)
    assert h.sc.stats()["reordered"] > 5 and h.ca.stats()["reordered"] > 0
    _check_reconstruction(h)
    # Late measurements (older than one already handled) are folded in by a re-run of
    # the corrections, or ignored when older than the history; both are counted.
    newest, expect_late = -1, 0
    delivered_k = h.delivered_k()
    for k in delivered_k:
        if k <= newest:
            expect_late += 1
        newest = max(newest, k)
    assert expect_late > 0
    st = h.station.stats
    assert st.out_of_order > 0
    assert st.stale + st.out_of_order == expect_late
    assert st.received == len(delivered_k)
    assert len(h.steps) == len(delivered_k) - expect_late
    # The committed samples only ever advance.
    ks = [st.k for st in h.steps]
    assert ks == sorted(ks) and len(set(ks)) == len(ks)
    # And the actuator never rolled back to an older packet.
    kp_seq = [s.kp for s in h.slots if s.kp is not None]
    assert kp_seq == sorted(kp_seq)
    assert h.node.buffer.stale > 0


def test_first_packet_played_after_the_next_sample_is_reconstructed():
    st = Tap(BaseStation(_system("d")))
    N = st.N
    # k = 0: the answer, packet 0, is sent.
    (d0,) = st.answer(encode(Measurement("ugv1", 0, 0, 0, (0.0, 0.0))), 10**7)
    pkt0 = Decoder(ControlPacket).decode(d0).array()
    # k = 1: packet 0 arrived between slots 1 and 2, so at the sample (slot 2, before the
    # actuation) it is still pending: acknowledged, but not yet in the switch log.
    st.receive_datagram(encode(Measurement("ugv1", 1, 1, 2 * 10**8, (0.0, 0.0), ack=0)), 2 * 10**8)
    # k = 2: packet 1 was lost; the log reports that packet 0 has played since slot 2.
    st.receive_datagram(
        encode(Measurement("ugv1", 2, 2, 4 * 10**8, (0.1, 0.1), ack=0, log=((0, 2),))),
        4 * 10**8,
    )
    # The station's events say what it rebuilt of the actuator's inputs.
    calls = [(e.first_slot, e.first_slot + len(e.inputs), e.inputs, e.gap)
             for e in st.events if isinstance(e, InputsRebuilt)]
    s0, s1, out, gap = calls[-1]
    assert (s0, s1) == (1 * N, 2 * N)
    assert not gap and st.stats.input_gaps == 0
    np.testing.assert_array_equal(out, pkt0[s0:s1])


def test_default_scenario_d_seed_10_rebuilds_the_first_packet_played():
    """The shipped configuration, seed 10: sample 0 is lost, and the first packet the
    actuator plays (answering sample 1) starts in the middle of the next period. The
    station must still hold that packet when the report of it arrives, and rebuild it."""
    h = Loop(_system("d"), 10).run(20.0)
    first = next(s for s in h.slots if s.kp is not None)
    assert (first.slot, first.kp, first.entry) == (4, 1, 2)
    assert np.any(np.asarray(first.u) != 0.0)
    assert h.delivered_k()[0] == 1  # sample 0 never reached the station
    _check_reconstruction(h)
    # The slots before and after the first switch were rebuilt, the first ones as 0 V.
    covered = {s for r in h.rebuilds for s in range(r.s0, r.s1)}
    assert set(range(2, 40)) <= covered
    r = next(r for r in h.rebuilds if r.s0 <= first.slot < r.s1)
    np.testing.assert_array_equal(r.u[first.slot - r.s0], first.u)
    np.testing.assert_array_equal(h.rebuilds[0].u[: first.slot - 2], 0.0)


def test_a_replayed_old_measurement_is_ignored():
    h = Loop(_system("d"), 1).run(6.0)
    st = Tap(h.station)
    committed = st.committed
    n_steps, stale, sent = len(h.steps), st.stats.stale, st.stats.sent
    odo = dict(st.odometry)
    assert st.answer(h.sc_delivered[3][1], 10**10) == []
    assert st.stats.stale == stale + 1
    assert st.committed is committed and len(h.steps) == n_steps and st.stats.sent == sent
    assert st.odometry == odo


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xc1",
        b"garbage datagram",
        bytes(range(256)),
        encode(ControlPacket("ugv1", 0, 5, 0, ((1.0, 2.0), (3.0, 4.0)), 2)),  # wrong kind
        encode(Measurement("ugv2", 0, 99, 0, (1.0, 1.0))),  # another robot
    ],
)
def test_garbage_datagrams_are_rejected_without_raising(data):
    h = Loop(_system("d"), 1).run(2.0)
    st = Tap(h.station)
    received, rejected, n_steps = st.stats.received, st.decoder.total_rejected, len(h.steps)
    assert st.answer(data, 3 * 10**9) == []
    assert st.decoder.total_rejected == rejected + 1
    assert st.stats.received == received and len(h.steps) == n_steps
    # A truncated valid datagram too.
    good = encode(Measurement("ugv1", 10**6, 11, 0, (0.5, 0.5), ack=-1, log=()))
    assert st.answer(good[:-3], 3 * 10**9) == []
    assert st.decoder.total_rejected == rejected + 2
    # The station still works afterwards.
    h.run(4.0)
    assert len(h.steps) > n_steps


def test_a_forged_sample_index_far_ahead_is_ignored():
    """One measurement with k near 2**63 must neither stall the station nor lock it out."""
    from common.wire import Measurement, encode

    system = _system("d")
    st = Tap(BaseStation(system))
    period = system.N * system.T_ns
    m0 = Measurement("ugv1", 0, 0, 0, (0.0, 0.0))
    assert st.answer(encode(m0), 1)
    for k in (10**12, 2**62, 5000):
        forged = Measurement("ugv1", 1, k, 0, (1.0, 1.0))
        assert st.answer(encode(forged), period) == []
    assert st.stats.implausible == 3
    real = Measurement("ugv1", 2, 1, period, (0.1, 0.1))
    assert st.answer(encode(real), period + 1)
    assert st.committed.k == 1
    # A wheel speed no motor of this plant reaches (a corrupted float) is refused too.
    w_top = system.cfg["plant"]["K"] * system.cfg["plant"]["u_max"]
    for w in ((4.6e18, 0.1), (0.1, -5 * w_top)):
        bad = Measurement("ugv1", 3, 2, 2 * period, w)
        assert st.answer(encode(bad), 2 * period + 1) == []
    assert st.stats.implausible == 5 and st.committed.k == 1
    ok = Measurement("ugv1", 4, 2, 2 * period, (1.2 * w_top, 0.1))
    assert st.answer(encode(ok), 2 * period + 2)
    assert st.committed.k == 2
