"""Wire codec: round trips, strict rejection of everything else, bounded cost on garbage."""

import gc
import logging
import math
import pickle
import time
import tracemalloc

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.wire import (
    MAX_CTRL_ROWS,
    MAX_DATAGRAM,
    MAX_LOG,
    REASONS,
    ROBOT_ID_RE,
    WIRE_VERSION,
    ControlPacket,
    Decoder,
    Measurement,
    WireError,
    decode,
    encode,
)

MEAS = Measurement(
    "ugv-1", 3, 41, 1_700_000_000_000_000_000, (1.25, -0.5), 39, ((38, 7), (39, 9)), 2,
    epoch=1_770_000_000_000_000_001,
)
CTRL = ControlPacket(
    "ugv-1", 12, 41, 123_456_789, tuple((0.1 * i, -0.2 * i) for i in range(8)), 4,
    epoch=1_770_000_000_000_000_002, sensor_epoch=1_770_000_000_000_000_001,
)


def _raw(msg):
    """The decoded msgpack map of a valid message, to be tampered with."""
    return msgpack.unpackb(encode(msg))


def _reason(data, expected=None):
    with pytest.raises(WireError) as ei:
        decode(data, expected)
    assert ei.value.reason in REASONS
    return ei.value.reason


def _tampered(msg, path, value):
    """Encode msg's map with the field at path (e.g. ("p", "w")) set to value."""
    d = _raw(msg)
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return msgpack.packb(d)


# ------------------------------------------------------------------------------ strategies

robots = st.from_regex(ROBOT_ID_RE, fullmatch=True)
u63 = st.integers(0, 2**63 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False)
pairs = st.tuples(finite, finite)

measurements = st.builds(
    Measurement,
    robot=robots,
    seq=u63,
    k=u63,
    t_ns=u63,
    w=pairs,
    ack=st.integers(-1, 2**63 - 1),
    log=st.lists(st.tuples(u63, u63), max_size=MAX_LOG).map(tuple),
    dry_slots=u63,
    epoch=u63,
)


@st.composite
def controls(draw):
    N = draw(st.integers(1, 8))
    h = draw(st.integers(1, 8))
    u = tuple(draw(st.lists(pairs, min_size=h * N, max_size=h * N)))
    return ControlPacket(
        draw(robots), draw(u63), draw(u63), draw(u63), u, N, draw(u63), draw(u63)
    )


messages = st.one_of(measurements, controls())

# Arbitrary msgpack-representable values, to check decode() against well-formed but wrong input.
msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=5), children, max_size=8)
    ),
    max_leaves=30,
)


# ------------------------------------------------------------------------------ round trips


@given(messages)
def test_round_trip_preserves_every_field(msg):
    data = encode(msg)
    assert len(data) <= MAX_DATAGRAM
    back = decode(data)
    assert back == msg
    assert type(back) is type(msg)
    assert decode(data, type(msg)) == msg
    floats = back.w if isinstance(back, Measurement) else [x for row in back.u for x in row]
    assert all(type(x) is float for x in floats)


def test_epochs_travel_in_both_kinds_and_are_part_of_the_schema():
    # The sender's boot epoch is a top-level key of both kinds; a control packet also names the
    # sensor epoch it answers. Neither is optional: a message without one is rejected.
    assert decode(encode(MEAS)).epoch == MEAS.epoch
    back = decode(encode(CTRL))
    assert (back.epoch, back.sensor_epoch) == (CTRL.epoch, CTRL.sensor_epoch)
    assert _raw(MEAS)["e"] == MEAS.epoch and _raw(CTRL)["p"]["se"] == CTRL.sensor_epoch
    for msg in (MEAS, CTRL):
        d = _raw(msg)
        del d["e"]
        assert _reason(msgpack.packb(d)) == "bad_keys"
    d = _raw(CTRL)
    del d["p"]["se"]
    assert _reason(msgpack.packb(d)) == "bad_keys"
    # "se" is a control-packet key only.
    d = _raw(MEAS)
    d["p"]["se"] = 1
    assert _reason(msgpack.packb(d)) == "bad_keys"
    # Defaults keep old call sites valid: epoch 0 is a legal epoch.
    old = ControlPacket.from_array("r", 0, 0, 0, np.zeros((2, 2)), 2)
    assert (old.epoch, old.sensor_epoch) == (0, 0) and decode(encode(old)) == old
    with pytest.raises(WireError) as ei:
        encode(Measurement("r", 0, 0, 0, (0.0, 0.0), epoch=-1))
    assert ei.value.reason == "bad_field"


