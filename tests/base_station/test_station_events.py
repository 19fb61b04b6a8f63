"""The base station's typed events (common/events.py), driven with no process.

A shell writes its traces and the live view from these events alone: a step must carry the
values the station committed, a packet sent the bytes' size and seq, a refusal its reason,
and a restore from a checkpoint must neither replay old events nor lose the refusals.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from base_station.station import BaseStation
from common.auth import ChannelAuth
from common.events import (
    ControlSent,
    DHatFinal,
    InputsRebuilt,
    MissionRestarted,
    OdometryRecorded,
    Refused,
    StationStep,
)
from common.wire import ControlPacket, Decoder, Measurement, encode
from sensor_node.node import SensorNode
from tests.base_station.test_station import _system
from tests.cores import answer, sample

KEY = bytes(range(1, 33))
MS = 1_000_000


def _drain(core) -> list:
    return list(iter(core.next_event, None))


def _loop(station: BaseStation, node: SensorNode, slots: int, first: int = 0,
          sent: list | None = None) -> list:
    """Ideal network (40 ms each way): every event of the station, in order (and every
    measurement datagram into ``sent``)."""
    T = node.T_ns
    out = []
    for slot in range(first, first + slots):
        t = slot * T
        data = sample(node, t)
        node.actuate(t)
        if data is not None:
            if sent is not None:
                sent.append(data)
            for pkt in answer(station, data, t + 40 * MS):
                node.receive_datagram(pkt, t + 80 * MS)
        out += _drain(station)
    return out


def test_a_measurement_is_a_step_and_a_packet_sent_with_its_bytes():
    system = _system("e")
    st = BaseStation(system, epoch=2)
    meas = Measurement("ugv1", 0, 0, 0, (0.0, 0.0), epoch=5)
    (data,) = answer(st, encode(meas), 40 * MS)
    evs = _drain(st)
    kinds = [type(e) for e in evs]
    assert StationStep in kinds and kinds[-1] is ControlSent
    step = next(e for e in evs if isinstance(e, StationStep))
    sent = evs[-1]
    pkt = Decoder(ControlPacket).decode(data)
    assert step.k == 0 and step.sent and step.epoch == 5
    assert (sent.k, sent.seq, sent.size, sent.t_ns) == (pkt.k, pkt.seq, len(data), 40 * MS)
    assert step.pose == st.odometry[0]
    assert [e for e in evs if isinstance(e, OdometryRecorded)] == [OdometryRecorded(0, step.pose)]


def test_the_events_rebuild_what_the_station_keeps():
    """Odometry, final d-hat, steps: the stream is the station's record, once each."""
    system = _system("e")
    node, st = SensorNode(system, 3), BaseStation(system)
    evs = _loop(st, node, 200)
    st.flush_records()
    evs += _drain(st)
    odo = {e.k: e.pose for e in evs if isinstance(e, OdometryRecorded)}
    dh = [e for e in evs if isinstance(e, DHatFinal)]
    steps = [e for e in evs if isinstance(e, StationStep)]
    assert odo == st.odometry
    assert {e.slot: e.d_hat for e in dh} == st.d_hat and len(dh) == len(st.d_hat)
    # One step per measurement (an ideal network: none refused), in sample order.
    assert len(steps) == st.stats.received and [s.k for s in steps] == sorted({s.k for s in steps})
    sent = [e for e in evs if isinstance(e, ControlSent)]
    assert [e.k for e in sent] == [s.k for s in steps if s.sent]
    assert len(sent) == st.stats.sent
    # Each gap's rebuilt inputs end where the next one starts.
    rb = [e for e in evs if isinstance(e, InputsRebuilt)]
    assert len(rb) == len(steps) - 1
    for a, b in zip(rb, rb[1:], strict=False):
        assert a.first_slot + len(a.inputs) == b.first_slot
    assert st.events_dropped == 0


