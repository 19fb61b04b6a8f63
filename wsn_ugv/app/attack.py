"""`wsn-ugv demo --attack RATE`: an attacker on the loopback network of a demo run.

It has no key. It sniffs the datagrams the netem proxy delivers to the sensor node and the
base station (an ``AF_PACKET`` socket on ``lo`` with a BPF filter; needs ``CAP_NET_RAW``,
i.e. root) and sends, to the sensor node's and the base station's own ports, ``RATE``
datagrams per second each, of four kinds:

* ``forged``: a well-formed message of the right type for that port (valid msgpack, a
  current-looking ``k``, a fresh ``seq``) with the trailer and a random tag -> ``bad_mac``;
* ``untagged``: the same without any tag (the pre-authentication wire format) ->
  ``unauthenticated``;
* ``tampered``: a captured datagram with one bit flipped in the message or the tag ->
  ``bad_mac``;
* ``replay``: a captured datagram sent again at least :data:`REPLAY_AGE_S` later, one at a
  time or in bursts of :data:`BURST` -> ``replay``.

More in docs/modules.md (``wsn_ugv.app.attack``).
"""

from __future__ import annotations

import collections
import ctypes
import socket
import struct
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from common.auth import OVERHEAD, TAG_LEN, TRAILER
from common.errors import WsnUgvError
from common.wire import ControlPacket, Measurement, encode

#: Expected rejection reason of each kind of datagram.
EXPECTED_REASON = {
    "forged": "bad_mac",
    "untagged": "unauthenticated",
    "tampered": "bad_mac",
    "replay": "replay",
}
KINDS = tuple(EXPECTED_REASON)
#: A replay is of a datagram captured at least this long ago (so the original was received).
REPLAY_AGE_S = 0.2
#: Datagrams in a replay burst; one replay in BURST_EVERY is a burst.
BURST = 20
BURST_EVERY = 10
ETH_P_ALL = 0x0003
SO_ATTACH_FILTER = 26
PACKET_OUTGOING = 4


class CaptureError(WsnUgvError, OSError):
    """The capture socket cannot be opened (no CAP_NET_RAW, no AF_PACKET): run as root or
    give the interpreter CAP_NET_RAW."""


def _bpf_udp_dst(ports: list[int]) -> bytes:
    """A classic BPF program: IPv4, UDP, first fragment, destination port in ``ports``."""
    n = len(ports)
    drop = 8 + n  # index of "ret #0"
    prog: list[tuple[int, int, int, int]] = [
        (0x28, 0, 0, 12),  # ldh [12]            ethertype
        (0x15, 0, drop - 2, 0x0800),  # jeq IPv4
        (0x30, 0, 0, 23),  # ldb [23]            IP protocol
        (0x15, 0, drop - 4, 17),  # jeq UDP
        (0x28, 0, 0, 20),  # ldh [20]            fragment offset
        (0x45, drop - 6, 0, 0x1FFF),  # jset -> drop
        (0xB1, 0, 0, 14),  # ldxb 4*([14]&0xf)   IP header length
        (0x48, 0, 0, 16),  # ldh [x+16]          UDP destination port
    ]
    for i, p in enumerate(ports):
        here = 8 + i
        prog.append((0x15, (drop + 1) - here - 1, 0, p))  # jeq port -> accept
    prog[-1] = (0x15, 1, 0, ports[-1])  # the last one: accept or fall through to drop
    prog.append((0x06, 0, 0, 0))  # ret #0 (drop)
    prog.append((0x06, 0, 0, 0x40000))  # ret #262144 (accept)
    assert len(prog) == drop + 2
    return b"".join(struct.pack("HBBI", *ins) for ins in prog)


