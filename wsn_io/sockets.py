"""Non-blocking UDP sockets for the shells: bind, drain a burst, send without raising."""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Iterable

from common.limits import MAX_DATAGRAM

SOCKET_BUFFER = 1 << 20


def addr_str(addr: tuple[str, int]) -> str:
    """``host:port`` of an address tuple."""
    return f"{addr[0]}:{addr[1]}"


def udp_socket(addr: tuple[str, int]) -> socket.socket:
    """A non-blocking UDP socket bound to addr, with room for bursts."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER)
        s.bind(addr)
    except OSError:
        s.close()
        raise
    s.setblocking(False)
    return s


# One receive buffer for the (single-threaded) loop: recvfrom(n) allocates and
# frees n bytes per call, about 40 us after an idle period, on the actuation path.
_RECV_BUF = bytearray(MAX_DATAGRAM)
_RECV_VIEW = memoryview(_RECV_BUF)


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)


def enable_timestamps(sock: socket.socket) -> None:
    """Ask the kernel to stamp every datagram with its receive time (``SO_TIMESTAMPNS``)."""
    sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)


#: A CLOCK_REALTIME read between two CLOCK_MONOTONIC reads this close is taken at once.
OFFSET_SPAN_NS = 2_000


def realtime_offset_ns(tries: int = 3) -> int:
    """CLOCK_REALTIME minus CLOCK_MONOTONIC now, for :func:`kernel_time_ns`; NTP slews it by
    parts per million, so once per batch of reads is plenty.

    The realtime clock is read between two monotonic reads and set against their midpoint,
    the tightest pair of ``tries``: a process preempted between two plain reads (a loaded
    host, a node without SCHED_FIFO) would shift every stamp of the batch by the time it
    was off the CPU, and a packet that arrived before a deadline would be stamped after it.
    """
    mono, real = time.monotonic_ns, time.time_ns
    best_span, best = -1, 0
    for _ in range(max(1, tries)):
        a = mono()
        r = real()
        b = mono()
        if best_span < 0 or b - a < best_span:
            best_span, best = b - a, r - (a + b) // 2
        if best_span <= OFFSET_SPAN_NS:
            break
    return best


def kernel_time_ns(anc: Iterable[tuple[int, int, bytes]], now_ns: int, off_ns: int) -> int:
    """A datagram's arrival on CLOCK_MONOTONIC: the kernel's receive stamp from ``recvmsg``'s
    ancillary data (CLOCK_REALTIME, less ``off_ns``), so that a datagram read late still has
    the time it arrived; ``now_ns`` (the read's own time) if the stamp is missing or from a
    stepped clock (not in [now - 1 s, now])."""
    for level, kind, payload in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(payload)
            t = sec * 1_000_000_000 + nsec - off_ns
            if now_ns - 1_000_000_000 <= t <= now_ns:
                return t
    return now_ns


def drain_stamped(sock: socket.socket, limit: int = 1024) -> list[tuple[bytes, int]]:
    """Every datagram queued on the socket now, with its arrival time (:func:`kernel_time_ns`;
    call :func:`enable_timestamps` once on the socket first); bounded like :func:`drain`."""
    out = []
    off = realtime_offset_ns()
    mono = time.monotonic_ns
    for _ in range(limit):
        try:
            n, anc, _, _ = sock.recvmsg_into((_RECV_VIEW,), _ANC_SIZE)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:
            continue
        out.append((bytes(_RECV_VIEW[:n]), kernel_time_ns(anc, mono(), off)))
    return out


def drain(sock: socket.socket, limit: int = 1024) -> list[bytes]:
    """Every datagram queued on the socket now (bounded, so a flood cannot stall us)."""
    out = []
    for _ in range(limit):
        try:
            n, _ = sock.recvfrom_into(_RECV_VIEW)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:
            # e.g. ECONNREFUSED from an earlier send to a closed port: not our input.
            continue
        out.append(bytes(_RECV_VIEW[:n]))
    return out


def send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> bool:
    """sendto that never raises: a full buffer or an absent peer is a lost datagram."""
    try:
        sock.sendto(data, addr)
        return True
    except OSError:
        return False


def free_ports(n: int, kind: socket.SocketKind = socket.SOCK_STREAM,
               host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct ports of ``kind`` (TCP by default, ``socket.SOCK_DGRAM`` for UDP) that
    the kernel had free on ``host`` a moment ago: each bound to port 0 together, then
    closed, so that a measurement or a test never takes a fixed port another run holds."""
    socks: list[socket.socket] = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, kind)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()
