"""Strict msgpack wire codec for the sensor-node <-> base-station datagrams.

Sans-IO: this module only turns messages into bytes and bytes into messages. It never
touches sockets or clocks; the receive-path :class:`Decoder` takes the current time as
an argument (only for rate-limiting its log lines).

Wire format (version 1). Every datagram is exactly one msgpack map with exactly these keys::

    {"v": 1, "t": "meas" | "ctrl", "id": <robot id>, "e": <int>, "seq": <int>, "k": <int>,
     "ts": <int ns>, "p": <payload map>}

    meas payload: {"w": [w_r, w_l], "ack": <int >= -1>, "log": [[kp, first_slot], ...],
                   "n": <int >= 0>}
    ctrl payload: {"u": [[u_r, u_l], ...], "N": <int >= 1>, "se": <int>}   (len(u) % N == 0)

``e``: the sender's boot epoch (new at every start); ``se``: the sensor epoch of the sample
``k`` a control packet answers (docs/design.md, "Failure semantics").

Decoding is schema-directed, so a datagram costs O(its own length) whatever it holds
(see :func:`decode`).
"""

from __future__ import annotations

import collections
import logging
import math
from dataclasses import dataclass
from typing import Final

import msgpack
import numpy as np

from common.limits import MAX_DATAGRAM, MAX_LOG, ROBOT_ID_RE, validate_robot_id

__all__ = [
    "MAX_CTRL_ROWS",
    "MAX_DATAGRAM",
    "ROBOT_ID_RE",
    "validate_robot_id",
    "MAX_LOG",
    "REASONS",
    "WIRE_VERSION",
    "ControlPacket",
    "Decoder",
    "Measurement",
    "Message",
    "WireError",
    "decode",
    "encode",
]

WIRE_VERSION: Final[int] = 1
#: Upper bound on control rows hN. Note that 1024 rows of float64 need ~19.5 kB, more than
#: MAX_DATAGRAM, so in practice encode() raises "oversize" above ~850 float rows.
MAX_CTRL_ROWS: Final[int] = 1024

#: Every reason code a WireError (or Decoder.rejected) can carry.
REASONS: Final[frozenset[str]] = frozenset(
    {
        "not_bytes",  # decode() was handed something that is not a bytes-like object
        "oversize",  # datagram longer than MAX_DATAGRAM (or encode() output would be)
        "not_msgpack",  # bytes that msgpack cannot decode (reserved byte, bad UTF-8, ...)
        "truncated",  # the datagram ends before the message does
        "extra_data",  # bytes left over after the message
        "not_map",  # top-level object is not a map
        "bad_keys",  # missing, extra, duplicate or non-string keys (top level or payload)
        "bad_version",  # "v" is an int but not WIRE_VERSION
        "bad_type",  # "t" is a string but not a known message type
        "wrong_kind",  # a valid type, but not the one the caller expected
        "bad_field",  # a field has the wrong type or is out of range
        "non_finite",  # NaN or +-inf where a float is expected
        "bad_size",  # an array has the wrong length (w, u rows, len(u) % N, log, ...)
        "wrong_robot",  # Decoder only: message addressed to / from another robot
        "internal",  # Decoder only: a bug in this module (should never be counted)
    }
)

_I63: Final[int] = 2**63
_TOP_KEYS: Final[frozenset[str]] = frozenset({"v", "t", "id", "e", "seq", "k", "ts", "p"})
_MEAS_KEYS: Final[frozenset[str]] = frozenset({"w", "ack", "log", "n"})
_CTRL_KEYS: Final[frozenset[str]] = frozenset({"u", "N", "se"})
_PAYLOAD_KEYS: Final[frozenset[str]] = _MEAS_KEYS | _CTRL_KEYS
# First bytes of msgpack maps/arrays (fixmap, fixarray, array16/32, map16/32). Used only to
# word the error when a container sits where a scalar belongs.
_CONTAINER_HEADS: Final[frozenset[int]] = frozenset([*range(0x80, 0xA0), 0xDC, 0xDD, 0xDE, 0xDF])