@given(messages)
def test_decoder_accepts_valid_messages(msg):
    dec = Decoder(expected=type(msg), robot=msg.robot)
    assert dec.decode(encode(msg)) == msg
    assert dec.accepted == 1 and dec.total_rejected == 0


def test_ints_and_lists_are_accepted_where_floats_and_tuples_are_expected():
    m = Measurement("r", 0, 0, 0, [1, 2], log=[[0, 5]])
    back = decode(encode(m))
    assert back.w == (1.0, 2.0) and all(type(x) is float for x in back.w)
    assert back.log == ((0, 5),)
    # A foreign encoder may send ints in float fields: still a valid message.
    back = decode(_tampered(CTRL, ("p", "u"), [[1, -2]] * 4))
    assert back.u == ((1.0, -2.0),) * 4 and type(back.u[0][0]) is float


def test_numpy_scalars_are_accepted_by_encode():
    m = Measurement("r", np.int64(1), np.uint32(2), np.int64(3), (np.float32(0.5), np.float64(1)))
    assert decode(encode(m)) == Measurement("r", 1, 2, 3, (0.5, 1.0))


def test_control_packet_from_and_to_numpy():
    u = np.arange(24, dtype=np.float32).reshape(12, 2) / 4
    c = ControlPacket.from_array("ugv-1", 1, 2, 3, u, 3)
    assert c.u[5] == (2.5, 2.75) and type(c.u[5][0]) is float
    back = decode(encode(c), ControlPacket)
    arr = back.array()
    assert arr.dtype == np.float64 and arr.shape == (12, 2)
    np.testing.assert_array_equal(arr, u)
    # An ndarray given directly as u is also encodable.
    assert decode(encode(ControlPacket("r", 0, 0, 0, u, 3))) == ControlPacket("r", 0, 0, 0, c.u, 3)


@pytest.mark.parametrize("shape", [(8,), (4, 3), (2, 2, 2)])
def test_from_array_rejects_wrong_shape(shape):
    with pytest.raises(WireError) as ei:
        ControlPacket.from_array("r", 0, 0, 0, np.zeros(shape), 1)
    assert ei.value.reason == "bad_size"


def test_encoding_is_compact():
    # The speed of the codec is measured in benchmarks/bench_sim.py, not asserted here.
    c = ControlPacket.from_array(
        "ugv-1", 7, 1000, 10**18, np.random.default_rng(1).normal(size=(40, 2)), 4
    )
    data = encode(c)
    assert len(data) < 900  # 40 rows * 19 bytes + header
    assert decode(data) == c


def test_largest_control_packets():
    # 1024 rows is the schema limit; small ints keep such a packet under MAX_DATAGRAM.
    data = msgpack.packb(
        {**_raw(CTRL), "p": {"u": [[0, 1]] * MAX_CTRL_ROWS, "N": 4, "se": 0}}
    )
    assert len(decode(data).u) == MAX_CTRL_ROWS
    # Full float64 rows take 19 bytes each, so ~850 rows is the practical maximum.
    rows = ((1.1, 2.2),) * 800
    assert decode(encode(ControlPacket("r", 0, 0, 0, rows, 1))).u == rows
    with pytest.raises(WireError) as ei:
        encode(ControlPacket("r", 0, 0, 0, ((1.1, 2.2),) * 900, 1))
    assert ei.value.reason == "oversize"


# ------------------------------------------------------------------------------ garbage


@given(st.binary(max_size=256))
@settings(max_examples=500)
def test_random_bytes_only_ever_raise_wire_error(data):
    try:
        decode(data)
    except WireError as exc:
        assert exc.reason in REASONS
    dec = Decoder(expected=Measurement)
    dec.decode(data)
    assert dec.accepted + dec.total_rejected == 1


