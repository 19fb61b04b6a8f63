"""The base station across failures: checkpoint and restore, sensor reboots (boot epochs),
and what the actuator's watchdog did, rebuilt exactly from the reports."""

from __future__ import annotations

import numpy as np
import pytest

from base_station.station import BaseStation
from common.wire import ControlPacket, Decoder, Measurement, decode, encode
from tests.base_station.test_station import _system
from tests.cores import Tap
from tests.harness import Loop


def _meas(k: int, epoch: int, seq: int | None = None, w=(0.0, 0.0), t_ns: int | None = None):
    t = k * 200_000_000 if t_ns is None else t_ns
    return encode(Measurement("ugv1", k if seq is None else seq, k, t, w, epoch=epoch))


# ------------------------------------------------------------------------------ checkpoints

# What a station is built from (the same System on both sides) or does not checkpoint on
# purpose: its own boot epoch, the per-measurement trace (streamed by the shell), observers,
# the pacing of its log lines; the planner (base_station/planning.py) is built from the
# System and keeps nothing between measurements.
_NOT_STATE = {"system", "planner", "controller", "kf", "epoch", "_events", "_outbox",
              "_refusals"}


def _same(a, b, where: str) -> None:
    """Deep equality with numpy arrays compared exactly."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif hasattr(a, "__dict__") and not isinstance(a, type):
        assert type(a) is type(b), where
        _same(vars(a), vars(b), where)
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _assert_same_state(restored: BaseStation, orig: BaseStation) -> None:
    """Every attribute of the station's state (whatever is added later) is restored."""
    assert vars(restored).keys() == vars(orig).keys()
    for name in vars(orig):
        if name in _NOT_STATE:
            continue
        if name == "decoder":
            assert restored.decoder.rejected == orig.decoder.rejected
            assert restored.decoder.accepted == orig.decoder.accepted
            continue
        _same(getattr(restored, name), getattr(orig, name), name)


@pytest.mark.parametrize("name", ["e", "d", "c_net", "e_half"])
def test_a_checkpoint_holds_the_whole_state_at_every_instant(name):
    lp = Loop(_system(name), 6)
    for t in np.arange(0.5, 14.0, 0.7):
        lp.run(float(t))
        st = BaseStation.restore(lp.system, lp.station.snapshot(), "ugv1", epoch=9)
        _assert_same_state(st, lp.station)
        assert st.epoch == 9


@pytest.mark.parametrize("name, at_s", [("e", 6.0), ("d", 11.3), ("c_net", 7.0), ("e_half", 3.0)])
def test_a_restored_station_continues_bit_for_bit(name, at_s):
    # Record what the station received in a run; snapshot it part-way; a station restored
    # from the snapshot, fed the rest, must answer exactly what the original answered.
    lp = Loop(_system(name), 4).run(at_s)
    snap = lp.station.snapshot()
    got: list[tuple[bytes, int]] = []
    replies: list[list[bytes]] = []
    orig, orig_pull = lp.station.receive_datagram, lp.station.datagrams_to_send

    def spy(data, t):
        got.append((data, t))
        orig(data, t)

    def spy_pull(t):
        # The loop pulls the answers right after each measurement.
        out = orig_pull(t)
        replies.append([d for d, _ in out])
        return out

    lp.station.receive_datagram = spy
    lp.station.datagrams_to_send = spy_pull
    lp.run(16.0)
    assert len(got) > 10
    st = Tap(BaseStation.restore(lp.system, snap, "ugv1", epoch=5))
    for (data, t), want in zip(got, replies, strict=True):
        out = st.answer(data, t)
        # Same plans, k and seq; only the sender's boot epoch differs (a new boot).
        assert [decode(d).k for d in out] == [decode(d).k for d in want]
        for a, b in zip(out, want, strict=True):
            pa, pb = decode(a), decode(b)
            assert (pa.seq, pa.u, pa.sensor_epoch) == (pb.seq, pb.u, pb.sensor_epoch)
            assert pa.epoch == 5
    assert st.odometry == lp.station.odometry and st.d_hat == lp.station.d_hat
    assert st.stats == lp.station.stats


def test_restore_refuses_another_configuration_or_garbage():
    st = Tap(BaseStation(_system("e")))
    st.receive_datagram(_meas(0, 1), 10**7)
    snap = st.snapshot()
    with pytest.raises(ValueError, match="another configuration"):
        BaseStation.restore(_system("d"), snap)
    with pytest.raises(ValueError, match="robot"):
        BaseStation.restore(_system("e"), snap, robot="ugv2")
    for bad in (b"", b"\x00garbage", encode(Measurement("ugv1", 0, 0, 0, (0.0, 0.0)))):
        with pytest.raises(ValueError):
            BaseStation.restore(_system("e"), bad)


