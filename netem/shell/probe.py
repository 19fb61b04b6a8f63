"""Loopback probe: send numbered datagrams at a fixed rate and timestamp their return.

Used by the tests and the benchmark to measure a netem proxy from the outside.  One thread,
one UDP socket (it both sends to the proxy and is the proxy's destination), no spinning: it
sleeps in ``poll`` until the next send is due or a datagram arrives, and sends whatever is due
in a burst, so rates above ~1 kHz go out in millisecond bursts.  The one-way delay of datagram
i is ``recv_ns[i] - send_ns[i]`` (same host, same CLOCK_MONOTONIC).

With ``kernel_rx=True`` (default) arrivals are the kernel's receive timestamps
(``SO_TIMESTAMPNS``, taken when the datagram reaches the socket, on CLOCK_REALTIME, converted
with the realtime-monotonic offset read at each wake-up), so the probe's own wake-up latency
(~30 us median, more under load) is not mistaken for network delay.

Payload: 8-byte big-endian sequence number, padded to ``size`` bytes.
"""

from __future__ import annotations

import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ProbeResult", "run_probe", "open_probe_socket"]

_SEQ = struct.Struct("!Q")
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")


@dataclass
class ProbeResult:
    """Send and receive times (monotonic ns) per sequence number; -1 = never received."""

    send_ns: np.ndarray
    recv_ns: np.ndarray
    duplicates: int = 0
    foreign: int = 0
    events: dict[int, int] = field(default_factory=dict)

    @property
    def received(self) -> np.ndarray:
        """Per datagram, whether it came back."""
        return self.recv_ns >= 0

    @property
    def delays_s(self) -> np.ndarray:
        """One-way delays (s) of the datagrams received, in send order."""
        ok = self.received
        return (self.recv_ns[ok] - self.send_ns[ok]) / 1e9

    @property
    def lost(self) -> int:
        """How many datagrams never came back (dropped by the proxy, (3)-(4), or late)."""
        return int((~self.received).sum())


def open_probe_socket(host: str = "127.0.0.1") -> socket.socket:
    """A non-blocking UDP socket bound to an ephemeral port, with a 4 MB receive buffer."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, 33, 4 << 20)  # SO_RCVBUFFORCE when root
    except OSError:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind((host, 0))
    s.setblocking(False)
    return s


def run_probe(
    sock: socket.socket,
    target: tuple[str, int],
    n: int,
    rate_hz: float,
    *,
    size: int = 32,
    linger_s: float = 1.0,
    on_send: Callable[[int], None] | None = None,
    kernel_rx: bool = True,
) -> ProbeResult:
    """Send ``n`` datagrams to ``target`` at ``rate_hz``; collect replies until ``linger_s``
    after the last send (or until all are back).  ``on_send(i)`` runs before datagram i."""
    if size < _SEQ.size:
        raise ValueError(f"size must be >= {_SEQ.size}")
    send_ns = np.full(n, -1, dtype=np.int64)
    recv_ns = np.full(n, -1, dtype=np.int64)
    pad = b"\0" * (size - _SEQ.size)
    if kernel_rx:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    poller = select.poll()
    poller.register(sock.fileno(), select.POLLIN)
    res = ProbeResult(send_ns, recv_ns)
    period = 1e9 / rate_hz
    t0 = time.monotonic_ns() + 1_000_000
    i = 0
    got = 0
    end_ns: int | None = None
    while True:
        now = time.monotonic_ns()
        while i < n and t0 + int(i * period) <= now:
            if on_send is not None:
                on_send(i)
            send_ns[i] = time.monotonic_ns()
            sock.sendto(_SEQ.pack(i) + pad, target)
            i += 1
            now = time.monotonic_ns()
        if i == n and end_ns is None:
            end_ns = now + int(linger_s * 1e9)
        if end_ns is not None and (now >= end_ns or got == n):
            break
        wake = end_ns if i == n else t0 + int(i * period)
        timeout_ms = max(0, -(-(wake - now) // 1_000_000))
        if poller.poll(timeout_ms):
            # Realtime minus monotonic; NTP slews it by ppm, so per wake-up is plenty.
            off = time.time_ns() - time.monotonic_ns()
            while True:
                try:
                    if kernel_rx:
                        data, anc, _, _ = sock.recvmsg(65535, 64)
                    else:
                        data = sock.recv(65535)
                except BlockingIOError:
                    break
                t = time.monotonic_ns()
                if kernel_rx:
                    for level, kind, payload in anc:
                        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                            sec, nsec = _TIMESPEC.unpack_from(payload)
                            # Never later than now (a clock step would otherwise show).
                            t = min(t, sec * 1_000_000_000 + nsec - off)
                if len(data) < _SEQ.size:
                    res.foreign += 1
                    continue
                (seq,) = _SEQ.unpack_from(data)
                if seq >= n:
                    res.foreign += 1
                elif recv_ns[seq] >= 0:
                    res.duplicates += 1
                else:
                    recv_ns[seq] = t
                    got += 1
    return res