@given(msgpack_values)
@settings(max_examples=300)
def test_arbitrary_msgpack_values_are_rejected_cleanly(value):
    data = msgpack.packb(value)
    try:
        decode(data)
    except WireError as exc:
        assert exc.reason in REASONS
    assert Decoder().decode(data) is None or isinstance(value, dict)


@given(messages, st.data())
@settings(max_examples=300)
def test_corrupted_valid_messages_decode_or_raise_wire_error(msg, data):
    raw = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    try:
        back = decode(bytes(raw))
    except WireError as exc:
        assert exc.reason in REASONS
    else:
        # Whatever survives corruption is still a fully valid message: it re-encodes.
        assert decode(encode(back)) == back
    Decoder().decode(bytes(raw))


@pytest.mark.parametrize("msg", [MEAS, CTRL], ids=["meas", "ctrl"])
def test_every_proper_prefix_is_truncated(msg):
    data = encode(msg)
    for n in range(len(data)):
        assert _reason(data[:n]) == "truncated", n


@pytest.mark.parametrize("msg", [MEAS, CTRL], ids=["meas", "ctrl"])
def test_trailing_bytes_are_rejected(msg):
    data = encode(msg)
    assert _reason(data + b"\x00") == "extra_data"
    assert _reason(data + data) == "extra_data"


def test_oversize_is_rejected_before_unpacking():
    assert _reason(b"\x00" * (MAX_DATAGRAM + 1)) == "oversize"
    assert _reason(bytearray(MAX_DATAGRAM + 1)) == "oversize"
    assert _reason(memoryview(encode(MEAS) + b"\x00" * MAX_DATAGRAM)) == "oversize"
    assert _reason(b"\x00" * MAX_DATAGRAM) != "oversize"


def test_bytes_like_inputs_are_accepted_and_others_rejected():
    data = encode(MEAS)
    assert decode(bytearray(data)) == MEAS
    assert decode(memoryview(data)) == MEAS
    assert _reason(data.decode("latin-1")) == "not_bytes"
    assert Decoder().decode(None) is None


@pytest.mark.parametrize(
    "data, reason",
    [
        (msgpack.packb([1, 2]), "not_map"),
        (msgpack.packb(5), "not_map"),
        (msgpack.packb("meas"), "not_map"),
        (b"\xc1", "not_msgpack"),
        (b"", "truncated"),
        (msgpack.packb({}), "bad_keys"),
    ],
)
def test_non_messages(data, reason):
    assert _reason(data) == reason