# ------------------------------------------------------------------------------ sensor reboots


def test_a_new_sensor_epoch_is_answered_at_once_from_a_fresh_state():
    system = _system("e")
    lp = Loop(system, 2).run(9.0)  # serving epoch 0, the robot is on its way
    st = Tap(lp.station)
    assert st.committed.k > 30 and st.sensor_epoch == 0
    # The robot reboots: its first measurement (k = 0 of epoch 9) is answered at once, and
    # with exactly what a station that never saw the old robot answers.
    first = _meas(0, 9, t_ns=9_100_000_000)
    (ans,) = st.answer(first, 9_100_000_000)
    (fresh,) = Tap(BaseStation(system)).answer(first, 9_100_000_000)
    a, b = decode(ans), decode(fresh)
    assert (a.k, a.sensor_epoch, a.u) == (0, 9, b.u)
    assert st.stats.resyncs == 1 and st.committed.k == 0
    # A late measurement of the old boot (delayed in the network) changes nothing.
    assert st.answer(_meas(46, 0, t_ns=9_150_000_000), 9_150_000_000) == []
    assert st.stats.old_epoch == 1 and st.sensor_epoch == 9 and st.committed.k == 0
    nxt = _meas(1, 9, w=(0.05, 0.05), t_ns=9_300_000_000)
    ref = Tap(BaseStation(system))
    ref.receive_datagram(first, 9_100_000_000)
    assert [decode(d).u for d in st.answer(nxt, 9_300_000_000)] == [
        decode(d).u for d in ref.answer(nxt, 9_300_000_000)
    ]


def test_the_node_rejects_control_packets_of_its_previous_boot():
    system = _system("e")
    from sensor_node.node import SensorNode

    node = Tap(SensorNode(system, seed=1, epoch=20))
    for _ in range(6):
        t = node.get_timer()
        node.sample(t)
        node.actuate(t)
    plan = np.full((node.L, 2), 9.0)
    # Answers k = 1 (a sample this boot has taken too), but computed for boot 19.
    old = ControlPacket.from_array("ugv1", 0, 1, 0, plan, node.N, epoch=3, sensor_epoch=19)
    assert node.receive(encode(old), node.get_timer() - 1) is None
    assert node.stats.control_old_epoch == 1 and node.buffer.newest_kp is None
    new = ControlPacket.from_array("ugv1", 1, 1, 0, plan, node.N, epoch=3, sensor_epoch=20)
    assert node.receive(encode(new), node.get_timer() - 1) is not None
    assert node.buffer.newest_kp == 1
    # A packet for a boot that has not happened yet is not plausible either.
    future = ControlPacket.from_array("ugv1", 2, 2, 0, plan, node.N, epoch=3, sensor_epoch=21)
    assert node.receive(encode(future), node.get_timer() - 1) is None
    assert node.stats.control_implausible == 1


# ------------------------------------------------------------------------------ the watchdog


def test_the_reconstruction_includes_what_the_watchdog_did():
    # Heavy loss: the watchdog stops the robot several times; every slot the station rebuilds
    # (without an unknown packet) equals what the actuator applied, ramps and brakes included.
    system = _system("e", sc=0.5, ca=0.9)
    lp = Loop(system, 3).run(40.0)
    assert lp.node.watchdog.safe_stops >= 2
    safe_slots = {s.slot for s in lp.slots if s.safe_stop}
    checked = checked_safe = 0
    for r in lp.rebuilds:
        if r.gap:
            continue
        for s in range(r.s0, r.s1):
            np.testing.assert_array_equal(r.u[s - r.s0], lp.slots[s].u, err_msg=f"slot {s}")
            checked += 1
            checked_safe += s in safe_slots
    assert checked > 200 and checked_safe > 50
    assert lp.station.stats.watchdog_gaps >= 2


def test_decoder_sees_the_sender_epoch_on_every_control_packet():
    st = Tap(BaseStation(_system("e"), epoch=77))
    (d,) = st.answer(_meas(0, 4), 10**7)
    pkt = Decoder(ControlPacket).decode(d)
    assert (pkt.epoch, pkt.sensor_epoch) == (77, 4)
