"""The sans-IO base station wired to a sensor node over lossy, delaying links.

The wiring is the one of common/sim.py (sample, network, actuation at one instant),
re-done here so that the test can watch every reconstruction the station makes and
can inject stale and garbage datagrams.
"""

from __future__ import annotations

import functools
import heapq

import numpy as np
import pytest

from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.system import build_system
from common.wire import ControlPacket, Decoder, Measurement, encode
from netem.delay import ShiftedExponentialDelay
from netem.link import Link
from netem.loss import BernoulliLoss
from sensor_node.node import SensorNode

PRIO_SAMPLE, PRIO_NET, PRIO_ACT = 0, 1, 2


class Harness:
    """Sensor node + two links + base station in virtual time (integer ns)."""

    def __init__(self, system, seed, sc_delay=None, ca_delay=None):
        cfg = system.cfg["network"]
        self.system = system
        self.node = SensorNode(system, seed)
        self.station = BaseStation(system)

        def link(d, stream, delay):
            c = cfg[d]
            dl = delay or ShiftedExponentialDelay(c["eta"], c["phi"], c["cap"])
            return Link(d, dl, BernoulliLoss(c["loss"]), seed=seed, stream=stream)

        self.sc = link("sc", 0, sc_delay)
        self.ca = link("ca", 1, ca_delay)
        self.compute_ns = round(cfg["compute_delay"] * 1e9)
        self.q: list = []
        self.n = 0
        self.delivered_k: list[int] = []  # k of every measurement handed to the station
        self.delivered_data: list[bytes] = []
        self.calls: list = []  # every reconstruction of the applied inputs
        orig = self.station._applied_inputs

        def spy(s0, s1, truncated):
            out, gap = orig(s0, s1, truncated)
            self.calls.append((s0, s1, out.copy(), gap))
            return out, gap

        self.station._applied_inputs = spy

    def at(self, t, prio, fn):
        heapq.heappush(self.q, (t, prio, self.n, fn))
        self.n += 1

    def slot(self, t):
        data = self.node.sample(t)
        if data is not None:
            rec = self.sc.receive_datagram(data, t)
            if not rec.dropped:
                self.at(rec.t_out_ns, PRIO_NET, self.release_sc)
        self.at(t, PRIO_ACT, self.actuate)

    def actuate(self, t):
        self.node.actuate(t)
        self.at(self.node.get_timer(), PRIO_SAMPLE, self.slot)

    def release_sc(self, t):
        for _, data in self.sc.handle_timer(t):
            self.delivered_data.append(data)
            self.delivered_k.append(self.station.decoder.decode(data).k)
            for out in self.station.receive_datagram(data, t):
                self.at(t + self.compute_ns, PRIO_NET, lambda tt, out=out: self.send_ca(tt, out))

    def send_ca(self, t, data):
        rec = self.ca.receive_datagram(data, t)
        if not rec.dropped:
            self.at(rec.t_out_ns, PRIO_NET, self.release_ca)

    def release_ca(self, t):
        for _, data in self.ca.handle_timer(t):
            self.node.receive_datagram(data, t)

    def run(self, t_end_s):
        t_end = round(t_end_s * 1e9)
        self.at(0, PRIO_SAMPLE, self.slot)
        while self.q:
            t, _, _, fn = heapq.heappop(self.q)
            if t >= t_end:
                break
            fn(t)
        return self


@functools.cache
def _build(name, net):
    cfg = load_config()
    for d, loss in net:
        cfg["network"][d]["loss"] = loss
    return build_system(resolve_scenario(cfg, name))


def _system(name, **net):
    """One System per configuration: its cached filter gains are shared by the runs."""
    return _build(name, tuple(sorted(net.items())))


def _check_reconstruction(h):
    slots = h.node.slots
    n_slots, longest = 0, 0
    for s0, s1, out, gap in h.calls:
        assert not gap, f"unknown inputs in [{s0}, {s1})"
        for s in range(s0, s1):
            assert slots[s].slot == s
            np.testing.assert_array_equal(out[s - s0], slots[s].u, err_msg=f"slot {s}")
        n_slots += s1 - s0
        longest = max(longest, s1 - s0)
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
    h = Harness(_system(name, **net), seed).run(20.0)
    n_slots, longest = _check_reconstruction(h)
    N = h.system.N
    assert len(h.calls) > 30
    assert longest >= 3 * N  # measurements were lost: the gaps span several periods
    assert n_slots > 150
    # The actuator really switched packets and played more than one entry of some.
    kps = {s.kp for s in h.node.slots if s.kp is not None}
    assert len(kps) > 10
    assert max(s.entry for s in h.node.slots if s.entry is not None) >= 2 * N
    assert any(np.any(np.asarray(s.u) != 0.0) for s in h.node.slots)


