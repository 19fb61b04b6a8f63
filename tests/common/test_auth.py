"""Authenticated datagrams (common.auth): what an attacker on the network can and cannot do.

Every test here is about a datagram someone else made or changed: it must never reach the
control loop, and it must be counted under its own reason.
"""

from __future__ import annotations

import os

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.auth import (
    KEY_MISMATCH_AFTER,
    MIN_KEY_LEN,
    OVERHEAD,
    TAG_LEN,
    WINDOW,
    AuthDecoder,
    ChannelAuth,
    Mac,
    ReplayWindow,
    auth_status,
    parse_key,
    seal,
    verify,
)
from common.wire import ControlPacket, Decoder, Measurement, WireError, decode, encode
from tests.cores import Tap

PSK = bytes(range(32))


def meas(seq: int = 0, k: int = 0, **kw) -> Measurement:
    return Measurement("ugv1", seq, k, 10**9 + k, (1.5, -2.0), ack=k - 1, **kw)


def ctrl(seq: int = 0, k: int = 0) -> ControlPacket:
    u = np.random.default_rng(seq).normal(size=(40, 2))
    return ControlPacket.from_array("ugv1", seq, k, 10**9 + k, u, 2)


def pair() -> tuple[ChannelAuth, ChannelAuth]:
    return ChannelAuth(PSK, "sensor"), ChannelAuth(PSK, "base")


def base_decoder() -> AuthDecoder:
    return AuthDecoder(ChannelAuth(PSK, "base"), Measurement, robot="ugv1")


# -- seal / verify -------------------------------------------------------------------------


@settings(max_examples=200)
@given(st.binary(min_size=32, max_size=130), st.binary(max_size=3000))
def test_the_mac_is_hmac_sha256_truncated_to_16_bytes(key, data):
    """RFC 2104 with precomputed pads, checked against the standard library's HMAC."""
    import hmac

    assert Mac(key).tag(data) == hmac.digest(key, data, "sha256")[:16]
    assert seal(key, data)[-TAG_LEN:] == hmac.digest(key, data + b"\xc4\x10", "sha256")[:16]


@pytest.mark.parametrize("make", [meas, ctrl])
def test_a_sealed_message_is_the_message_plus_18_bytes_and_verifies(make):
    sensor, base = pair()
    msg = make(3, 7)
    raw = encode(msg)
    sender, receiver = (sensor, base) if isinstance(msg, Measurement) else (base, sensor)
    d = sender.seal(raw)
    assert len(d) == len(raw) + OVERHEAD and d.startswith(raw)
    assert receiver.verify(d) == raw
    dec = AuthDecoder(receiver, type(msg), robot="ugv1")
    assert dec.decode(d) == msg
    assert dec.accepted == 1 and dec.total_rejected == 0


def test_every_single_bit_flip_is_rejected():
    """The tag covers every byte: id, type, epoch, seq, k, timestamp, payload and the tag."""
    sensor, base = pair()
    d = sensor.seal(encode(meas(5, 9, log=((8, 16),))))
    for i in range(len(d)):
        for bit in range(8):
            bad = bytearray(d)
            bad[i] ^= 1 << bit
            with pytest.raises(WireError) as e:
                base.verify(bytes(bad))
            # Only the two trailer bytes make it look untagged; anything else is bad_mac.
            in_trailer = len(d) - OVERHEAD <= i < len(d) - TAG_LEN
            assert e.value.reason == ("unauthenticated" if in_trailer else "bad_mac")


@pytest.mark.parametrize("field", ["seq", "k", "ts", "id", "p"])
def test_changing_a_field_and_keeping_the_tag_is_bad_mac(field):
    """The attacks of issue 8 that need a field changed: seq (to pass the replay window), k
    (to be "current"), the payload (the voltages), the robot id."""
    sensor, base = pair()
    msg = ctrl(4, 11)
    d = base.seal(encode(msg))
    body = msgpack.unpackb(d[:-OVERHEAD])
    if field == "id":
        body["id"] = "ugv2"
    elif field == "p":
        body["p"]["u"][0][0] = 12.0
    else:
        body[field] += 1
    forged = msgpack.packb(body) + d[-OVERHEAD:]
    dec = AuthDecoder(sensor, ControlPacket, robot="ugv1")
    assert dec.decode(forged) is None
    assert dict(dec.rejected) == {"bad_mac": 1}


