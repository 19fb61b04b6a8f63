"""Argument types and limits shared by ``netem`` and ``netem-ctl`` (the link parameters'
own are derived from :class:`common.link_params.LinkParams`).

Standard library only, so that ``netem-ctl`` starts fast (the proxy itself needs scipy).
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import os
import re
import socket
import sys
import time

from common.errors import UsageError
from common.limits import MAX_SECONDS

__all__ = [
    "parse_addr", "DEFAULT_HOST", "MAX_SECONDS", "MAX_ADVANCE_NS",
    "bind_addr_arg", "dest_addr_arg", "seconds_arg", "positive_seconds_arg", "seed_arg",
    "name_arg", "advance_arg", "rt_priority_arg", "threshold_ms_arg",
    "spin_us_arg", "cpus_arg", "positive_float_arg",
    "use_rt_priority", "add_config_argument", "config_flags",
]

DEFAULT_HOST = "127.0.0.1"
MAX_ADVANCE_NS = 5_000_000
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
# Host names: RFC 1123 labels, plus '_' (docker compose service names use it).
_HOST_RE = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9_]([A-Za-z0-9_-]{0,61}[A-Za-z0-9_])?"
                      r"(\.[A-Za-z0-9_]([A-Za-z0-9_-]{0,61}[A-Za-z0-9_])?)*$")


def parse_addr(text: str, *, allow_port0: bool = True) -> tuple[str, int]:
    """Parse ``HOST:PORT``, ``:PORT`` or ``PORT`` into an IPv4 address and a port.

    A missing host means 127.0.0.1. HOST may be an IPv4 literal or a host name, which
    is resolved now through the system resolver (``/etc/hosts`` first), so service
    names work in docker compose and in network namespaces with their own hosts file.
    Port 0 (an ephemeral port) is only valid for sockets that are bound, not for
    destinations.
    """
    s = text.strip()
    host, sep, port_s = s.rpartition(":")
    if not sep:
        host, port_s = "", s
    host = host or DEFAULT_HOST
    if host == "localhost":
        host = DEFAULT_HOST
    try:
        port = int(port_s)
    except ValueError:
        raise UsageError(f"invalid address {text!r}: port must be an integer (HOST:PORT)") from None
    lo = 0 if allow_port0 else 1
    if not lo <= port <= 65535:
        raise UsageError(f"invalid address {text!r}: port must be in {lo}..65535")
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        # An all-numeric name is a malformed IPv4 literal, not a host name (the
        # resolver would read "1.2.3" as 1.2.0.3).
        if not _HOST_RE.match(host) or host.replace(".", "").isdigit():
            raise UsageError(
                f"invalid address {text!r}: host must be an IPv4 address such as 127.0.0.1 "
                "or a host name"
            ) from None
        host = _resolve(host, text)
    return host, port


def _resolve(host: str, text: str) -> str:
    """The host's IPv4 address. WSN_UGV_RESOLVE_TIMEOUT (seconds, default 0) keeps
    retrying, for containers that start before their peers' names exist in DNS."""
    try:
        patience = float(os.environ.get("WSN_UGV_RESOLVE_TIMEOUT", "0"))
    except ValueError:
        patience = 0.0
    deadline = time.monotonic() + max(0.0, patience)
    while True:
        try:
            return socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
        except (socket.gaierror, UnicodeError, IndexError):
            if time.monotonic() >= deadline:
                raise UsageError(
                    f"invalid address {text!r}: cannot resolve host {host!r} (give an IPv4 "
                    "address, or set WSN_UGV_RESOLVE_TIMEOUT=S to wait for the name)"
                ) from None
            time.sleep(0.25)


def use_rt_priority(priority: int | None) -> int | None:
    """Run this process under SCHED_FIFO ``priority`` (needs root); the priority, or None."""
    if priority is None:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        print(f"netem: warning: cannot use SCHED_FIFO {priority}: {e}", file=sys.stderr)
        return None
    return priority