class Capture(threading.Thread):
    """Sniffs UDP datagrams on ``lo`` by (source port, destination port) route.

    ``routes`` maps a name to ``(src_port, dst_port)``; ``captured[name]`` keeps the last
    ``keep`` payloads with their capture time (``time.monotonic()``).
    """

    def __init__(self, routes: dict[str, tuple[int, int]], keep: int = 256) -> None:
        super().__init__(daemon=True)
        self.routes = {v: k for k, v in routes.items()}
        self.captured: dict[str, collections.deque[tuple[float, bytes]]] = {
            k: collections.deque(maxlen=keep) for k in routes
        }
        self.count = dict.fromkeys(routes, 0)
        self._halt = threading.Event()
        self._lock = threading.Lock()
        try:
            self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        except (OSError, AttributeError) as e:
            raise CaptureError(f"cannot capture on lo (needs CAP_NET_RAW, i.e. root): {e}") from e
        self.filtered = self._attach_filter(sorted({d for _, d in routes.values()}))
        self.sock.bind(("lo", 0))
        self.sock.settimeout(0.1)

    def _attach_filter(self, ports: list[int]) -> bool:
        code = _bpf_udp_dst(ports)
        buf = ctypes.create_string_buffer(code)
        self._bpf = buf  # kept alive for the kernel's copy (setsockopt copies it at once)
        fprog = struct.pack("HL", len(code) // 8, ctypes.addressof(buf))
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
            return True
        except OSError:
            return False  # filtered in Python below instead

    def run(self) -> None:
        while not self._halt.is_set():
            try:
                frame, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            # lo shows each packet twice (outgoing, then incoming): keep one.
            if addr[2] == PACKET_OUTGOING or len(frame) < 14 + 20 + 8:
                continue
            if frame[12:14] != b"\x08\x00" or frame[23] != 17:
                continue
            ihl = (frame[14] & 0x0F) * 4
            u = 14 + ihl
            sport, dport, ulen = struct.unpack_from("!HHH", frame, u)
            name = self.routes.get((sport, dport))
            if name is None:
                continue
            payload = bytes(frame[u + 8 : u + ulen])
            with self._lock:
                self.captured[name].append((time.monotonic(), payload))
                self.count[name] += 1

    def pick(self, name: str, rng: np.random.Generator, older_than: float = 0.0) -> bytes | None:
        """A random captured datagram of route ``name`` captured ``older_than`` s ago."""
        t_max = time.monotonic() - older_than
        with self._lock:
            pool = [d for t, d in self.captured[name] if t <= t_max]
        if not pool:
            return None
        return pool[int(rng.integers(0, len(pool)))]

    def stop(self) -> None:
        """Stop the thread and wait for it (2 s at most)."""
        self._halt.set()
        self.join(timeout=2)
        self.sock.close()


def _base_done(steps_csv: Path) -> bool:
    """Whether the base station's streamed trace already shows the path end."""
    try:
        with open(steps_csv, "rb") as f:
            header = f.readline().decode().rstrip("\r\n").split(",")
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 4096))
            tail = f.read().decode(errors="replace").splitlines()
    except OSError:
        return False
    if "done" not in header or len(tail) < 2:
        return False
    i = header.index("done")
    row = tail[-1].split(",")
    return len(row) == len(header) and row[i] == "True"


