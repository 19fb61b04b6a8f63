"""Free loopback ports for tests that start servers (Zenoh peers, proxies)."""

from __future__ import annotations

from wsn_io.sockets import free_ports

__all__ = ["free_ports", "mesh_ports"]


def mesh_ports() -> dict[str, int]:
    """Listen ports for a sensor, a base station and a relay."""
    p = free_ports(3)
    return {"sensor": p[0], "base": p[1], "relay": p[2]}