_UNPACKER_KW: Final[dict[str, object]] = {
    "raw": False,
    "use_list": False,
    "strict_map_key": True,
    "max_buffer_size": MAX_DATAGRAM,
    # Longest legal string is a 64-char id; 256 leaves room to report a too-long id as
    # "bad_field" rather than "not_msgpack" while still capping the allocation.
    "max_str_len": 256,
    "max_bin_len": 256,
    "max_ext_len": 16,
    # Containers are walked via read_*_header; unpack() must never build a non-empty one.
    "max_array_len": 0,
    "max_map_len": 0,
}


class WireError(ValueError):
    """A message could not be encoded or decoded.

    ``reason`` is a short machine-readable code (one of :data:`REASONS`); ``message`` is for
    humans. ``str(err)`` is ``"<reason>: <message>"``.
    """

    reason: str
    message: str

    def __init__(self, reason: str, message: str) -> None:
        # Both go into args so the exception pickles (e.g. across multiprocessing).
        super().__init__(reason, message)
        self.reason = reason
        self.message = message

    def __str__(self) -> str:
        return f"{self.reason}: {self.message}"


@dataclass(frozen=True, slots=True)
class Measurement:
    """Sensor node -> base station: the wheel speeds sampled at sample index ``k``.

    ``ack`` is the last sample index the sensor node knows was answered by a control packet
    (-1: none yet); ``log`` holds the actuator's recent buffer switches as
    ``(kp, first_slot)`` pairs (the packet answering sample ``kp`` started playing at T-slot
    ``first_slot``); ``dry_slots`` counts actuator slots in which the buffer had run dry;
    ``epoch`` is the sensor node's boot epoch.
    Fields are not validated on construction (to keep it cheap); :func:`encode` validates.
    """

    robot: str
    seq: int
    k: int
    t_ns: int
    w: tuple[float, float]
    ack: int = -1
    log: tuple[tuple[int, int], ...] = ()
    dry_slots: int = 0
    epoch: int = 0