def test_the_epoch_is_covered_too():
    """Whatever fields the message has (an epoch included), all of them are under the tag."""
    sensor, base = pair()
    d = sensor.seal(encode(meas(1, 1)))
    body = msgpack.unpackb(d[:-OVERHEAD])
    body["epoch"] = 7  # a field the sender never wrote
    with pytest.raises(WireError, match="bad_mac"):
        base.verify(msgpack.packb(body) + d[-OVERHEAD:])


def test_plain_and_short_datagrams_are_unauthenticated_not_bad_mac():
    dec = base_decoder()
    raw = encode(meas())
    for d in (raw, raw[:10], b"", raw + b"\xc4\x10" + b"\x00" * 8, raw + b"\x00" * OVERHEAD):
        assert dec.decode(d) is None
    assert dict(dec.rejected) == {"unauthenticated": 5}


def test_random_tags_are_bad_mac():
    dec = base_decoder()
    raw = encode(meas())
    rng = np.random.default_rng(0)
    for _ in range(500):
        assert dec.decode(raw + b"\xc4\x10" + rng.bytes(TAG_LEN)) is None
    assert dict(dec.rejected) == {"bad_mac": 500}


def test_each_direction_has_its_own_key():
    """A measurement reflected back at the sensor node, or a control packet at the base
    station, fails the MAC: the type field is not the only defence."""
    sensor, base = pair()
    m = sensor.seal(encode(meas()))
    c = base.seal(encode(ctrl()))
    for me, d in ((sensor, m), (base, c)):
        with pytest.raises(WireError, match="bad_mac"):
            me.verify(d)
    # A message of the right type sealed with the other direction's key fails as well.
    with pytest.raises(WireError, match="bad_mac"):
        sensor.verify(sensor.seal(encode(ctrl())))


def test_another_key_is_reported_as_key_mismatch_and_clears_on_the_first_good_datagram():
    other = ChannelAuth(os.urandom(32), "sensor")
    dec = base_decoder()
    for seq in range(KEY_MISMATCH_AFTER - 1):
        dec.decode(other.seal(encode(meas(seq, seq))))
    assert not dec.key_mismatch
    dec.decode(other.seal(encode(meas(99, 99))))
    assert dec.key_mismatch and dec.status()["key_mismatch"] is True
    assert dec.status()["rejected"]["bad_mac"] == KEY_MISMATCH_AFTER
    # Forged datagrams before the peer's first one look the same; one good one clears it.
    sensor, _ = pair()
    assert dec.decode(sensor.seal(encode(meas(0, 0)))) is not None
    assert not dec.key_mismatch


def test_an_insecure_receiver_of_sealed_datagrams_reports_key_mismatch():
    sensor, _ = pair()
    dec = Decoder(Measurement, robot="ugv1")
    for seq in range(KEY_MISMATCH_AFTER):
        assert dec.decode(sensor.seal(encode(meas(seq, seq)))) is None
    status = auth_status(dec)
    assert status["enabled"] is False and status["key_mismatch"] is True


def test_oversize_is_rejected_before_the_mac():
    with pytest.raises(WireError, match="oversize"):
        verify(PSK, b"\x00" * 20000)
    with pytest.raises(WireError, match="oversize"):
        seal(PSK, b"\x00" * 16380)


# -- replay ------------------------------------------------------------------------------


def test_a_replayed_datagram_is_counted_and_not_returned():
    sensor, _ = pair()
    dec = base_decoder()
    d = sensor.seal(encode(meas(0, 0)))
    assert dec.decode(d) is not None
    for _ in range(20):  # a burst
        assert dec.decode(d) is None
    assert dict(dec.rejected) == {"replay": 20}
    assert dec.accepted == 1


def test_reordering_within_the_window_is_accepted_once():
    sensor, _ = pair()
    dec = base_decoder()
    order = [5, 1, 3, 0, 2, 4, 6, 3, 0]
    got = [dec.decode(sensor.seal(encode(meas(s, s)))) is not None for s in order]
    assert got == [True] * 7 + [False, False]
    assert dict(dec.rejected) == {"replay": 2}


def test_the_window_holds_exactly_64():
    w = ReplayWindow()
    w.update(0, 100)
    # 63 behind the newest is inside the window and new; 64 behind is outside it.
    assert w.check(0, 100 - (WINDOW - 1)) is None
    assert w.check(0, 100 - WINDOW) is not None
    w.update(0, 100 - (WINDOW - 1))
    assert w.check(0, 100 - (WINDOW - 1)) is not None
    # Slide by one: what was 63 behind is now 64 behind and stays rejected.
    w.update(0, 101)
    assert w.check(0, 100 - (WINDOW - 1)) is not None
    assert w.check(0, 101 - (WINDOW - 1)) is None
    # A jump beyond the window forgets everything older.
    w.update(0, 1000)
    assert w.check(0, 999) is None and w.check(0, 1000) is not None
    assert w.check(0, 1000 - WINDOW) is not None


