"""Property-based fuzzing of the wire decoder and of the MAC verify path (issue 8, item 4).

Hypothesis generates valid messages (:mod:`common.wire`) and mutates them: bit flips, byte
overwrites, truncations, insertions, deletions, duplicated slices, splices of two messages,
msgpack type swaps (a field replaced by a value of another type, a key renamed, dropped or
added), containers of another length, and ints re-encoded in a wider msgpack format. Each
mutant goes through

* :func:`common.wire.decode`, which must raise nothing but :class:`WireError` (with a
  reason of :data:`common.wire.REASONS`), and must accept a mutant only if it is a valid
  message: :func:`common.wire.encode` (an independent validator) re-encodes what was
  decoded, and the mutant's generic msgpack content equals that of the re-encoding
  (nothing added, dropped or changed on the way);
* :class:`common.auth.AuthDecoder`, on the same mutation applied to the sealed datagram:
  it never raises, counts every rejection under a known reason, and accepts only the
  untouched sealed datagram (a mutant that differs by any bit is never accepted).

:func:`linearity` measures the decoder's time against the input length for adversarial
families of inputs (valid packets up to MAX_DATAGRAM, a NaN in the last row, random bytes,
nested-header bombs, junk after a valid message...) and fits ``t = a + b L``.

Run ``python -m tests.fuzz.wire_fuzz --examples 100000`` (or ``benchmarks/fuzz_wire.py``);
``tests/fuzz/test_wire_fuzz.py`` runs a short version in the suite.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import os
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import msgpack
import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from common.auth import AUTH_REASONS, AuthDecoder, ChannelAuth
from common.limits import MAX_DATAGRAM, MAX_LOG, ROBOT_ID_RE
from common.wire import REASONS, ControlPacket, Measurement, WireError, decode, encode

PSK = bytes(range(100, 132))
SENSOR, BASE = ChannelAuth(PSK, "sensor"), ChannelAuth(PSK, "base")
ALL_REASONS = REASONS | AUTH_REASONS

# ------------------------------------------------------------------------------ strategies

robots = st.from_regex(ROBOT_ID_RE, fullmatch=True)
u63 = st.integers(0, 2**63 - 1)
small = st.integers(0, 300)
ints = st.one_of(small, u63)
finite = st.floats(allow_nan=False, allow_infinity=False)
pairs = st.tuples(finite, finite)
#: Floats that stress an encoding: signed zero, subnormals, extremes, float32 boundaries.
special = st.sampled_from(
    [
        0.0,
        -0.0,
        5e-324,
        -5e-324,
        1.7976931348623157e308,
        -1.7976931348623157e308,
        3.4028234663852886e38,
        1.401298464324817e-45,
        1.0,
        -12.0,
        12.0,
        2.0**53,
        1e-300,
    ]
)


def _has(cls: type, name: str) -> bool:
    return any(f.name == name for f in fields(cls))


def _epoch_kw(draw: st.DrawFn, cls: type) -> dict[str, int]:
    # Messages get a boot epoch in issue 8 (item 2); fuzz it when the codec has one.
    return {"epoch": draw(ints)} if _has(cls, "epoch") else {}


@st.composite
def measurements(draw: st.DrawFn) -> Measurement:
    return Measurement(
        draw(robots),
        draw(ints),
        draw(ints),
        draw(ints),
        draw(pairs),
        draw(st.integers(-1, 300) | u63),
        tuple(draw(st.lists(st.tuples(ints, ints), max_size=MAX_LOG))),
        draw(ints),
        **_epoch_kw(draw, Measurement),
    )


@st.composite
def controls(draw: st.DrawFn) -> ControlPacket:
    N = draw(st.integers(1, 4))
    h = draw(st.integers(1, 20))
    # The bulk of the rows from a drawn seed (drawing 160 floats one by one is what made
    # the fuzzer slow), a few drawn values placed among them.
    rng = np.random.default_rng(draw(st.integers(0, 2**32)))
    u = (rng.normal(scale=draw(st.sampled_from([1.0, 12.0, 1e30])), size=(h * N, 2))).tolist()
    for x in draw(st.lists(st.tuples(special | finite, st.integers(0, 2 * h * N - 1)), max_size=4)):
        u[x[1] // 2][x[1] % 2] = x[0]
    u = tuple(map(tuple, u))
    return ControlPacket(
        draw(robots), draw(ints), draw(ints), draw(ints), u, N, **_epoch_kw(draw, ControlPacket)
    )


messages = st.one_of(measurements(), controls())

# Values of every msgpack type, for type swaps.
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**64 - 1),
    st.floats(),
    st.floats(width=32),
    st.text(max_size=70),
    st.binary(max_size=20),
)
values = st.recursive(
    scalars,
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=4),
    max_leaves=8,
)

# ------------------------------------------------------------------------------ mutations

FLOAT_EDGES = [math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308, True, 0]
INT_EDGES = [-1, 0, 1, 2**63 - 1, 2**63, 2**64 - 1, -(2**63), False, 1.0]
STR_EDGES = ["", "a" * 64, "a" * 65, "ugv 1", "ugv1/x", "-ugv", "meas", "ctrl", "\u00e9"]


def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (keys and indexes) to a node of a generic msgpack value."""
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, prefix + (i,))
    return out