@dataclass(frozen=True, slots=True)
class ControlPacket:
    """Base station -> sensor node: ``len(u) = h*N`` voltage rows ``(u_r, u_l)``.

    ``k`` is the sample index ``kp`` the packet answers, of the sensor node's boot epoch
    ``sensor_epoch``; ``N`` is the number of actions per sensing period; ``epoch`` is the base
    station's own boot epoch. Fields are not validated on construction; :func:`encode`
    validates.
    """

    robot: str
    seq: int
    k: int
    t_ns: int
    u: tuple[tuple[float, float], ...]
    N: int
    epoch: int = 0
    sensor_epoch: int = 0

    @classmethod
    def from_array(
        cls,
        robot: str,
        seq: int,
        k: int,
        t_ns: int,
        u: np.ndarray,
        N: int,
        epoch: int = 0,
        sensor_epoch: int = 0,
    ) -> ControlPacket:
        """Build a packet from an ``(hN, 2)`` array of voltages (converted to float64)."""
        arr = np.asarray(u, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise WireError("bad_size", f"u must have shape (hN, 2), got {arr.shape}")
        # tolist() yields plain Python floats in one C call: much cheaper than iterating.
        return cls(robot, seq, k, t_ns, tuple(map(tuple, arr.tolist())), N, epoch, sensor_epoch)

    def array(self) -> np.ndarray:
        """The voltages as a new float64 array of shape ``(hN, 2)``."""
        return np.array(self.u, dtype=np.float64).reshape(-1, 2)


Message = Measurement | ControlPacket
_KINDS: Final[dict[str, type[Measurement] | type[ControlPacket]]] = {
    "meas": Measurement,
    "ctrl": ControlPacket,
}


# --------------------------------------------------------------------------- field checks
# Shared by encode() (values from user code, possibly numpy scalars) and decode() (values
# from msgpack: only plain Python scalars). The `type(x) is ...` fast paths keep the common
# case cheap; `where` is only formatted on the error path.


def _where(where: str, idx: tuple[int, ...]) -> str:
    return where + "".join(f"[{i}]" for i in idx)


def _as_int(v: object, where: str, lo: int, *idx: int) -> int:
    if type(v) is int:
        x = v
    elif isinstance(v, bool | np.bool_):
        # bool is an int subclass in Python; on the wire True must never mean 1.
        raise WireError("bad_field", f"{_where(where, idx)}: expected int, got bool")
    elif isinstance(v, int | np.integer):
        x = int(v)
    else:
        raise WireError("bad_field", f"{_where(where, idx)}: expected int, got {_tname(v)}")
    if not lo <= x < _I63:
        raise WireError("bad_field", f"{_where(where, idx)}: {x} not in [{lo}, 2**63)")
    return x


def _as_float(v: object, where: str, *idx: int) -> float:
    if type(v) is float:
        x = v
    elif isinstance(v, bool | np.bool_):
        raise WireError("bad_field", f"{_where(where, idx)}: expected float, got bool")
    elif isinstance(v, int | float | np.integer | np.floating):
        try:
            x = float(v)
        except OverflowError:  # a Python int beyond float range
            raise WireError("non_finite", f"{_where(where, idx)}: {v} overflows float") from None
    else:
        raise WireError("bad_field", f"{_where(where, idx)}: expected float, got {_tname(v)}")
    if not math.isfinite(x):
        raise WireError("non_finite", f"{_where(where, idx)}: {x!r} is not finite")
    return x


def _as_robot(v: object, where: str = "id") -> str:
    if type(v) is not str:
        raise WireError("bad_field", f"{where}: expected str, got {_tname(v)}")
    if ROBOT_ID_RE.fullmatch(v) is None:
        raise WireError("bad_field", f"{where}: {v[:80]!r} is not a valid robot id")
    return v



def _tname(v: object) -> str:
    return type(v).__name__


def _check_ctrl_shape(n_rows: int, N: int) -> None:
    if n_rows % N:
        raise WireError("bad_size", f"len(u)={n_rows} is not a multiple of N={N}")


# --------------------------------------------------------------------------------- encode


def _seq2(v: object, where: str, *idx: int) -> tuple[object, object]:
    """Unpack a 2-element sequence (tuple/list/ndarray) or raise."""
    if isinstance(v, tuple | list | np.ndarray):
        if len(v) != 2:
            raise WireError("bad_size", f"{_where(where, idx)}: expected 2 elements, got {len(v)}")
        return v[0], v[1]
    raise WireError("bad_field", f"{_where(where, idx)}: expected a pair, got {_tname(v)}")


def _encode_meas(m: Measurement) -> dict[str, object]:
    w0, w1 = _seq2(m.w, "p.w")
    log = m.log
    if not isinstance(log, tuple | list):
        raise WireError("bad_field", f"p.log: expected a sequence, got {_tname(log)}")
    if len(log) > MAX_LOG:
        raise WireError("bad_size", f"p.log: {len(log)} entries > {MAX_LOG}")
    norm_log = []
    for i, entry in enumerate(log):
        a, b = _seq2(entry, "p.log", i)
        norm_log.append((_as_int(a, "p.log", 0, i, 0), _as_int(b, "p.log", 0, i, 1)))
    return {
        "w": (_as_float(w0, "p.w", 0), _as_float(w1, "p.w", 1)),
        "ack": _as_int(m.ack, "p.ack", -1),
        "log": norm_log,
        "n": _as_int(m.dry_slots, "p.n", 0),
    }


def _encode_ctrl(c: ControlPacket) -> dict[str, object]:
    u = c.u
    if isinstance(u, np.ndarray):
        u = u.tolist()
    elif not isinstance(u, tuple | list):
        raise WireError("bad_field", f"p.u: expected a sequence of rows, got {_tname(u)}")
    n = len(u)
    if not 1 <= n <= MAX_CTRL_ROWS:
        raise WireError("bad_size", f"p.u: {n} rows not in [1, {MAX_CTRL_ROWS}]")
    N = _as_int(c.N, "p.N", 1)
    _check_ctrl_shape(n, N)
    isfinite = math.isfinite
    rows = []
    for i, row in enumerate(u):
        if type(row) is tuple and len(row) == 2:
            a, b = row
        else:
            a, b = _seq2(row, "p.u", i)
        # Fast path: already finite Python floats (what from_array produces).
        if type(a) is not float or not isfinite(a):
            a = _as_float(a, "p.u", i, 0)
        if type(b) is not float or not isfinite(b):
            b = _as_float(b, "p.u", i, 1)
        rows.append((a, b))
    return {"u": rows, "N": N, "se": _as_int(c.sensor_epoch, "p.se", 0)}


def encode(msg: Message) -> bytes:
    """Validate ``msg`` and serialise it to one datagram.

    Raises :class:`WireError` if any field is invalid (wrong type, out of range, NaN, wrong
    size) or the result would exceed :data:`MAX_DATAGRAM`; what encodes always decodes.
    """
    if type(msg) is Measurement:
        kind, payload = "meas", _encode_meas(msg)
    elif type(msg) is ControlPacket:
        kind, payload = "ctrl", _encode_ctrl(msg)
    else:
        raise WireError("bad_type", f"cannot encode {_tname(msg)}")
    data = msgpack.packb(
        {
            "v": WIRE_VERSION,
            "t": kind,
            "id": _as_robot(msg.robot),
            "e": _as_int(msg.epoch, "e", 0),
            "seq": _as_int(msg.seq, "seq", 0),
            "k": _as_int(msg.k, "k", 0),
            "ts": _as_int(msg.t_ns, "ts", 0),
            "p": payload,
        }
    )
    if len(data) > MAX_DATAGRAM:
        raise WireError("oversize", f"encoded message is {len(data)} bytes > {MAX_DATAGRAM}")
    return data


# --------------------------------------------------------------------------------- decode


class _Retry(Exception):
    """Internal: a fast path hit something odd; redo that part carefully."""


class _Reader:
    """Schema-directed walk over one datagram with a streaming msgpack Unpacker.

    Every msgpack failure is turned into a WireError here, so callers only see WireError.
    """

    __slots__ = ("buf", "up")

    def __init__(self, buf: bytes) -> None:
        self.buf = buf
        self.up = msgpack.Unpacker(**_UNPACKER_KW)
        self.up.feed(buf)

    def scalar(self, where: str, *idx: int) -> object:
        up = self.up
        pos = up.tell()
        try:
            return up.unpack()
        except msgpack.OutOfData:
            raise WireError("truncated", f"datagram ends inside {_where(where, idx)}") from None
        except Exception as exc:  # msgpack raises ValueError subclasses, UnicodeDecodeError...
            if pos < len(self.buf) and self.buf[pos] in _CONTAINER_HEADS:
                raise WireError(
                    "bad_field", f"{_where(where, idx)}: expected a scalar, got an array/map"
                ) from None
            raise WireError("not_msgpack", f"{_where(where, idx)}: {exc!r}") from None

    def header(self, is_map: bool, where: str, *idx: int) -> int:
        up = self.up
        try:
            return up.read_map_header() if is_map else up.read_array_header()
        except msgpack.OutOfData:
            raise WireError("truncated", f"datagram ends inside {_where(where, idx)}") from None
        except Exception:  # "Unexpected type header on stream": some other type is there
            what = "map" if is_map else "array"
            raise WireError("bad_field", f"{_where(where, idx)}: expected {what}") from None

    def key(self, allowed: frozenset[str], seen: set[str], where: str) -> str:
        try:
            key = self.scalar(where)
        except WireError as exc:
            if exc.reason != "bad_field":  # i.e. a container used as a key
                raise
            raise WireError("bad_keys", f"{where}: not a string") from None
        if type(key) is not str or key not in allowed:
            raise WireError("bad_keys", f"{where}: unexpected {key!r}"[:120])
        if key in seen:
            raise WireError("bad_keys", f"{where}: duplicate {key!r}")
        seen.add(key)
        return key

    def pair(self, where: str, *idx: int) -> tuple[object, object]:
        n = self.header(False, where, *idx)
        if n != 2:
            raise WireError("bad_size", f"{_where(where, idx)}: expected 2 elements, got {n}")
        return self.scalar(where, *idx, 0), self.scalar(where, *idx, 1)


def _read_u(r: _Reader, careful: bool = False) -> tuple[tuple[float, float], ...]:
    start = r.up.tell()
    n = r.header(False, "p.u")
    if not 1 <= n <= MAX_CTRL_ROWS:
        raise WireError("bad_size", f"p.u: {n} rows not in [1, {MAX_CTRL_ROWS}]")
    isfinite = math.isfinite
    rows = []
    if careful:
        for i in range(n):
            a, b = r.pair("p.u", i)
            if type(a) is not float or not isfinite(a):
                a = _as_float(a, "p.u", i, 0)
            if type(b) is not float or not isfinite(b):
                b = _as_float(b, "p.u", i, 1)
            rows.append((a, b))
        return tuple(rows)
    # u is the bulk of a control packet: read it with bare Unpacker calls (about 3x faster
    # than going through the Reader helpers). If msgpack fails somewhere in here, re-read u
    # from its start with the careful helpers, which name the exact field and reason.
    read_header = r.up.read_array_header
    unpack = r.up.unpack
    try:
        for i in range(n):
            if read_header() != 2:
                raise _Retry
            a = unpack()
            b = unpack()
            if type(a) is not float or not isfinite(a):
                a = _as_float(a, "p.u", i, 0)
            if type(b) is not float or not isfinite(b):
                b = _as_float(b, "p.u", i, 1)
            rows.append((a, b))
    except WireError:
        raise
    except Exception:  # msgpack errors and _Retry
        _read_u(_Reader(r.buf[start:]), careful=True)
        raise WireError("not_msgpack", "p.u: undecodable") from None  # not reached
    return tuple(rows)


def _read_log(r: _Reader) -> tuple[tuple[int, int], ...]:
    n = r.header(False, "p.log")
    if n > MAX_LOG:
        raise WireError("bad_size", f"p.log: {n} entries > {MAX_LOG}")
    out = []
    for i in range(n):
        a, b = r.pair("p.log", i)
        out.append((_as_int(a, "p.log", 0, i, 0), _as_int(b, "p.log", 0, i, 1)))
    return tuple(out)


def _read_payload(r: _Reader) -> dict[str, object]:
    n = r.header(True, "p")
    # Neither payload kind has more than 4 keys; refuse before reading anything further.
    if not 1 <= n <= max(len(_MEAS_KEYS), len(_CTRL_KEYS)):
        raise WireError("bad_keys", f"p: {n} keys")
    seen: set[str] = set()
    out: dict[str, object] = {}
    for _ in range(n):
        # The key sets of the two kinds are disjoint, so each key determines its schema
        # even when "p" arrives before "t"; the kind/key-set match is checked afterwards.
        key = r.key(_PAYLOAD_KEYS, seen, "p key")
        if key == "u":
            out[key] = _read_u(r)
        elif key == "N":
            out[key] = _as_int(r.scalar("p.N"), "p.N", 1)
        elif key == "se":
            out[key] = _as_int(r.scalar("p.se"), "p.se", 0)
        elif key == "w":
            a, b = r.pair("p.w")
            out[key] = (_as_float(a, "p.w", 0), _as_float(b, "p.w", 1))
        elif key == "ack":
            out[key] = _as_int(r.scalar("p.ack"), "p.ack", -1)
        elif key == "log":
            out[key] = _read_log(r)
        else:  # "n"
            out[key] = _as_int(r.scalar("p.n"), "p.n", 0)
    return out


def _check_expected(expected: object) -> None:
    if expected is not None and expected is not Measurement and expected is not ControlPacket:
        raise TypeError(f"expected must be Measurement, ControlPacket or None, not {expected!r}")


def decode(data: bytes, expected: type[Measurement] | type[ControlPacket] | None = None) -> Message:
    """Parse and fully validate one datagram.

    ``data`` may be bytes, bytearray or memoryview. If ``expected`` is given, a valid message
    of the other kind raises with reason ``"wrong_kind"``. Raises only :class:`WireError`.

    Schema-directed rather than "unpack everything, then look at it": containers are entered
    through ``Unpacker.read_map_header``/``read_array_header`` (which only report a size,
    allocating nothing) and the size is checked against the schema before any element is
    read, while the Unpacker itself is configured with ``max_array_len=0``/``max_map_len=0``
    so it can never materialise a non-empty container. Why: msgpack's C unpacker
    pre-allocates a list for every array header it meets, so with a generic
    ``unpackb(max_array_len=1024)`` a crafted 3 kB datagram of nested array headers pins
    ~8 MB and ~4 ms of CPU before failing.
    """
    _check_expected(expected)
    if type(data) is not bytes:
        if isinstance(data, memoryview):
            size = data.nbytes
        elif isinstance(data, bytearray):
            size = len(data)
        else:
            raise WireError("not_bytes", f"expected a bytes-like object, got {_tname(data)}")
        if size > MAX_DATAGRAM:
            raise WireError("oversize", f"{size} bytes > {MAX_DATAGRAM}")
        data = bytes(data)
    if len(data) > MAX_DATAGRAM:
        raise WireError("oversize", f"{len(data)} bytes > {MAX_DATAGRAM}")

    r = _Reader(data)
    try:
        n = r.up.read_map_header()
    except msgpack.OutOfData:
        raise WireError("truncated", "empty datagram") from None
    except Exception:
        # 0xC1 is the one byte msgpack never uses; anything else starts a valid object.
        if data[0] == 0xC1:
            raise WireError("not_msgpack", "reserved byte 0xc1") from None
        raise WireError("not_map", f"top-level object is not a map (0x{data[0]:02x})") from None
    if n != len(_TOP_KEYS):
        raise WireError("bad_keys", f"top-level map has {n} keys, expected {len(_TOP_KEYS)}")

    seen: set[str] = set()
    cls: type[Measurement] | type[ControlPacket] | None = None
    robot = ""
    seq = k = ts = epoch = 0
    payload: dict[str, object] = {}
    for _ in range(n):
        key = r.key(_TOP_KEYS, seen, "top-level key")
        if key == "p":
            payload = _read_payload(r)
            continue
        v = r.scalar(key)
        if key == "v":
            if _as_int(v, "v", 0) != WIRE_VERSION:
                raise WireError("bad_version", f"wire version {v}, expected {WIRE_VERSION}")
        elif key == "t":
            if type(v) is not str:
                raise WireError("bad_field", f"t: expected str, got {_tname(v)}")
            cls = _KINDS.get(v)
            if cls is None:
                raise WireError("bad_type", f"unknown message type {v[:16]!r}")
            # Checked as soon as "t" is seen so a flood of the wrong kind is cheap to drop.
            if expected is not None and cls is not expected:
                raise WireError("wrong_kind", f"got {v!r}, expected {expected.__name__}")
        elif key == "id":
            robot = _as_robot(v)
        elif key == "e":
            epoch = _as_int(v, "e", 0)
        elif key == "seq":
            seq = _as_int(v, "seq", 0)
        elif key == "k":
            k = _as_int(v, "k", 0)
        else:  # "ts"
            ts = _as_int(v, "ts", 0)

    if r.up.tell() != len(data):
        raise WireError("extra_data", f"{len(data) - r.up.tell()} bytes after the message")

    # n == len(_TOP_KEYS), all keys allowed and none duplicated, so every key was seen and
    # cls is set.
    if cls is Measurement:
        if payload.keys() != _MEAS_KEYS:
            raise WireError("bad_keys", f"meas payload keys {sorted(payload)}")
        return Measurement(
            robot, seq, k, ts, payload["w"], payload["ack"], payload["log"], payload["n"], epoch
        )
    if payload.keys() != _CTRL_KEYS:
        raise WireError("bad_keys", f"ctrl payload keys {sorted(payload)}")
    u = payload["u"]
    N = payload["N"]
    _check_ctrl_shape(len(u), N)
    return ControlPacket(robot, seq, k, ts, u, N, epoch, payload["se"])


# -------------------------------------------------------------------------------- Decoder

_log = logging.getLogger("wsn_ugv.wire")
_LOG_INTERVAL_NS: Final[int] = 1_000_000_000


class Decoder:
    """Receive-path helper: never raises. Counts rejections by reason and logs them.

    At most one WARNING line per reason per second of the caller's ``now_ns`` (the line
    reports how many similar rejections were suppressed since the previous one), so a flood
    of garbage costs a counter increment per datagram. Callers that never pass ``now_ns``
    get the first line per reason only; the counters remain exact.
    """

    def __init__(
        self,
        expected: type[Measurement] | type[ControlPacket] | None = None,
        robot: str | None = None,
    ) -> None:
        # Configuration errors raise here, at construction, never on the receive path.
        _check_expected(expected)
        if robot is not None:
            try:
                _as_robot(robot, "robot")
            except WireError as exc:
                raise ValueError(str(exc)) from None
        self.expected = expected
        self.robot = robot
        self.rejected: collections.Counter[str] = collections.Counter()
        self.accepted: int = 0
        # The reason of the latest rejection: the core that called decode() reports it.
        self.last_rejected: str | None = None
        self._last_log_ns: dict[str, int] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()

    @property
    def total_rejected(self) -> int:
        """Number of datagrams rejected so far, all reasons together."""
        return sum(self.rejected.values())

    def decode(self, data: bytes, now_ns: int = 0) -> Message | None:
        """Return the decoded message, or None (counted and maybe logged) if rejected."""
        try:
            msg = decode(data, self.expected)
            if self.robot is not None and msg.robot != self.robot:
                raise WireError("wrong_robot", f"robot {msg.robot!r}, expected {self.robot!r}")
        except WireError as exc:
            self._reject(exc.reason, exc, data, now_ns)
            return None
        except Exception as exc:  # a bug in this module must not kill a receive loop
            self._reject("internal", exc, data, now_ns)
            return None
        self.accepted += 1
        return msg

    def _reject(self, reason: str, exc: Exception, data: object, now_ns: int) -> None:
        self.rejected[reason] += 1
        self.last_rejected = reason
        try:
            last = self._last_log_ns.get(reason)
            # Also log when the clock went backwards (e.g. a different time base).
            if last is not None and 0 <= now_ns - last < _LOG_INTERVAL_NS:
                self._suppressed[reason] += 1
                return
            self._last_log_ns[reason] = now_ns
            if _log.isEnabledFor(logging.WARNING):
                # Formatted only here, so suppressed rejections cost no string work.
                if isinstance(data, memoryview):
                    size = data.nbytes
                else:
                    size = len(data) if isinstance(data, bytes | bytearray) else -1
                text = str(exc) if isinstance(exc, WireError) else f"internal: {exc!r}"
                dropped = self._suppressed.pop(reason, 0)
                more = f" (+{dropped} similar suppressed)" if dropped else ""
                level = logging.ERROR if reason == "internal" else logging.WARNING
                _log.log(level, "rejected datagram (%d bytes): %s%s", size, text, more)
        except Exception:  # a bad now_ns (e.g. None) must not make decode() raise
            pass
