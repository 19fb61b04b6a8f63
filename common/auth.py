"""Authenticated datagrams: an HMAC over every wire message, and an anti-replay window.

Sans-IO, standard library only (``hmac``, ``hashlib``): this module turns message bytes into
sealed datagrams and back, and keeps the receive-side replay state. It reads no file, clock
or socket; the shells load the key (:mod:`wsn_io.keyfiles`) and hand it over as bytes.

Datagram layout (issue 8, item 3)::

    msg || 0xC4 0x10 || tag        tag = HMAC-SHA256(K_dir, msg || 0xC4 0x10)[:16]

``msg`` is the msgpack message of :mod:`common.wire` (so the tag covers every field of it:
robot id, type, epoch, seq, k, timestamp and payload); ``0xC4 0x10`` is the msgpack header of
a 16-byte ``bin``, so an authenticated datagram is still two well-formed msgpack objects, and
a datagram without that trailer is recognisably *unauthenticated* rather than *tampered*.
The tag is HMAC-SHA256 truncated to 128 bits (RFC 2104, truncation as in RFC 4868 §2.3).

More in docs/modules.md (``common.auth``).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import string
from typing import Final, Literal

from common.errors import CheckpointError, KeyFileError
from common.limits import MAX_DATAGRAM
from common.wire import ControlPacket, Decoder, Measurement, Message, WireError, decode

__all__ = [
    "AUTH_REASONS",
    "KEY_MISMATCH_AFTER",
    "Mac",
    "MIN_KEY_LEN",
    "OVERHEAD",
    "TAG_LEN",
    "WINDOW",
    "AuthDecoder",
    "ChannelAuth",
    "ReplayWindow",
    "direction_key",
    "auth_status",
    "checkpoint_key",
    "open_file",
    "seal_file",
    "insecure_status",
    "parse_key",
    "seal",
    "verify",
    "virtual_key",
]

TAG_LEN: Final[int] = 16
#: msgpack ``bin 8`` header of a 16-byte bin: marks (and is covered by) the tag.
TRAILER: Final[bytes] = b"\xc4\x10"
#: Bytes an authenticated datagram adds to the message.
OVERHEAD: Final[int] = len(TRAILER) + TAG_LEN
#: Shortest pre-shared key accepted: 256 bits, the HMAC-SHA256 block of security.
MIN_KEY_LEN: Final[int] = 32
#: Longest key file accepted (a key is a few dozen bytes; anything longer is not a key file).
MAX_KEY_LEN: Final[int] = 4096
#: Size of the anti-replay window (RFC 4303's default).
WINDOW: Final[int] = 64
#: A receiver that has rejected this many datagrams for their MAC (or for having none) and
#: accepted none reports ``key_mismatch``.
KEY_MISMATCH_AFTER: Final[int] = 10
#: The rejection reasons this module adds to :data:`common.wire.REASONS`.
AUTH_REASONS: Final[frozenset[str]] = frozenset({"unauthenticated", "bad_mac", "replay"})

_LABELS: Final[dict[str, bytes]] = {"meas": b"wsn-ugv/v1/meas", "ctrl": b"wsn-ugv/v1/ctrl"}
_CHECKPOINT_LABEL: Final[bytes] = b"wsn-ugv/v1/checkpoint"
_HEX: Final[frozenset[int]] = frozenset(string.hexdigits.encode())
_WS: Final[bytes] = b" \t\r\n"

Kind = Literal["meas", "ctrl"]
Role = Literal["sensor", "base"]


def parse_key(data: bytes, raw: bool = False) -> bytes:
    """The pre-shared key held by a key file's contents ``data``; KeyFileError (why) if
    unusable.

    Key file format: the key in hexadecimal, 64 or more hex digits (at least 32 bytes), with
    whitespace at the ends only (what ``wsn-ugv keygen`` and ``openssl rand -hex 32`` write).
    Anything else is refused with its reason: a typo, a space inside, a passphrase or 32
    zero bytes would otherwise be taken silently as a key nobody meant. ``raw``: the file
    holds the key as raw bytes (at least 32, used as they are, e.g.
    ``head -c 32 /dev/urandom``); only behind an explicit flag (``--raw-key``).
    """
    if not isinstance(data, bytes | bytearray):
        raise ValueError(f"key data must be bytes, not {type(data).__name__}")
    data = bytes(data)
    if len(data) > MAX_KEY_LEN:
        raise KeyFileError(f"key file is {len(data)} bytes: not a key file (at most "
                           f"{MAX_KEY_LEN}; make one with: wsn-ugv keygen FILE)")
    if raw:
        if len(data) < MIN_KEY_LEN:
            raise KeyFileError(
                f"raw key too short: {len(data)} bytes; need at least {MIN_KEY_LEN} (e.g. head -c "
                f"{MIN_KEY_LEN} /dev/urandom > FILE)"
            )
        if len(set(data)) == 1:
            raise KeyFileError(f"raw key is {len(data)} copies of one byte: not a random key "
                               "(make one with: wsn-ugv keygen FILE)")
        return data
    text = data.strip(_WS)
    if not text:
        raise KeyFileError("key file is empty (make one with: wsn-ugv keygen FILE)")
    for i, c in enumerate(text):
        if c not in _HEX:
            what = "whitespace" if c in _WS else f"{chr(c)!r}" if 0x20 < c < 0x7F else f"0x{c:02x}"
            raise KeyFileError(
                f"not a hex key: {what} at offset {i + len(data) - len(data.lstrip(_WS))}; "
                f"a key file holds {2 * MIN_KEY_LEN}+ hex digits on one line (wsn-ugv keygen "
                "FILE), or raw bytes with --raw-key"
            )
    if len(text) % 2:
        raise KeyFileError(f"hex key has an odd number of digits ({len(text)}): a digit is "
                           "missing or extra (make a new one with: wsn-ugv keygen FILE)")
    if len(text) < 2 * MIN_KEY_LEN:
        raise KeyFileError(
            f"key too short: {len(text) // 2} bytes ({len(text)} hex digits); "
            f"need at least {MIN_KEY_LEN} bytes ({2 * MIN_KEY_LEN} hex digits; make one with: "
            "wsn-ugv keygen FILE)"
        )
    key = bytes.fromhex(text.decode())
    if len(set(key)) == 1:
        raise KeyFileError(f"hex key is {len(key)} copies of one byte: not a random key "
                               "(make one with: wsn-ugv keygen FILE)")
    return key


def direction_key(psk: bytes, kind: Kind) -> bytes:
    """The key of one direction: HMAC-SHA256(PSK, label); ``kind`` is the message type."""
    if len(psk) < MIN_KEY_LEN:
        raise ValueError(f"key too short: {len(psk)} bytes; need at least {MIN_KEY_LEN}")
    return hmac.digest(psk, _LABELS[kind], "sha256")


def checkpoint_key(psk: bytes) -> bytes:
    """The key of the checkpoint MAC: HMAC-SHA256(PSK, label), apart from both directions."""
    if len(psk) < MIN_KEY_LEN:
        raise ValueError(f"key too short: {len(psk)} bytes; need at least {MIN_KEY_LEN}")
    return hmac.digest(psk, _CHECKPOINT_LABEL, "sha256")


def seal_file(key: bytes, body: bytes) -> bytes:
    """``body || 0xC4 0x10 || HMAC-SHA256-128(key, body || 0xC4 0x10)``: a file's contents
    authenticated as a datagram is, without the datagram size limit (``key``:
    :func:`checkpoint_key`)."""
    data = body + TRAILER
    return data + Mac(key).tag(data)


def open_file(key: bytes, data: bytes) -> bytes:
    """The body of :func:`seal_file` output; CheckpointError (why) if it does not verify."""
    n = len(data)
    if n < OVERHEAD + 1 or data[n - OVERHEAD : n - TAG_LEN] != TRAILER:
        raise CheckpointError("not authenticated (no MAC: written without a key, or truncated)")
    if not hmac.compare_digest(Mac(key).tag(data[: n - TAG_LEN]), data[n - TAG_LEN :]):
        raise CheckpointError("the MAC does not verify (changed, truncated, or another key)")
    return data[: n - OVERHEAD]


def virtual_key(seed: int) -> bytes:
    """A deterministic key for a virtual-time run of ``seed`` (not a secret: tests only)."""
    return hashlib.sha256(b"wsn-ugv virtual-time key %d" % seed).digest()


class Mac:
    """HMAC-SHA256 (RFC 2104) truncated to 16 bytes, with the padded key's two hash states
    computed once (RFC 2104 §4): per datagram, two state copies and two SHA-256 passes, half
    the cost of :func:`hmac.digest` (which redoes the key set-up and, with OpenSSL 3, an
    algorithm fetch on every call). Equal to ``hmac.digest(key, data, "sha256")[:16]``."""

    __slots__ = ("_inner", "_outer")

    def __init__(self, key: bytes) -> None:
        if len(key) > 64:  # the SHA-256 block size; longer keys are hashed first (RFC 2104)
            key = hashlib.sha256(key).digest()
        key = key.ljust(64, b"\0")
        self._inner = hashlib.sha256(bytes(b ^ 0x36 for b in key))
        self._outer = hashlib.sha256(bytes(b ^ 0x5C for b in key))

    def __reduce__(self) -> tuple:
        # Keys never go into a checkpoint or a pickle: rebuild ChannelAuth from the key file.
        raise TypeError("a Mac holds a key and is not picklable; rebuild it from the key file")

    def tag(self, data: bytes) -> bytes:
        """The 16-byte tag of ``data``."""
        h = self._inner.copy()
        h.update(data)
        o = self._outer.copy()
        o.update(h.digest())
        return o.digest()[:TAG_LEN]


def seal(key: bytes | Mac, msg: bytes) -> bytes:
    """``msg`` with the trailer and its 16-byte tag appended (``key``: a direction key)."""
    mac = key if isinstance(key, Mac) else Mac(key)
    body = msg + TRAILER
    out = body + mac.tag(body)
    if len(out) > MAX_DATAGRAM:
        raise WireError("oversize", f"sealed datagram is {len(out)} bytes > {MAX_DATAGRAM}")
    return out


def verify(key: bytes | Mac, datagram: bytes) -> bytes:
    """The message bytes of an authenticated datagram; WireError if it does not verify.

    Reasons: ``oversize``, ``unauthenticated`` (too short for a tag, or no trailer) and
    ``bad_mac``. Never decodes anything: the MAC is checked over raw bytes.
    """
    if type(datagram) is not bytes:
        if not isinstance(datagram, bytes | bytearray | memoryview):
            raise WireError("not_bytes", f"expected a bytes-like object, not {type(datagram)}")
        datagram = bytes(datagram)
    n = len(datagram)
    if n > MAX_DATAGRAM:
        raise WireError("oversize", f"{n} bytes > {MAX_DATAGRAM}")
    if n < OVERHEAD + 1 or datagram[n - OVERHEAD : n - TAG_LEN] != TRAILER:
        raise WireError("unauthenticated", f"no {TAG_LEN}-byte tag ({n} bytes)")
    mac = key if isinstance(key, Mac) else Mac(key)
    if not hmac.compare_digest(mac.tag(datagram[: n - TAG_LEN]), datagram[n - TAG_LEN :]):
        raise WireError("bad_mac", "the tag does not verify (tampered, forged or another key)")
    return datagram[: n - OVERHEAD]


class ReplayWindow:
    """The 64-entry sliding anti-replay window of RFC 4303 §3.4.3 on ``(epoch, seq)``.

    ``top`` is the highest seq accepted in the current ``epoch``; bit i of ``bits`` says
    whether ``top - i`` was accepted. :meth:`check` never changes the state, :meth:`update`
    records an accepted datagram (call it only after the MAC and the decoder accepted it).
    """

    __slots__ = ("size", "epoch", "top", "bits")

    def __init__(self, size: int = WINDOW) -> None:
        if size < 1:
            raise ValueError("window size must be >= 1")
        self.size = size
        self.epoch: int | None = None
        self.top = -1
        self.bits = 0

    def check(self, epoch: int, seq: int) -> str | None:
        """None if ``(epoch, seq)`` is new, else why it is a replay."""
        if self.epoch is None or epoch > self.epoch:
            return None
        if epoch < self.epoch:
            return f"epoch {epoch} is older than {self.epoch}"
        if seq > self.top:
            return None
        d = self.top - seq
        if d >= self.size:
            return f"seq {seq} is {d} behind {self.top}, outside the {self.size}-entry window"
        if (self.bits >> d) & 1:
            return f"seq {seq} of epoch {epoch} was already received"
        return None

    def update(self, epoch: int, seq: int) -> None:
        """Record ``(epoch, seq)`` as received (it must have passed :meth:`check`)."""
        if self.epoch is None or epoch > self.epoch:
            self.epoch, self.top, self.bits = epoch, seq, 1
        elif seq > self.top:
            shift = seq - self.top
            self.bits = (
                ((self.bits << shift) | 1) & ((1 << self.size) - 1) if shift < self.size else 1
            )
            self.top = seq
        else:
            self.bits |= 1 << (self.top - seq)

    def state(self) -> dict[str, int | None]:
        """The window as plain data (epoch, top, bitmap), for traces and checkpoints."""
        return {"epoch": self.epoch, "top": self.top, "bits": self.bits}

    def load(self, state: object) -> None:
        """Continue from :meth:`state` (a checkpoint's); CheckpointError if it is not one."""
        if not isinstance(state, dict) or set(state) != {"epoch", "top", "bits"}:
            raise CheckpointError(f"replay window: expected epoch, top, bits, got {state!r:.80}")
        epoch, top, bits = state["epoch"], state["top"], state["bits"]
        if epoch is not None and (type(epoch) is not int or not 0 <= epoch < 2**63):
            raise CheckpointError(f"replay window: epoch {epoch!r:.40} is not an int in [0, 2**63)")
        if type(top) is not int or not -1 <= top < 2**63:
            raise CheckpointError(f"replay window: top {top!r:.40} is not an int in [-1, 2**63)")
        if type(bits) is not int or not 0 <= bits < (1 << self.size):
            raise CheckpointError(f"replay window: bits {bits!r:.40} out of range")
        if epoch is None and (top != -1 or bits):
            raise CheckpointError("replay window: no epoch but a top or bits")
        self.epoch, self.top, self.bits = epoch, top, bits


class ChannelAuth:
    """One end's key material: it seals what it sends and verifies what it receives.

    The sensor node sends measurements and receives control packets; the base station the
    other way round. ``psk`` is the pre-shared key (:func:`parse_key`).
    """

    __slots__ = ("role", "_send_key", "_recv_key")

    def __init__(self, psk: bytes, role: Role) -> None:
        if role not in ("sensor", "base"):
            raise ValueError(f"role must be 'sensor' or 'base', not {role!r}")
        self.role = role
        meas, ctrl = Mac(direction_key(psk, "meas")), Mac(direction_key(psk, "ctrl"))
        self._send_key, self._recv_key = (meas, ctrl) if role == "sensor" else (ctrl, meas)

    def seal(self, msg: bytes) -> bytes:
        """An outgoing encoded message, sealed with this end's send key."""
        return seal(self._send_key, msg)

    def verify(self, datagram: bytes) -> bytes:
        """The message bytes of an incoming datagram; WireError if it does not verify."""
        return verify(self._recv_key, datagram)


_log = logging.getLogger("wsn_ugv.auth")


class AuthDecoder(Decoder):
    """The receive path of :class:`common.wire.Decoder` with the MAC and the replay window.

    Same interface (``decode`` never raises; ``rejected`` counts by reason, with the reasons
    of :data:`AUTH_REASONS` added; one log line per reason per second), plus ``authenticated``
    and :attr:`key_mismatch`. A message is returned only if its tag verifies, it decodes
    under the schema, it is addressed to this robot and its ``(epoch, seq)`` is new.
    """

    def __init__(
        self,
        auth: ChannelAuth,
        expected: type[Measurement] | type[ControlPacket] | None = None,
        robot: str | None = None,
        mismatch_after: int = KEY_MISMATCH_AFTER,
    ) -> None:
        super().__init__(expected, robot)
        self.auth = auth
        self.window = ReplayWindow()
        self.mismatch_after = mismatch_after
        self._authenticated = 0
        self._mismatch_logged = False

    @property
    def authenticated(self) -> int:
        """Datagrams whose tag verified (they may still fail the decoder or the window)."""
        return self._authenticated

    @property
    def mac_failures(self) -> int:
        """Datagrams whose tag was missing or did not verify (``unauthenticated`` + ``bad_mac``)."""
        return self.rejected["bad_mac"] + self.rejected["unauthenticated"]

    @property
    def key_mismatch(self) -> bool:
        """True while no datagram has verified and ``mismatch_after`` have failed the MAC."""
        return self._authenticated == 0 and self.mac_failures >= self.mismatch_after

    def decode(self, data: bytes, now_ns: int = 0) -> Message | None:
        """Return the authenticated, decoded, fresh message, or None (counted and logged)."""
        try:
            body = self.auth.verify(data)
            self._authenticated += 1
            msg = decode(body, self.expected)
            if self.robot is not None and msg.robot != self.robot:
                raise WireError("wrong_robot", f"robot {msg.robot!r}, expected {self.robot!r}")
            epoch = getattr(msg, "epoch", 0)
            why = self.window.check(epoch, msg.seq)
            if why is not None:
                raise WireError("replay", why)
            self.window.update(epoch, msg.seq)
        except WireError as exc:
            self._reject(exc.reason, exc, data, now_ns)
            if not self._mismatch_logged and self.key_mismatch:
                self._mismatch_logged = True
                _log.error(
                    "auth: none of the first %d datagrams from the peer passed the MAC check "
                    "(%d bad_mac, %d unauthenticated): the peer has another key (or none: "
                    "--insecure), or someone is sending forged datagrams",
                    self.mac_failures,
                    self.rejected["bad_mac"],
                    self.rejected["unauthenticated"],
                )
            return None
        except Exception as exc:  # a bug must not kill a receive loop
            self._reject("internal", exc, data, now_ns)
            return None
        self.accepted += 1
        return msg

    def status(self) -> dict[str, object]:
        """The ``auth`` block of a process summary."""
        return {
            "enabled": True,
            "mac": "HMAC-SHA256-128",
            "key_mismatch": self.key_mismatch,
            "authenticated": self._authenticated,
            "accepted": self.accepted,
            "rejected": {r: self.rejected[r] for r in sorted(AUTH_REASONS)},
            "window": self.window.state(),
        }


def insecure_status(
    decoder: Decoder, mismatch_after: int = KEY_MISMATCH_AFTER
) -> dict[str, object]:
    """The ``auth`` block of a process that runs without a key (``--insecure``).

    A peer that seals its datagrams makes every one of them ``extra_data`` here (the tag
    follows the message): that is reported as ``key_mismatch`` too, not left a silent stall.
    """
    extra = decoder.rejected.get("extra_data", 0)
    return {
        "enabled": False,
        "key_mismatch": decoder.accepted == 0 and extra >= mismatch_after,
        "accepted": decoder.accepted,
    }


def auth_status(decoder: Decoder) -> dict[str, object]:
    """The ``auth`` block of a process summary, for either kind of decoder."""
    if isinstance(decoder, AuthDecoder):
        return decoder.status()
    return insecure_status(decoder)