def bind_addr_arg(text: str) -> tuple[str, int]:
    """argparse type: HOST:PORT to bind (port 0 picks a free one)."""
    try:
        return parse_addr(text, allow_port0=True)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def dest_addr_arg(text: str) -> tuple[str, int]:
    """argparse type: HOST:PORT to send to (port 1-65535)."""
    try:
        return parse_addr(text, allow_port0=False)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def seconds_arg(text: str) -> float:
    """argparse type: seconds in [0, MAX_SECONDS]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(v) or not 0.0 <= v <= MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"{text!r}: seconds must be in [0, {MAX_SECONDS:g}]")
    return v


def seed_arg(text: str) -> int:
    """argparse type: a random seed >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer seed") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: the seed must be >= 0")
    return v


def name_arg(text: str) -> str:
    """argparse type: a direction name, 1-32 of [A-Za-z0-9_-], not both/all."""
    if not _NAME_RE.match(text) or text in ("both", "all"):
        raise argparse.ArgumentTypeError(
            f"{text!r}: a direction name is 1-32 characters of [A-Za-z0-9_-], not both/all"
        )
    return text


def advance_arg(text: str) -> str | int:
    """argparse type: the timer advance, 'auto' or microseconds (returned in ns)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: use 'auto' or microseconds") from None
    if not math.isfinite(v) or not 0 <= v <= MAX_ADVANCE_NS / 1e3:
        raise argparse.ArgumentTypeError(
            f"{text!r}: the timer advance must be in [0, {MAX_ADVANCE_NS / 1e3:g}] us"
        )
    return int(v * 1e3)


def rt_priority_arg(text: str) -> int | None:
    """argparse type: a SCHED_FIFO priority, 1-99, or 'off' (None: the normal policy)."""
    if text.strip().lower() in ("off", "none", "0"):
        return None
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer priority") from None
    if not 1 <= v <= 99:
        raise argparse.ArgumentTypeError(f"{text!r}: SCHED_FIFO priorities are 1..99")
    return v


def spin_us_arg(text: str) -> int:
    """argparse type: a release spin in us, 0-2000 (returned in ns)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of us") from None
    if not math.isfinite(v) or not 0 <= v <= 2000:
        raise argparse.ArgumentTypeError(f"{text!r}: the release spin must be in [0, 2000] us")
    return int(v * 1e3)


def positive_float_arg(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def cpus_arg(text: str) -> set[int]:
    """argparse type: a CPU list such as '1' or '0,2-3' (a subset of the CPUs online)."""
    cpus: set[int] = set()
    try:
        for part in text.split(","):
            a, _, b = part.strip().partition("-")
            cpus.update(range(int(a), int(b or a) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a CPU list like 0,2-3") from None
    if not cpus or min(cpus) < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a CPU list like 0,2-3")
    return cpus


def threshold_ms_arg(text: str) -> float:
    """argparse type: a stall threshold, ms in [0.05, 10000]."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of ms") from None
    if not math.isfinite(v) or not 0.05 <= v <= 10_000:
        raise argparse.ArgumentTypeError(f"{text!r}: the threshold must be in [0.05, 10000] ms")
    return v


def positive_seconds_arg(text: str) -> float:
    """argparse type: seconds > 0 (and <= MAX_SECONDS)."""
    v = seconds_arg(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0 seconds")
    return v


def add_config_argument(p: argparse.ArgumentParser) -> None:
    """``--config FILE``, repeatable: the one spelling of the flag for every command and
    process (common.config.read_config_text merges several files in order)."""
    p.add_argument("--config", action="append", default=None, metavar="FILE",
                   help="TOML file merged over the defaults; repeatable: a later file "
                        "overrides an earlier one key by key")


def config_flags(config: str | list[str] | None) -> list[str]:
    """The ``--config`` flags that pass ``config`` (None, a file or files) on to a child
    process."""
    paths = [config] if isinstance(config, str) else list(config or [])
    return [a for c in paths for a in ("--config", str(c))]