def test_every_refusal_is_an_event_with_the_reason_refused_counts():
    system = _system("e")
    node = SensorNode(system, 1, epoch=3, key=KEY)
    st = BaseStation(system, epoch=1, key=KEY)
    seal = ChannelAuth(KEY, "sensor").seal
    evs = _loop(st, node, 40)
    T = node.T_ns
    t = 40 * T
    # An old measurement replayed, garbage, a duplicate of the newest, a future sample.
    st.receive_datagram(seal(encode(Measurement("ugv1", 0, 0, 0, (0.0, 0.0), epoch=3))), t)
    st.receive_datagram(b"\x93\x01\x02", t)
    newest = node.seq
    fake = Measurement("ugv1", newest + 5, 10**6, t, (0.0, 0.0), epoch=3)
    st.receive_datagram(seal(encode(fake)), t)
    # A backlog: two measurements at once, only the newest answered.
    a = seal(encode(Measurement("ugv1", newest + 6, 20, 20 * 2 * T, (0.1, 0.1), epoch=3)))
    b = seal(encode(Measurement("ugv1", newest + 7, 21, 21 * 2 * T, (0.1, 0.1), epoch=3)))
    st.receive_batch([(a, t + 1), (b, t + 2)])
    evs += _drain(st)
    reasons = Counter(e.reason for e in evs if isinstance(e, Refused))
    assert reasons == Counter({r: n for r, n in st.refused().items() if n})
    assert {"replay", "implausible", "superseded"} <= set(reasons)
    assert sum(reasons.values()) >= 4


def test_a_new_sensor_epoch_restarts_the_mission_in_the_event_stream():
    system = _system("e")
    st = BaseStation(system)
    T = system.T_ns
    for k in range(3):
        st.receive_datagram(encode(Measurement("ugv1", k, k, 2 * k * T, (0.0, 0.0), epoch=1)),
                            2 * k * T + MS)
    _drain(st)
    st.receive_datagram(encode(Measurement("ugv1", 0, 0, 9 * T, (0.0, 0.0), epoch=2)), 9 * T)
    evs = _drain(st)
    assert evs[0] == MissionRestarted(9 * T, 2)
    step = next(e for e in evs if isinstance(e, StationStep))
    assert step.k == 0 and step.epoch == 2 and step.m == 0
    # A measurement of the old boot delayed in the network: refused, no mission restart.
    st.receive_datagram(encode(Measurement("ugv1", 3, 3, 6 * T, (0.0, 0.0), epoch=1)), 10 * T)
    evs = _drain(st)
    assert [type(e) for e in evs] == [Refused] and evs[0].reason == "old_epoch"


def test_a_restored_station_starts_a_fresh_event_stream_and_keeps_refusing_replays():
    system = _system("e")
    node = SensorNode(system, 1, epoch=3, key=KEY)
    st = BaseStation(system, epoch=1, key=KEY)
    sent: list[bytes] = []
    _loop(st, node, 30, sent=sent)
    snap = st.snapshot()
    st.receive_datagram(b"junk", 0)  # an event the old boot never delivered
    back = BaseStation.restore(system, snap, epoch=2, key=KEY)
    assert back.next_event() is None
    # The last measurement the old boot answered, replayed to the new one: refused.
    assert answer(back, sent[-1], 31 * node.T_ns) == []
    evs = _drain(back)
    assert [e.reason for e in evs if isinstance(e, Refused)] == ["replay"]
    assert not any(isinstance(e, StationStep | ControlSent) for e in evs)
    # And the mission goes on from the checkpoint: the next measurement is answered.
    evs = _loop(back, node, 10, first=30)
    assert any(isinstance(e, ControlSent) for e in evs)
    assert np.isfinite([e.d_hat for e in evs if isinstance(e, StationStep)]).all()


def test_the_size_sent_is_the_sealed_datagram_s():
    """The radio energy is computed from the sizes on the wire: with a key, the MAC's."""
    system = _system("e")
    st = BaseStation(system, epoch=2, key=KEY)
    seal = ChannelAuth(KEY, "sensor").seal
    (data,) = answer(st, seal(encode(Measurement("ugv1", 0, 0, 0, (0.0, 0.0)))), MS)
    (sent,) = [e for e in _drain(st) if isinstance(e, ControlSent)]
    body = ChannelAuth(KEY, "sensor").verify(data)  # the control packet as encoded
    assert sent.size == len(data) > len(body)
