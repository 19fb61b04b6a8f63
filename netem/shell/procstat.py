"""The loop thread's run-queue wait and the host's steal time, from /proc (Linux; None
elsewhere), for the service's statistics."""

from __future__ import annotations

import os

__all__ = ["schedstat_ns", "steal_ns", "delta_ms"]


def schedstat_ns() -> int | None:
    """This thread's time waiting on a run queue so far, ns (None where unknown)."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            return int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None


def steal_ns() -> int | None:
    """The host's steal time so far (vCPUs not run by the hypervisor), ns, or None."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) * 1_000_000_000 // os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def delta_ms(now: int | None, then: int | None) -> float | None:
    """``now - then`` in ms, None if either is unknown."""
    return None if now is None or then is None else (now - then) / 1e6