def test_nested_header_bombs_cost_little_time_and_memory():
    # A generic unpackb(max_array_len=1024) pins ~8 MB and ~4 ms on each of these.
    bomb = b"\xdc\x04\x00" * (MAX_DATAGRAM // 3)
    head = {k: v for k, v in _raw(MEAS).items() if k not in ("ts", "p")}
    top = bytes([0x80 | len(_raw(MEAS))])  # fixmap header with the right number of entries
    head = top + msgpack.packb(head)[1:]  # all the entries but two
    datagrams = [
        d[:MAX_DATAGRAM]
        for d in (
            bomb,
            top + b"\xa1v" + bomb,  # a container where a scalar belongs
            top + b"\xa1p\x84\xa1w" + bomb,  # ... where a pair belongs
            top + b"\xa1p\x82\xa1u\xdc\x04\x00" + bomb,  # ... inside u
            top + b"\xa1p\x82\xa1u\xdc\x04\x00\x92\x01" + bomb,  # ... inside a row
            head + b"\xa2ts" + bomb,  # ... after valid fields
        )
    ]
    # The thread's CPU time, not the wall clock: time this test spends preempted by the rest
    # of a loaded host is not the decoder's.
    t0 = time.thread_time()
    for data in datagrams * 20:
        assert len(data) <= MAX_DATAGRAM
        _reason(data)
    # A gross guard (over 30x above a loaded host); the bound that matters, that no
    # container is materialised, is the memory's below.
    assert time.thread_time() - t0 < 0.5
    tracemalloc.start()
    try:
        for data in datagrams:
            gc.collect()  # exceptions from earlier rounds hold frames until collected
            tracemalloc.reset_peak()
            before = tracemalloc.get_traced_memory()[0]
            _reason(data)
            grown = tracemalloc.get_traced_memory()[1] - before
            assert grown < 256_000, (data[:12], grown)
    finally:
        tracemalloc.stop()


def test_garbage_flood_is_cheap():
    rng = np.random.default_rng(7)
    junk = [rng.bytes(int(n)) for n in rng.integers(1, 1500, size=10_000)]
    dec = Decoder(expected=Measurement)
    t0 = time.thread_time()  # CPU time: a preempted test is not a slow decoder
    for i, data in enumerate(junk):
        assert dec.decode(data, now_ns=i * 1000) is None
    # A gross guard, over 10x above a loaded 2-core host (0.3 s): a decoder that goes
    # quadratic per datagram. That each rejection costs no log line is
    # test_decoder_logs_at_most_once_per_reason_per_second's.
    assert time.thread_time() - t0 < 5.0
    assert dec.total_rejected == 10_000 and dec.accepted == 0


# ------------------------------------------------------------------------------ field checks


@pytest.mark.parametrize(
    "msg, path, value, reason",
    [
        (MEAS, ("v",), "1", "bad_field"),
        (MEAS, ("v",), 1.0, "bad_field"),
        (MEAS, ("v",), [1], "bad_field"),
        (MEAS, ("t",), 1, "bad_field"),
        (MEAS, ("t",), b"meas", "bad_field"),
        (MEAS, ("id",), 5, "bad_field"),
        (MEAS, ("id",), b"ugv-1", "bad_field"),
        (MEAS, ("id",), None, "bad_field"),
        (MEAS, ("id",), "", "bad_field"),
        (MEAS, ("id",), "a" * 65, "bad_field"),
        (MEAS, ("id",), "a" * 1000, "not_msgpack"),  # over the unpacker's string limit
        (MEAS, ("id",), "ugv 1", "bad_field"),
        (MEAS, ("id",), "ugv/1", "bad_field"),
        (MEAS, ("id",), "ügv", "bad_field"),
        (MEAS, ("id",), "ugv-1\n", "bad_field"),
        (MEAS, ("seq",), -1, "bad_field"),
        (MEAS, ("seq",), 2**63, "bad_field"),
        (MEAS, ("seq",), 1.0, "bad_field"),
        (MEAS, ("seq",), "1", "bad_field"),
        (MEAS, ("seq",), None, "bad_field"),
        (MEAS, ("e",), -1, "bad_field"),
        (MEAS, ("e",), 2**63, "bad_field"),
        (MEAS, ("e",), 1.0, "bad_field"),
        (MEAS, ("e",), "1", "bad_field"),
        (CTRL, ("e",), None, "bad_field"),
        (CTRL, ("e",), -3, "bad_field"),
        (CTRL, ("p", "se"), -1, "bad_field"),
        (CTRL, ("p", "se"), 2**63, "bad_field"),
        (CTRL, ("p", "se"), 2.0, "bad_field"),
        (CTRL, ("p", "se"), [1], "bad_field"),
        (MEAS, ("k",), -1, "bad_field"),
        (MEAS, ("k",), 2.5, "bad_field"),
        (MEAS, ("k",), {}, "bad_field"),
        (MEAS, ("ts",), -5, "bad_field"),
        (MEAS, ("ts",), 2**64 - 1, "bad_field"),
        (MEAS, ("ts",), 1e9, "bad_field"),
        (MEAS, ("p",), [], "bad_field"),
        (MEAS, ("p",), "w", "bad_field"),
        (MEAS, ("p", "w"), "ab", "bad_field"),
        (MEAS, ("p", "w"), 1.0, "bad_field"),
        (MEAS, ("p", "w"), [1.0, "x"], "bad_field"),
        (MEAS, ("p", "w"), [None, 1.0], "bad_field"),
        (MEAS, ("p", "w"), [[1.0], 2.0], "bad_field"),
        (MEAS, ("p", "w"), {"r": 1.0, "l": 2.0}, "bad_field"),
        (MEAS, ("p", "ack"), -2, "bad_field"),
        (MEAS, ("p", "ack"), 1.5, "bad_field"),
        (MEAS, ("p", "ack"), None, "bad_field"),
        (MEAS, ("p", "log"), "x", "bad_field"),
        (MEAS, ("p", "log"), [1, 2], "bad_field"),
        (MEAS, ("p", "log"), [[-1, 0]], "bad_field"),
        (MEAS, ("p", "log"), [[0, -1]], "bad_field"),
        (MEAS, ("p", "log"), [[1.5, 0]], "bad_field"),
        (MEAS, ("p", "n"), -1, "bad_field"),
        (MEAS, ("p", "n"), 1.0, "bad_field"),
        (CTRL, ("p", "u"), "x", "bad_field"),
        (CTRL, ("p", "u"), [1.0, 2.0, 3.0, 4.0], "bad_field"),
        (CTRL, ("p", "u"), [[1.0, "a"]] * 4, "bad_field"),
        (CTRL, ("p", "u"), [[1.0, None]] * 4, "bad_field"),
        (CTRL, ("p", "u"), [[1.0, [2.0]]] * 4, "bad_field"),
        (CTRL, ("p", "N"), 0, "bad_field"),
        (CTRL, ("p", "N"), -4, "bad_field"),
        (CTRL, ("p", "N"), 4.0, "bad_field"),
        (CTRL, ("p", "N"), "4", "bad_field"),
    ],
)
def test_wrong_field_types_and_ranges_are_rejected(msg, path, value, reason):
    assert _reason(_tampered(msg, path, value)) == reason


def test_extension_types_are_not_values():
    assert _reason(_tampered(MEAS, ("seq",), msgpack.ExtType(1, b"x"))) == "bad_field"
    assert _reason(_tampered(MEAS, ("ts",), msgpack.Timestamp(1, 0))) == "bad_field"


BOOL_SITES = [
    (MEAS, ("v",)),
    (MEAS, ("seq",)),
    (MEAS, ("k",)),
    (MEAS, ("ts",)),
    (MEAS, ("p", "ack")),
    (MEAS, ("p", "n")),
    (CTRL, ("p", "N")),
]


@pytest.mark.parametrize("flag", [True, False])
@pytest.mark.parametrize("msg, path", BOOL_SITES)
def test_bools_are_not_ints(msg, path, flag):
    assert _reason(_tampered(msg, path, flag)) == "bad_field"


@pytest.mark.parametrize("flag", [True, False])
def test_bools_are_not_numbers_anywhere(flag):
    assert _reason(_tampered(MEAS, ("p", "log"), [[flag, 0]])) == "bad_field"
    assert _reason(_tampered(MEAS, ("p", "log"), [[0, flag]])) == "bad_field"
    assert _reason(_tampered(MEAS, ("p", "w"), [flag, 1.0])) == "bad_field"
    assert _reason(_tampered(CTRL, ("p", "u"), [[0.0, flag]] * 4)) == "bad_field"


@pytest.mark.parametrize(
    "bad",
    [
        dict(seq=True),
        dict(k=False),
        dict(t_ns=np.bool_(True)),
        dict(ack=True),
        dict(dry_slots=True),
        dict(w=(True, 0.0)),
        dict(log=((True, 1),)),
    ],
)
def test_encode_refuses_bools_too(bad):
    kw = dict(robot="r", seq=0, k=0, t_ns=0, w=(0.0, 0.0)) | bad
    with pytest.raises(WireError) as ei:
        encode(Measurement(**kw))
    assert ei.value.reason == "bad_field"


@pytest.mark.parametrize("x", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_are_rejected(x):
    assert _reason(_tampered(MEAS, ("p", "w"), [0.0, x])) == "non_finite"
    assert _reason(_tampered(MEAS, ("p", "w"), [x, 0.0])) == "non_finite"
    rows = [[0.0, 0.0]] * 8
    rows[5] = [x, 1.0]
    assert _reason(_tampered(CTRL, ("p", "u"), rows)) == "non_finite"
    with pytest.raises(WireError) as ei:
        encode(Measurement("r", 0, 0, 0, (x, 0.0)))
    assert ei.value.reason == "non_finite"
    u = np.zeros((8, 2))
    u[7, 1] = x
    with pytest.raises(WireError) as ei:
        encode(ControlPacket.from_array("r", 0, 0, 0, u, 4))
    assert ei.value.reason == "non_finite"


def test_float32_non_finite_is_rejected_too():
    # msgpack float32 (0xca) NaN, as a foreign encoder might send it.
    data = encode(Measurement("r", 0, 0, 0, (0.0, 1.0)))
    i = data.index(b"\xcb\x3f\xf0")  # the float64 1.0
    patched = data[:i] + b"\xca\x7f\xc0\x00\x00" + data[i + 9 :]
    assert len(patched) == len(data) - 4
    assert _reason(patched) == "non_finite"


@pytest.mark.parametrize(
    "msg, path, value",
    [
        (MEAS, ("p", "w"), [1.0]),
        (MEAS, ("p", "w"), [1.0, 2.0, 3.0]),
        (MEAS, ("p", "w"), []),
        (MEAS, ("p", "log"), [[1, 2, 3]]),
        (MEAS, ("p", "log"), [[1]]),
        (MEAS, ("p", "log"), [[1, 2]] * (MAX_LOG + 1)),
        (CTRL, ("p", "u"), [[1.0, 2.0, 3.0]] * 4),
        (CTRL, ("p", "u"), [[1.0]] * 4),
        (CTRL, ("p", "u"), [[1.0, 2.0]] * 3 + [[1.0, 2.0, 3.0]]),
        (CTRL, ("p", "u"), [[1.0, 2.0]] * 6),  # N = 4 does not divide 6
        (CTRL, ("p", "u"), [[1.0, 2.0]] * 2),  # fewer rows than N
        (CTRL, ("p", "u"), []),
        (CTRL, ("p", "u"), [[0, 0]] * (MAX_CTRL_ROWS + 4)),
        (CTRL, ("p", "N"), 3),
    ],
)
def test_wrong_sizes_are_rejected(msg, path, value):
    assert _reason(_tampered(msg, path, value)) == "bad_size"


def test_1025_rows_are_rejected_even_with_n_1():
    d = _raw(CTRL)
    d["p"] = {"u": [[0, 0]] * (MAX_CTRL_ROWS + 1), "N": 1, "se": 0}
    data = msgpack.packb(d)
    assert len(data) < MAX_DATAGRAM  # rejected for its row count, not its byte size
    assert _reason(data) == "bad_size"
    with pytest.raises(WireError) as ei:
        encode(ControlPacket("r", 0, 0, 0, ((0.0, 0.0),) * (MAX_CTRL_ROWS + 1), 1))
    assert ei.value.reason == "bad_size"


@pytest.mark.parametrize(
    "c",
    [
        ControlPacket("r", 0, 0, 0, ((0.0, 0.0),) * 6, 4),
        ControlPacket("r", 0, 0, 0, (), 1),
        ControlPacket("r", 0, 0, 0, ((0.0, 0.0, 0.0),), 1),
        ControlPacket("r", 0, 0, 0, ((0.0,),), 1),
    ],
)
def test_encode_refuses_wrong_sizes(c):
    with pytest.raises(WireError) as ei:
        encode(c)
    assert ei.value.reason == "bad_size"


def test_encode_refuses_wrong_sizes_in_measurements():
    for kw in (dict(w=(1.0,)), dict(w=(1.0, 2.0, 3.0)), dict(log=((1, 2),) * (MAX_LOG + 1))):
        with pytest.raises(WireError) as ei:
            encode(Measurement(**(dict(robot="r", seq=0, k=0, t_ns=0, w=(0.0, 0.0)) | kw)))
        assert ei.value.reason == "bad_size"


def test_encode_refuses_invalid_scalars():
    for kw in (
        dict(robot="has space"),
        dict(robot="-leading-dash"),
        dict(robot=".leading-dot"),
        dict(robot=""),
        dict(seq=-1),
        dict(k=2**63),
        dict(t_ns=1.5),
    ):
        with pytest.raises(WireError) as ei:
            encode(Measurement(**(dict(robot="r", seq=0, k=0, t_ns=0, w=(0.0, 0.0)) | kw)))
        assert ei.value.reason == "bad_field", kw
    with pytest.raises(WireError) as ei:
        encode({"v": 1})
    assert ei.value.reason == "bad_type"


# ------------------------------------------------------------------------------ keys, version, kind


@pytest.mark.parametrize("msg", [MEAS, CTRL], ids=["meas", "ctrl"])
def test_missing_and_extra_keys_are_rejected(msg):
    d = _raw(msg)
    for key in list(d):
        assert _reason(msgpack.packb({k: v for k, v in d.items() if k != key})) == "bad_keys", key
        assert _reason(msgpack.packb({**d, "x": 0})) == "bad_keys"
    for key in list(d["p"]):
        p = {k: v for k, v in d["p"].items() if k != key}
        assert _reason(msgpack.packb({**d, "p": p})) == "bad_keys", key
    assert _reason(msgpack.packb({**d, "p": {**d["p"], "x": 0}})) == "bad_keys"


def test_a_key_may_not_be_replaced_by_another():
    d = _raw(MEAS)
    swapped = {("xs" if k == "ts" else k): v for k, v in d.items()}
    assert _reason(msgpack.packb(swapped)) == "bad_keys"


def test_payload_keys_must_match_the_kind():
    d = _raw(MEAS)
    assert _reason(msgpack.packb({**d, "p": _raw(CTRL)["p"]})) == "bad_keys"
    mixed = {"w": [0.0, 0.0], "ack": -1, "log": [], "N": 1}
    assert _reason(msgpack.packb({**d, "p": mixed})) == "bad_keys"


def test_duplicate_and_non_string_keys_are_rejected():
    d = _raw(MEAS)
    # A map literally holding "seq" twice (and no "k"): a dict cannot express it.
    body = b"".join(msgpack.packb(k) + msgpack.packb(v) for k, v in d.items() if k != "k")
    top = bytes([0x80 | len(d)])
    dup = top + msgpack.packb("seq") + msgpack.packb(1) + body
    assert _reason(dup) == "bad_keys"
    no_str = top + msgpack.packb(1) + msgpack.packb(1) + body
    assert _reason(no_str) == "bad_keys"
    container_key = top + b"\x91\x01" + msgpack.packb(1) + body
    assert _reason(container_key) == "bad_keys"


def test_key_order_does_not_matter():
    d = _raw(CTRL)
    rev = dict(reversed(list(d.items())))
    rev["p"] = dict(reversed(list(d["p"].items())))
    assert decode(msgpack.packb(rev)) == CTRL


@pytest.mark.parametrize("v", [0, 2, WIRE_VERSION + 100])
def test_wrong_version_is_rejected(v):
    assert _reason(_tampered(MEAS, ("v",), v)) == "bad_version"


@pytest.mark.parametrize("t", ["", "MEAS", "cmd", "x" * 100])
def test_unknown_message_type_is_rejected(t):
    assert _reason(_tampered(MEAS, ("t",), t)) == "bad_type"


def test_wrong_kind_when_expected_is_given():
    assert _reason(encode(MEAS), ControlPacket) == "wrong_kind"
    assert _reason(encode(CTRL), Measurement) == "wrong_kind"
    assert decode(encode(MEAS), Measurement) == MEAS
    assert decode(encode(CTRL), None) == CTRL
    with pytest.raises(TypeError):
        decode(encode(MEAS), dict)


def test_kind_is_decided_by_t_not_by_payload_shape():
    # A ctrl payload under t="meas" is not silently taken as a control packet.
    assert _reason(_tampered(CTRL, ("t",), "meas")) == "bad_keys"


# ------------------------------------------------------------------------------ WireError


def test_wire_error_is_a_value_error_with_reason():
    with pytest.raises(ValueError) as ei:
        decode(b"\x90")
    err = ei.value
    assert isinstance(err, WireError) and err.reason == "not_map"
    assert str(err).startswith("not_map: ")
    again = pickle.loads(pickle.dumps(err))
    assert again.reason == err.reason and str(again) == str(err)


def test_error_messages_name_the_field():
    rows = [[0.0, 0.0]] * 8
    rows[6] = [0.0, "x"]
    with pytest.raises(WireError, match=r"p\.u\[6\]\[1\]"):
        decode(_tampered(CTRL, ("p", "u"), rows))
    with pytest.raises(WireError, match=r"p\.log\[0\]\[1\]"):
        decode(_tampered(MEAS, ("p", "log"), [[0, -1]]))


# ------------------------------------------------------------------------------ Decoder


def test_decoder_counts_rejections_by_reason():
    dec = Decoder(expected=Measurement, robot="ugv-1")
    other = Measurement("ugv-2", 0, 0, 0, (0.0, 0.0))
    batch = [
        encode(MEAS),
        encode(CTRL),  # wrong_kind
        encode(other),  # wrong_robot
        encode(other),
        b"\xc1",  # not_msgpack
        encode(MEAS)[:-1],  # truncated
        encode(MEAS) + b"\x00",  # extra_data
        b"\x00" * (MAX_DATAGRAM + 1),  # oversize
        _tampered(MEAS, ("seq",), True),  # bad_field
        encode(MEAS),
    ]
    out = [dec.decode(d, now_ns=i) for i, d in enumerate(batch)]
    assert out[0] == MEAS and out[-1] == MEAS and out[1:-1] == [None] * 8
    assert dec.accepted == 2
    assert dec.total_rejected == 8
    assert dec.rejected == {
        "wrong_kind": 1,
        "wrong_robot": 2,
        "not_msgpack": 1,
        "truncated": 1,
        "extra_data": 1,
        "oversize": 1,
        "bad_field": 1,
    }


def test_decoder_filters_on_robot_for_both_kinds():
    ctrl_for_2 = ControlPacket("ugv-2", *[getattr(CTRL, f) for f in ("seq", "k", "t_ns", "u", "N")])
    dec = Decoder(robot="ugv-2")
    assert dec.decode(encode(CTRL)) is None
    assert dec.decode(encode(ctrl_for_2)) == ctrl_for_2
    assert dict(dec.rejected) == {"wrong_robot": 1}


def test_decoder_rejects_bad_configuration_at_construction():
    with pytest.raises(ValueError):
        Decoder(robot="not a robot id")
    with pytest.raises(TypeError):
        Decoder(expected=int)


def test_decoder_logs_at_most_once_per_reason_per_second(caplog):
    caplog.set_level(logging.WARNING, logger="wsn_ugv.wire")
    dec = Decoder()
    for i in range(1000):
        dec.decode(b"\xc1", now_ns=i * 1_000)  # 1 ms of traffic
        dec.decode(b"\x90", now_ns=i * 1_000)
    assert dec.rejected == {"not_msgpack": 1000, "not_map": 1000}
    records = [r for r in caplog.records if r.name == "wsn_ugv.wire"]
    assert len(records) == 2
    assert all(r.levelno == logging.WARNING for r in records)
    assert "not_msgpack" in records[0].getMessage() and "not_map" in records[1].getMessage()
    caplog.clear()
    dec.decode(b"\xc1", now_ns=2_000_000_000)
    (rec,) = caplog.records
    assert "not_msgpack" in rec.getMessage() and "+999 similar suppressed" in rec.getMessage()


def test_decoder_without_time_still_counts_everything(caplog):
    caplog.set_level(logging.WARNING, logger="wsn_ugv.wire")
    dec = Decoder()
    for _ in range(100):
        assert dec.decode(b"\xc1") is None
    assert dec.rejected["not_msgpack"] == 100
    assert len(caplog.records) == 1


def test_decoder_never_raises_even_on_odd_arguments():
    dec = Decoder()
    assert dec.decode("text") is None
    assert dec.decode(12345) is None
    assert dec.decode(b"\xc1", now_ns=None) is None
    assert dec.decode(encode(MEAS), now_ns=None) == MEAS
    assert dec.rejected["not_bytes"] == 2