class Attack(threading.Thread):
    """The attacker of a demo run (see the module docstring).

    ``targets`` maps ``"sensor"``/``"base"`` to ``(victim port, proxy port it receives
    from)``; ``rate`` is datagrams (or bursts) per second to each victim.
    """

    def __init__(
        self,
        targets: dict[str, tuple[int, int]],
        rate: float,
        seed: int,
        steps_csv: Path,
        robot: str = "ugv1",
        rows: int = 40,
        N: int = 2,
    ) -> None:
        super().__init__(daemon=True)
        self.targets = targets
        self.period = 1.0 / rate
        self.rng = np.random.default_rng([seed, 98])
        self.steps_csv = steps_csv
        self.robot = robot
        self.rows = rows
        self.N = N
        self.capture = Capture({name: (src, dst) for name, (dst, src) in targets.items()})
        self.sent = {name: dict.fromkeys(KINDS, 0) for name in targets}
        self.bursts = dict.fromkeys(targets, 0)
        self.send_errors = 0
        self.started_at: float | None = None
        self.stopped_at: float | None = None
        self.stop_reason = "not started"
        self._halt = threading.Event()

    def start(self) -> None:
        self.capture.start()
        super().start()

    def _forged(self, name: str) -> bytes:
        rng = self.rng
        seq = int(rng.integers(0, 2**31))
        k = int(rng.integers(0, 200))
        if name == "base":
            w = (float(rng.normal()), float(rng.normal()))
            msg: Measurement | ControlPacket = Measurement(self.robot, seq, k, 1, w, k - 1)
        else:
            u = rng.uniform(-12, 12, size=(self.rows, 2))
            msg = ControlPacket.from_array(self.robot, seq, k, 1, u, self.N)
        return encode(msg)

    def _one(self, name: str) -> list[tuple[str, bytes]]:
        rng = self.rng
        kind = KINDS[int(rng.integers(0, len(KINDS)))]
        if kind == "forged":
            return [(kind, self._forged(name) + TRAILER + rng.bytes(TAG_LEN))]
        if kind == "untagged":
            return [(kind, self._forged(name))]
        if kind == "tampered":
            d = self.capture.pick(name, rng)
            if d is None or len(d) <= OVERHEAD:
                return []
            # Any byte but the two trailer bytes (a flip there reads as untagged instead).
            choices = len(d) - 2
            i = int(rng.integers(0, choices))
            if i >= len(d) - OVERHEAD:
                i += 2
            bad = bytearray(d)
            bad[i] ^= 1 << int(rng.integers(0, 8))
            return [(kind, bytes(bad))]
        d = self.capture.pick(name, rng, REPLAY_AGE_S)
        if d is None:
            return []
        if int(rng.integers(0, BURST_EVERY)) == 0:
            self.bursts[name] += 1
            return [(kind, d)] * BURST
        return [(kind, d)]

    def run(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            # Wait for a genuine datagram of each direction (none to capture before).
            while not self._halt.is_set() and not all(self.capture.count.values()):
                self._halt.wait(0.02)
            self._halt.wait(REPLAY_AGE_S)
            self.started_at = time.monotonic()
            self.stop_reason = "stopped"
            nxt = time.monotonic()
            polled = 0.0
            while not self._halt.is_set():
                now = time.monotonic()
                if now - polled > 0.05:
                    polled = now
                    if _base_done(self.steps_csv):
                        self.stop_reason = "path end"
                        break
                for name, (port, _) in self.targets.items():
                    for kind, data in self._one(name):
                        try:
                            s.sendto(data, ("127.0.0.1", port))
                            self.sent[name][kind] += 1
                        except OSError:
                            self.send_errors += 1
                nxt += self.period
                self._halt.wait(max(0.0, nxt - time.monotonic()))
        finally:
            self.stopped_at = time.monotonic()
            s.close()

    def stop(self) -> None:
        """Stop the thread and wait for it (2 s at most)."""
        self._halt.set()
        self.join(timeout=2)
        self.capture.stop()

    def expected(self) -> dict[str, dict[str, int]]:
        """Per victim, the rejections each reason should have counted."""
        out: dict[str, dict[str, int]] = {}
        for name, by_kind in self.sent.items():
            exp = collections.Counter()
            for kind, n in by_kind.items():
                exp[EXPECTED_REASON[kind]] += n
            out[name] = {r: exp[r] for r in sorted(set(EXPECTED_REASON.values()))}
        return out

    def report(
        self, rejected: dict[str, dict[str, int] | None], restarted: Iterable[str] = ()
    ) -> dict[str, Any]:
        """The ``attack`` block of summary.json; ``rejected``: each victim's counts.

        A victim in ``restarted`` (``demo --fault`` restarted it during the run) reports
        the rejections of its last boot only, and missed what was sent while it was down:
        for it the check is that no reason counted more than was sent for it (a genuine
        datagram rejected would add one), not equality.
        """
        expected = self.expected()
        observed = {
            name: {r: int((rejected.get(name) or {}).get(r, 0)) for r in expected[name]}
            for name in expected
        }
        partial = sorted(set(restarted) & set(expected))
        total = sum(sum(v.values()) for v in self.sent.values())
        matched = total > 0 and all(
            observed[n] == expected[n]
            if n not in partial
            else all(observed[n][r] <= expected[n][r] for r in expected[n])
            for n in expected
        )
        return {
            "sent": self.sent,
            "total": total,
            "bursts": self.bursts,
            "burst_size": BURST,
            "send_errors": self.send_errors,
            "captured": dict(self.capture.count),
            "bpf_filter": self.capture.filtered,
            "duration_s": (
                None
                if self.started_at is None or self.stopped_at is None
                else self.stopped_at - self.started_at
            ),
            "stop_reason": self.stop_reason,
            "expected_rejected": expected,
            "observed_rejected": observed,
            "last_boot_only": partial,
            "matched": matched,
        }