def test_reconstruction_survives_reordering_in_both_directions():
    sys_ = _system("d", sc=0.2, ca=0.3)
    slow = ShiftedExponentialDelay(0.01, 0.25, 1.5)  # often longer than NT: disorder
    h = Harness(sys_, 8, sc_delay=slow, ca_delay=ShiftedExponentialDelay(0.01, 0.25, 1.5))
    h.run(20.0)
    assert h.sc.stats()["reordered"] > 5 and h.ca.stats()["reordered"] > 0
    _check_reconstruction(h)
    # Late measurements (older than one already handled) are folded in by a re-run of
    # the corrections, or ignored when older than the history; both are counted.
    newest, expect_late = -1, 0
    for k in h.delivered_k:
        if k <= newest:
            expect_late += 1
        newest = max(newest, k)
    assert expect_late > 0
    st = h.station.stats
    assert st.out_of_order > 0
    assert st.stale + st.out_of_order == expect_late
    assert st.received == len(h.delivered_k)
    assert len(h.station.steps) == len(h.delivered_k) - expect_late
    # The committed samples only ever advance.
    ks = [st.k for st in h.station.steps]
    assert ks == sorted(ks) and len(set(ks)) == len(ks)
    # And the actuator never rolled back to an older packet.
    kp_seq = [s.kp for s in h.node.slots if s.kp is not None]
    assert kp_seq == sorted(kp_seq)
    assert h.node.buffer.stale > 0




def test_first_packet_played_after_the_next_sample_is_reconstructed():
    st = BaseStation(_system("d"))
    calls = []
    orig = st._applied_inputs

    def spy(s0, s1, truncated):
        out, gap = orig(s0, s1, truncated)
        calls.append((s0, s1, out.copy(), gap))
        return out, gap

    st._applied_inputs = spy
    N = st.N
    # k = 0: the answer, packet 0, is sent.
    (d0,) = st.receive_datagram(encode(Measurement("ugv1", 0, 0, 0, (0.0, 0.0))), 10**7)
    pkt0 = Decoder(ControlPacket).decode(d0).array()
    # k = 1: packet 0 arrived between slots 1 and 2, so at the sample (slot 2, before the
    # actuation) it is still pending: acknowledged, but not yet in the switch log.
    st.receive_datagram(encode(Measurement("ugv1", 1, 1, 2 * 10**8, (0.0, 0.0), ack=0)), 2 * 10**8)
    # k = 2: packet 1 was lost; the log reports that packet 0 has played since slot 2.
    st.receive_datagram(
        encode(Measurement("ugv1", 2, 2, 4 * 10**8, (0.1, 0.1), ack=0, log=((0, 2),))),
        4 * 10**8,
    )
    s0, s1, out, gap = calls[-1]
    assert (s0, s1) == (1 * N, 2 * N)
    assert not gap and st.stats.input_gaps == 0
    np.testing.assert_array_equal(out, pkt0[s0:s1])


def test_default_scenario_d_seed_10_has_no_input_gap():
    # The shipped configuration: the first packet played (from slot 4) was already deleted.
    h = Harness(_system("d"), 10).run(20.0)
    _check_reconstruction(h)


def test_a_replayed_old_measurement_is_ignored():
    h = Harness(_system("d"), 1).run(6.0)
    st = h.station
    committed = st.committed
    n_steps, stale, sent = len(st.steps), st.stats.stale, st.stats.sent
    odo = dict(st.odometry)
    assert st.receive_datagram(h.delivered_data[3], 10**10) == []
    assert st.stats.stale == stale + 1
    assert st.committed is committed and len(st.steps) == n_steps and st.stats.sent == sent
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
    h = Harness(_system("d"), 1).run(2.0)
    st = h.station
    received, rejected, n_steps = st.stats.received, st.decoder.total_rejected, len(st.steps)
    assert st.receive_datagram(data, 3 * 10**9) == []
    assert st.decoder.total_rejected == rejected + 1
    assert st.stats.received == received and len(st.steps) == n_steps
    # A truncated valid datagram too.
    good = encode(Measurement("ugv1", 10**6, 11, 0, (0.5, 0.5), ack=-1, log=()))
    assert st.receive_datagram(good[:-3], 3 * 10**9) == []
    assert st.decoder.total_rejected == rejected + 2
    # The station still works afterwards.
    h.run(4.0)
    assert len(st.steps) > n_steps


def test_a_forged_sample_index_far_ahead_is_ignored():
    """One measurement with k near 2**63 must neither stall the station nor lock it out."""
    from common.wire import Measurement, encode

    system = _system("d")
    st = BaseStation(system)
    period = system.N * system.T_ns
    m0 = Measurement("ugv1", 0, 0, 0, (0.0, 0.0))
    assert st.receive_datagram(encode(m0), 1)
    for k in (10**12, 2**62, 5000):
        forged = Measurement("ugv1", 1, k, 0, (1.0, 1.0))
        assert st.receive_datagram(encode(forged), period) == []
    assert st.stats.implausible == 3
    real = Measurement("ugv1", 2, 1, period, (0.1, 0.1))
    assert st.receive_datagram(encode(real), period + 1)
    assert st.committed.k == 1