def test_a_newer_epoch_resets_the_window_and_an_older_one_is_rejected():
    """A rebooted sender starts again at seq 0 in a new epoch; a datagram of the previous
    epoch (a late one, or a replay) is never accepted again."""
    sensor, _ = pair()
    dec = base_decoder()
    w = dec.window
    w.update(5, 500)
    assert w.check(6, 0) is None
    w.update(6, 0)
    for seq in (0, 500, 501, 10**6):
        assert w.check(5, seq) is not None
    assert w.check(6, 1) is None and w.check(6, 0) is not None


class _Model:
    """The window's specification, written the obvious way: a set of everything seen."""

    def __init__(self) -> None:
        self.epoch: int | None = None
        self.seen: set[int] = set()

    def accept(self, epoch: int, seq: int) -> bool:
        if self.epoch is not None and epoch < self.epoch:
            return False
        if self.epoch is None or epoch > self.epoch:
            self.epoch, self.seen = epoch, {seq}
            return True
        top = max(self.seen)
        if seq in self.seen or seq <= top - WINDOW:
            return False
        self.seen.add(seq)
        return True


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 300)), max_size=200))
def test_the_window_matches_its_specification(events):
    w, model = ReplayWindow(), _Model()
    for epoch, seq in events:
        ok = w.check(epoch, seq) is None
        assert ok == model.accept(epoch, seq), (epoch, seq)
        if ok:
            w.update(epoch, seq)


def test_the_window_is_updated_only_by_authentic_datagrams():
    """A forged datagram with a huge seq must not slide the window (it would lock out the
    real sender): the MAC is checked first."""
    sensor, _ = pair()
    dec = base_decoder()
    forged = encode(meas(10**9, 0)) + b"\xc4\x10" + b"\x00" * TAG_LEN
    assert dec.decode(forged) is None
    assert dec.window.epoch is None
    assert dec.decode(sensor.seal(encode(meas(0, 0)))) is not None


def test_a_message_that_fails_the_decoder_is_not_recorded_in_the_window():
    """Authentic bytes that break the schema (a bug at the peer) are rejected by the
    decoder's own reason and leave the window untouched."""
    sensor, _ = pair()
    dec = base_decoder()
    tree = msgpack.unpackb(encode(meas(0, 0)))
    tree["p"]["w"][0] = float("nan")
    body = msgpack.packb(tree)
    assert dec.decode(sensor.seal(body)) is None
    assert dict(dec.rejected) == {"non_finite": 1}
    assert dec.window.epoch is None and dec.authenticated == 1


# -- keys ----------------------------------------------------------------------------------


_HEXKEY = bytes(range(1, 33)).hex().encode()


def test_key_file_formats():
    key = os.urandom(32)
    assert parse_key(key.hex().encode()) == key
    assert parse_key(key.hex().upper().encode() + b"\n") == key
    assert parse_key(b"  " + key.hex().encode() + b"\r\n") == key
    raw = b"\xff" + os.urandom(40)  # raw bytes: only when the caller says so (--raw-key)
    assert parse_key(raw, raw=True) == raw
    assert parse_key(os.urandom(64).hex().encode()) != b""


@pytest.mark.parametrize(
    "data, message",
    [
        (b"", "empty"),
        (b"\n", "empty"),
        (bytes(range(16)).hex().encode(), "too short: 16 bytes"),
        (b"\xff" * 31, "not a hex key: 0xff at offset 0"),
        (b"abc", "odd number"),
        (b"0" * 5000, "not a key file"),
        # What the old format took silently as 32 raw bytes:
        (b"passwordpassword" * 2, "not a hex key: 'p' at offset 0"),
        (bytes(32), "not a hex key: 0x00 at offset 0"),
        (_HEXKEY[:10] + b"g" + _HEXKEY[11:], "not a hex key: 'g' at offset 10"),
        (_HEXKEY[:32] + b" " + _HEXKEY[32:], "not a hex key: whitespace at offset 32"),
        (b" " + _HEXKEY[:32] + b"\t" + _HEXKEY[32:] + b"\n", "whitespace at offset 33"),
        (b"00" * 32, "copies of one byte"),
    ],
)
def test_unusable_keys_are_refused_with_the_reason(data, message):
    with pytest.raises(ValueError, match=message):
        parse_key(data)


