"""Free loopback ports for tests that start servers (Zenoh peers, proxies)."""

from __future__ import annotations

import socket


def free_ports(n: int) -> list[int]:
    """n distinct ports that were free on 127.0.0.1 a moment ago."""
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def mesh_ports() -> dict[str, int]:
    """Listen ports for a sensor, a base station and a relay."""
    p = free_ports(3)
    return {"sensor": p[0], "base": p[1], "relay": p[2]}
