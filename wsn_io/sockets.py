"""Non-blocking UDP sockets for the shells: bind, drain a burst, send without raising."""

from __future__ import annotations

import socket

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