@pytest.mark.parametrize(
    "data, message",
    [(b"\xff" * 31, "raw key too short: 31 bytes"), (bytes(32), "copies of one byte")],
)
def test_raw_keys_are_checked_too(data, message):
    with pytest.raises(ValueError, match=message):
        parse_key(data, raw=True)


def test_short_keys_cannot_be_used_at_all():
    with pytest.raises(ValueError, match="too short"):
        ChannelAuth(b"x" * (MIN_KEY_LEN - 1), "sensor")


# -- the cores with a key --------------------------------------------------------------------


@pytest.fixture(scope="module")
def system_e():
    from common.config import load_config, resolve_scenario
    from common.system import build_system

    return build_system(resolve_scenario(load_config(), "e"))


def test_a_forged_control_packet_with_a_current_k_is_not_played(system_e):
    """The attack of issue 8: a well-formed control packet answering the current sample,
    sent by someone without the key (no tag, a random tag, or a replayed genuine one)."""
    from base_station.station import BaseStation
    from sensor_node.node import SensorNode

    node = Tap(SensorNode(system_e, 1, key=PSK))
    station = Tap(BaseStation(system_e, key=PSK))
    node.handle_timer(0)
    (m,) = node.last_sent
    (genuine,) = station.answer(m, 1)
    n = system_e.h * system_e.N
    evil = ControlPacket.from_array("ugv1", 0, 0, 2, np.full((n, 2), 12.0), system_e.N)
    raw = encode(evil)
    for d in (raw, raw + b"\xc4\x10" + os.urandom(TAG_LEN)):
        assert node.receive(d, 2) is None
    assert node.buffer.newest_kp is None and node.stats.control_received == 0
    assert node.receive(genuine, 3) is not None
    assert node.receive(genuine, 4) is None  # the replay
    assert node.stats.control_received == 1
    assert dict(node.decoder.rejected) == {"unauthenticated": 1, "bad_mac": 1, "replay": 1}
    # The station, for its part, never acts on a replayed measurement.
    assert station.answer(m, 5) == []
    assert station.stats.received == 1 and dict(station.decoder.rejected) == {"replay": 1}


def test_the_cores_without_a_key_speak_the_plain_format(system_e):
    from sensor_node.node import SensorNode

    node = Tap(SensorNode(system_e, 1))
    node.handle_timer(0)
    (m,) = node.last_sent
    assert decode(m) == decode(m, Measurement)


def test_virtual_time_authenticates_and_the_indexes_do_not_change(system_e):
    """The virtual runner seals every datagram (as the wall clock does); the MAC changes
    nothing the control loop computes, so Table 1 stays the same. It only makes every
    datagram 18 bytes longer, which the radio energy model counts."""
    from wsn_ugv.app.sim import VirtualRunner

    a = VirtualRunner(system_e, 3).run()
    b = VirtualRunner(system_e, 3, auth=False).run()
    assert isinstance(a.node.decoder, AuthDecoder) and isinstance(a.station.decoder, AuthDecoder)
    assert a.node.decoder.accepted > 20 and a.station.decoder.accepted > 50
    assert a.node.decoder.total_rejected == 0 and a.station.decoder.total_rejected == 0
    sa, sb = a.summary(), b.summary()
    ea, eb = sa.pop("energy"), sb.pop("energy")
    assert sa == sb
    # The radio pays for the tag: 18 bytes more per datagram (bin header + 16-byte tag).
    n_sc, n_ca = sa["packets"]["sc"]["sent"], sa["packets"]["ca"]["sent"]
    assert ea["bytes_sent"]["sc"] - eb["bytes_sent"]["sc"] == 18 * n_sc
    assert ea["bytes_sent"]["ca"] - eb["bytes_sent"]["ca"] == 18 * n_ca


def test_keys_never_go_into_a_pickle_but_the_window_does():
    """A checkpoint of the receive state (issue 8, restarts) may keep the window, never the
    key: that is read again from the key file."""
    import pickle

    with pytest.raises(TypeError, match="not picklable"):
        pickle.dumps(ChannelAuth(PSK, "base"))
    w = ReplayWindow()
    w.update(3, 70)
    w.update(3, 68)
    back = pickle.loads(pickle.dumps(w))
    assert back.state() == w.state() and back.check(3, 68) is not None