def _get(obj: Any, path: tuple) -> Any:
    for p in path:
        obj = obj[p]
    return obj


STRUCTURAL_OPS = (
    "swap",
    "boundary",
    "boundary",
    "boundary",
    "rename",
    "drop",
    "add",
    "grow",
    "shrink",
    "wide_int",
)


def mutate_tree(
    data: bytes,
    pick: Callable[[Sequence[Any]], Any],
    value: Callable[[], Any],
    name: Callable[[], str],
) -> tuple[str, bytes]:
    """A msgpack-level mutation of a valid message: a type swap, a value at the edge of its
    type's range, a key renamed, dropped or added, a container grown or shrunk, an int
    written in a wider format. ``pick``/``value``/``name`` make the choices (hypothesis
    draws in :func:`structural`, a seeded generator in :func:`random_structural`)."""
    tree = msgpack.unpackb(data, raw=False, strict_map_key=False)
    paths = _paths(tree)
    path = pick(paths)
    op = pick(STRUCTURAL_OPS)
    if op == "boundary":
        # A dictionary of values at the schema's edges (as a fuzzer's token dictionary):
        # the leaf keeps its place, only its value moves to an edge of its type's range.
        leaves = [p for p in paths if p and not isinstance(_get(tree, p), dict | list)]
        if not leaves:
            return "none", data
        p = pick(leaves)
        v = _get(tree, p)
        if isinstance(v, float):
            edge = pick(FLOAT_EDGES)
        elif isinstance(v, bool) or not isinstance(v, int | str):
            edge = pick(INT_EDGES + STR_EDGES)
        elif isinstance(v, int):
            edge = pick(INT_EDGES)
        else:
            edge = pick(STR_EDGES)
        _get(tree, p[:-1])[p[-1]] = edge
        return "boundary", msgpack.packb(tree)
    if op == "wide_int":
        # The same message with one int written as uint64/int64 (msgpack allows any width):
        # the decoder must still accept it, and decode the same value.
        ints_at = [p for p in paths if p and type(_get(tree, p)) is int]
        if not ints_at:
            return "none", data
        p = pick(ints_at)
        v = _get(tree, p)
        marker = f"\x00wide{len(p)}\x00"
        _get(tree, p[:-1])[p[-1]] = marker
        wide = (b"\xcf" + struct.pack(">Q", v)) if v >= 0 else (b"\xd3" + struct.pack(">q", v))
        return "wide_int", msgpack.packb(tree).replace(msgpack.packb(marker), wide, 1)
    if not path:
        return "swap_root", msgpack.packb(value())
    parent, key = _get(tree, path[:-1]), path[-1]
    if op == "swap":
        parent[key] = value()
    elif op == "rename" and isinstance(parent, dict):
        parent[name()] = parent.pop(key)
    elif op == "drop":
        del parent[key]
    elif op == "add" and isinstance(parent, dict):
        parent[name()] = value()
    elif op == "add":
        parent.insert(key, value())
    elif op in ("grow", "shrink") and isinstance(parent[key], list | dict):
        node = parent[key]
        if op == "grow":
            if isinstance(node, list):
                node.extend(node[:1] * pick((1, 2, 3)) or [0])
            else:
                node[name()] = 0
        elif node:
            if isinstance(node, list):
                node.pop()
            else:
                node.pop(next(iter(node)))
    else:
        parent[key] = value()
    return op, msgpack.packb(tree)


@st.composite
def structural(draw: st.DrawFn, data: bytes) -> tuple[str, bytes]:
    """:func:`mutate_tree` with hypothesis making the choices."""
    return mutate_tree(
        data,
        lambda xs: draw(st.sampled_from(xs)),
        lambda: draw(values),
        lambda: draw(st.text(max_size=4)),
    )


_KEYS = ("v", "t", "id", "seq", "k", "ts", "p", "w", "ack", "log", "n", "u", "N", "epoch", "")


def _rng_value(rng: np.random.Generator, depth: int = 0) -> Any:
    kind = int(rng.integers(0, 9 if depth < 2 else 7))
    if kind == 0:
        return None
    if kind == 1:
        return bool(rng.integers(0, 2))
    if kind == 2:
        return INT_EDGES[int(rng.integers(0, len(INT_EDGES)))]
    if kind == 3:
        return int(rng.integers(-(2**62), 2**62))
    if kind == 4:
        return FLOAT_EDGES[int(rng.integers(0, len(FLOAT_EDGES)))]
    if kind == 5:
        return STR_EDGES[int(rng.integers(0, len(STR_EDGES)))]
    if kind == 6:
        return rng.bytes(int(rng.integers(0, 20)))
    if kind == 7:
        return [_rng_value(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
    return {
        _KEYS[int(rng.integers(0, len(_KEYS)))]: _rng_value(rng, depth + 1)
        for _ in range(int(rng.integers(0, 4)))
    }


def random_structural(data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """:func:`mutate_tree` with a seeded generator making the choices (the bulk)."""
    return mutate_tree(
        data,
        lambda xs: xs[int(rng.integers(0, len(xs)))],
        lambda: _rng_value(rng),
        lambda: _KEYS[int(rng.integers(0, len(_KEYS)))],
    )


@st.composite
def byte_mutations(draw: st.DrawFn, other: bytes) -> list[tuple[str, tuple]]:
    """A list of 1-4 byte-level operations (applied by :func:`apply_bytes`)."""
    ops = []
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(BYTE_OPS))
        a, b = draw(st.integers(0, 2**16)), draw(st.integers(0, 2**16))
        if kind == "flip":
            ops.append((kind, (a, draw(st.integers(0, 7)))))
        elif kind == "set":
            ops.append((kind, (a, draw(st.integers(0, 255)))))
        elif kind == "insert":
            ops.append((kind, (a, draw(st.binary(min_size=1, max_size=8)))))
        elif kind == "splice":
            ops.append((kind, (a, b, other)))
        else:
            ops.append((kind, (a, b)))
    return ops


BYTE_OPS = ("flip", "set", "truncate", "insert", "delete", "dup", "splice")


def random_ops(rng: np.random.Generator, other: bytes) -> list[tuple[str, tuple]]:
    """The same operations as :func:`byte_mutations`, drawn by a seeded generator: the
    cheap bulk of the inputs (hypothesis draws the first mutant of each example)."""
    ops = []
    for _ in range(int(rng.integers(1, 5))):
        kind = BYTE_OPS[int(rng.integers(0, len(BYTE_OPS)))]
        a, b = int(rng.integers(0, 2**16)), int(rng.integers(0, 2**16))
        if kind == "flip":
            ops.append((kind, (a, int(rng.integers(0, 8)))))
        elif kind == "set":
            ops.append((kind, (a, int(rng.integers(0, 256)))))
        elif kind == "insert":
            ops.append((kind, (a, rng.bytes(int(rng.integers(1, 9))))))
        elif kind == "splice":
            ops.append((kind, (a, b, other)))
        else:
            ops.append((kind, (a, b)))
    return ops


def apply_bytes(data: bytes, ops: list[tuple[str, tuple]]) -> bytes:
    d = bytearray(data)
    for kind, args in ops:
        n = len(d)
        if kind == "flip" and n:
            d[args[0] % n] ^= 1 << args[1]
        elif kind == "set" and n:
            d[args[0] % n] = args[1]
        elif kind == "truncate":
            del d[args[0] % (n + 1) :]
        elif kind == "insert":
            i = args[0] % (n + 1)
            d[i:i] = args[1]
        elif kind == "delete" and n:
            i = args[0] % n
            del d[i : i + 1 + args[1] % 16]
        elif kind == "dup" and n:
            i = args[0] % n
            d[i:i] = d[i : i + 1 + args[1] % 32]
        elif kind == "splice":
            other = args[2]
            d = d[: args[0] % (n + 1)] + bytearray(other[args[1] % (len(other) + 1) :])
    return bytes(d)


# ------------------------------------------------------------------------------ the oracle


def _same(got: Any, want: Any) -> bool:
    """Whether the mutant's generic msgpack content ``got`` says what the re-encoding
    ``want`` says: the same keys, lengths, strings and ints; where ``want`` has a float,
    ``got`` may have an int (the codec accepts ints in float fields, from foreign encoders,
    tests/common/test_wire.py) and it must be that float once converted."""
    if isinstance(want, float):
        return type(got) in (int, float) and float(got) == want
    if isinstance(want, dict):
        return (
            isinstance(got, dict)
            and got.keys() == want.keys()
            and all(_same(got[k], want[k]) for k in want)
        )
    if isinstance(want, list | tuple):
        return (
            isinstance(got, list | tuple)
            and len(got) == len(want)
            and all(_same(g, w) for g, w in zip(got, want, strict=True))
        )
    return type(got) is type(want) and got == want


@dataclass
class Tally:
    inputs: int = 0
    accepted: int = 0
    auth_inputs: int = 0
    auth_accepted: int = 0
    reasons: collections.Counter = field(default_factory=collections.Counter)
    auth_reasons: collections.Counter = field(default_factory=collections.Counter)
    ops: collections.Counter = field(default_factory=collections.Counter)


def check_plain(mutant: bytes, tally: Tally) -> None:
    """decode() raises only WireError; whatever it accepts is a valid message, unchanged."""
    tally.inputs += 1
    try:
        msg = decode(mutant)
    except WireError as e:
        assert e.reason in REASONS, e.reason
        tally.reasons[e.reason] += 1
        return
    tally.accepted += 1
    again = encode(msg)  # raises if any field breaks the schema
    assert decode(again) == msg
    got = msgpack.unpackb(mutant, raw=False, strict_map_key=False)
    want = msgpack.unpackb(again, raw=False, strict_map_key=False)
    assert _same(got, want), (got, want)


def check_auth(genuine: tuple[bytes, ...], mutant: bytes, cls: type, tally: Tally) -> None:
    """The authenticated path never raises and accepts only a datagram that was sealed by
    the key's owner (``genuine``: the datagrams sealed in this example)."""
    tally.auth_inputs += 1
    receiver = BASE if cls is Measurement else SENSOR
    dec = AuthDecoder(receiver, cls)
    out = dec.decode(mutant)
    assert dec.accepted + dec.total_rejected == 1
    assert "internal" not in dec.rejected, dec.rejected
    assert set(dec.rejected) <= ALL_REASONS, dec.rejected
    if out is not None:
        tally.auth_accepted += 1
        assert mutant in genuine, "a modified datagram passed the MAC"
    else:
        tally.auth_reasons.update(dec.rejected)
        # A genuine datagram of the wrong kind (a splice can yield the other message whole)
        # is rejected by the MAC too, as the other direction's key sealed it.
        assert mutant != genuine[0]


#: Extra mutants per example and path, from a seeded generator (see :func:`random_ops`).
BULK = 9


def make_test(examples: int, tally: Tally, seed: int | None = None, bulk: int = BULK) -> Any:
    """The hypothesis test (``examples`` generated messages; of each, ``1 + bulk`` mutants
    through the plain decoder and as many through the authenticated path); call it to run."""

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=seed is not None,
        phases=[Phase.generate, Phase.shrink],
        suppress_health_check=list(HealthCheck),
    )
    @given(messages, messages, st.data())
    def fuzz(
        msg: Measurement | ControlPacket, other: Measurement | ControlPacket, data: Any
    ) -> None:
        raw = encode(msg)
        sender = SENSOR if isinstance(msg, Measurement) else BASE
        sealed = sender.seal(raw)
        base = raw
        if data.draw(st.booleans()):
            op, base = data.draw(structural(raw))
            tally.ops[op] += 1
        ops = data.draw(byte_mutations(encode(other)))
        if data.draw(st.integers(0, 2)) == 0:
            ops = []  # the structural mutation alone (or nothing at all)
        tally.ops.update(k for k, _ in ops)
        check_plain(apply_bytes(base, ops), tally)
        # The same byte mutations on the sealed datagram (the tag included).
        other_sealed = (SENSOR if isinstance(other, Measurement) else BASE).seal(encode(other))
        sealed_ops = data.draw(byte_mutations(other_sealed))
        if data.draw(st.integers(0, 19)) == 0:
            sealed_ops = []
        genuine = (sealed, other_sealed)
        check_auth(genuine, apply_bytes(sealed, sealed_ops), type(msg), tally)
        rng = np.random.default_rng(data.draw(st.integers(0, 2**32)))
        other_raw = encode(other)
        for _ in range(bulk):
            # A structural mutation alone, byte mutations alone, or both.
            how = int(rng.integers(0, 3))
            mutant = raw
            if how != 1:
                op, mutant = random_structural(raw, rng)
                tally.ops[op] += 1
            if how != 0:
                mutant = apply_bytes(mutant, random_ops(rng, other_raw))
            check_plain(mutant, tally)
            mutant = apply_bytes(sealed, random_ops(rng, other_sealed))
            check_auth(genuine, mutant, type(msg), tally)

    return fuzz


# ------------------------------------------------------------------------------ O(length)


def _ctrl_bytes(rows: int, last: float = 0.5) -> bytes:
    """A control packet of ``rows`` rows; with a non-finite ``last`` it is invalid only at
    its very last value, so the decoder has to read all of it to reject it."""
    u = [[0.25, -0.5]] * (rows - 1) + [[last, 1.0]]
    top = {"v": 1, "t": "ctrl", "id": "ugv1", "seq": 1, "k": 2, "ts": 3}
    return msgpack.packb({**top, "p": {"N": 1, "u": u}})


def _rows_for(length: int) -> int:
    return max(1, min(850, (length - 40) // 19))


def families(length: int, rng: np.random.Generator) -> dict[str, bytes]:
    """Adversarial inputs of about ``length`` bytes, one per family."""
    valid = _ctrl_bytes(_rows_for(length))
    six = {"v": 1, "t": "ctrl", "id": "ugv1", "seq": 1, "k": 2, "ts": 3}
    # A 7-key map whose first six entries are right, then junk where the payload belongs.
    head = b"\x87" + b"".join(msgpack.packb(k) + msgpack.packb(v) for k, v in six.items())
    return {
        "valid_ctrl": valid,
        "nan_in_last_row": _ctrl_bytes(_rows_for(length), float("nan")),
        "random": rng.bytes(length),
        "nested_array_bomb": b"\x87\xa1p\x81\xa1u\xdc\x03\xff" + b"\x91" * length,
        "array16_bomb": b"\x87\xa1p\x81\xa1u" + b"\xdc\xff\xff" * (length // 3),
        "map_bomb": b"\x87" + b"\xa1p\x81" * (length // 3),
        "long_strings": b"\x87" + (b"\xd9\xff" + b"a" * 255) * (length // 257),
        "junk_after_valid": _ctrl_bytes(8) + rng.bytes(max(0, length - 200)),
        "valid_prefix_junk": head + b"\xa1p" + rng.bytes(length),
        "sealed_tampered": BASE.seal(valid)[:-1] + b"\x00",
    }


def linearity(
    sizes: tuple[int, ...] = (256, 512, 1024, 2048, 4096, 8192, 16000),
    repeats: int = 15,
    inner: int = 3,
) -> dict[str, dict[str, Any]]:
    """Per family: the decode time (us) per size, and the fit ``t = a + b L``.

    Each time is the minimum over ``repeats`` rounds of ``inner`` calls, the rounds going
    over every size and family in turn, so that a host stall spoils one round of every
    point rather than every round of one point; the clock is the thread's CPU time
    (``time.thread_time_ns``), so time spent preempted on a shared machine is not counted.
    ``growth_per_byte`` is the cost per byte at the largest size over that at a quarter of
    it: at most ~1 when the time is linear (less when the decoder stops early, or with a
    large constant part), ~4 if quadratic.
    """
    rng = np.random.default_rng(7)
    dec = AuthDecoder(SENSOR, ControlPacket)
    inputs = [(name, data[:MAX_DATAGRAM]) for L in sizes for name, data in families(L, rng).items()]
    best = [math.inf] * len(inputs)
    quiet = logging.getLogger("wsn_ugv")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        for _ in range(repeats):
            for i, (name, data) in enumerate(inputs):
                fn = dec.decode if name == "sealed_tampered" else _safe_decode
                t0 = time.thread_time_ns()
                for _ in range(inner):
                    fn(data)
                best[i] = min(best[i], (time.thread_time_ns() - t0) / inner / 1e3)
    finally:
        quiet.setLevel(level)
    per: dict[str, list[tuple[int, float]]] = collections.defaultdict(list)
    for (name, data), t in zip(inputs, best, strict=True):
        per[name].append((len(data), t))
    out: dict[str, dict[str, Any]] = {}
    for name, pts in per.items():
        L = np.array([p[0] for p in pts], dtype=float)
        t = np.array([p[1] for p in pts])
        b, a = np.polyfit(L, t, 1)
        i_max = int(np.argmax(L))
        i_q = int(np.argmin(np.abs(L - L[i_max] / 4)))
        out[name] = {
            "points": [[int(x), float(y)] for x, y in zip(L, t, strict=True)],
            "fit_us": {"a": float(a), "b_per_kB": float(b * 1024)},
            "max_us": float(t.max()),
            "us_per_kB_at_max": float(t[i_max] / L[i_max] * 1024),
            "growth_per_byte": float((t[i_max] / L[i_max]) / (t[i_q] / L[i_q])),
        }
    return out


def _safe_decode(data: bytes) -> None:
    try:
        decode(data)
    except WireError:
        pass


# ------------------------------------------------------------------------------ command line


def run(examples: int, seed: int | None = None, timing: bool = True) -> dict[str, Any]:
    """Fuzz ``examples`` generated messages through both paths; returns the figures."""
    tally = Tally()
    quiet = logging.getLogger("wsn_ugv")  # one warning per rejection reason would flood
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    t0 = time.perf_counter()
    try:
        make_test(examples, tally, seed)()
    finally:
        quiet.setLevel(level)
    dt = time.perf_counter() - t0
    res: dict[str, Any] = {
        "examples": examples,
        "inputs": tally.inputs + tally.auth_inputs,
        "plain": {
            "inputs": tally.inputs,
            "accepted": tally.accepted,
            "rejected_by_reason": dict(tally.reasons.most_common()),
        },
        "auth": {
            "inputs": tally.auth_inputs,
            "accepted_untouched": tally.auth_accepted,
            "rejected_by_reason": dict(tally.auth_reasons.most_common()),
        },
        "mutations": dict(tally.ops.most_common()),
        "seconds": dt,
    }
    if timing:
        res["linearity"] = linearity()
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--examples",
        type=int,
        default=6_000,
        help=f"generated messages (each gives {1 + BULK} plain and {1 + BULK} sealed mutants;"
        f" default 6000, i.e. {12_000 * (1 + BULK)} inputs)",
    )
    ap.add_argument("--json", default=None, help="write the figures here")
    a = ap.parse_args(argv)
    res = run(a.examples)
    print(
        f"{res['inputs']} inputs in {res['seconds']:.0f} s: plain decoder {res['plain']['inputs']}"
        f" ({res['plain']['accepted']} mutants still valid messages), authenticated "
        f"{res['auth']['inputs']} ({res['auth']['accepted_untouched']} untouched accepted, "
        "every modified one rejected); no exception, no invalid message accepted"
    )
    for name, r in res["linearity"].items():
        print(
            f"  {name:18s} fit a = {r['fit_us']['a']:7.2f} us, b = {r['fit_us']['b_per_kB']:6.2f}"
            f" us/kB; {r['us_per_kB_at_max']:6.2f} us/kB at the largest; "
            f"per-byte growth x{r['growth_per_byte']:.2f}"
        )
    if a.json:
        from wsn_io.files import write_json_atomic

        write_json_atomic(a.json, {**res, "cpu_count": os.cpu_count()})
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
