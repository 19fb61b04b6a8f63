"""Datagram transports for the wall-clock shells: UDP, or Zenoh pub/sub.

A :class:`Transport` carries the opaque datagrams of :mod:`common.wire` between the sensor
node, the base station and the netem relay: :class:`UdpTransport` is a non-blocking UDP
socket on the asyncio loop, :class:`ZenohTransport` a Zenoh publisher and subscriber. Both
deliver ``on_datagram(data, arrival_ns)`` on the loop thread and offer a synchronous
:meth:`Transport.drain`. The Zenoh keys (:func:`robot_keys`), the loopback-only default
configuration (:class:`ZenohSettings`), other topologies and the threading are described
in docs/transport.md.
"""

from __future__ import annotations

import abc
import argparse
import asyncio
import json
import logging
import re
import socket
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

from common.errors import ConfigError, UsageError
from common.limits import validate_robot_id
from wsn_io.sockets import addr_str, drain, drain_stamped, enable_timestamps, send, udp_socket

_log = logging.getLogger("wsn_ugv.transport")

__all__ = [
    "Transport",
    "UdpTransport",
    "ZenohTransport",
    "ZenohSettings",
    "RobotKeys",
    "robot_keys",
    "validate_robot_id",
    "zenoh_config",
    "open_session",
    "add_zenoh_arguments",
    "settings_from_args",
    "make_transport",
    "close_at_shutdown",
    "DEFAULT_PORTS",
    "KEY_PREFIX",
]

OnDatagram = Callable[[bytes, int], None]
Role = Literal["sensor", "base", "relay"]

KEY_PREFIX = "wsn/ugv"
# Loopback ports of the default peer-to-peer mesh (see the module docstring).
DEFAULT_PORTS: dict[str, int] = {"relay": 47447, "base": 47448, "sensor": 47449}
DEFAULT_HOST = "127.0.0.1"
# A zenoh router's usual endpoint, the default connect target in client mode.
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
# One key-expression chunk: no '/', '*', '$', '#', '?', '@', whitespace or other specials.
_ENDPOINT_RE = re.compile(r"^[a-z][a-z0-9+.-]*/[^\s]+$")
# The tx queue of our priority (REAL_TIME), in batches (Zenoh's maximum, default 2), and how
# long a put waits for room before the sample is dropped (Zenoh's default 1000 us).
TX_QUEUE_BATCHES = 16
DROP_WAIT_US = 5000
# Samples queued for the loop beyond this are dropped (and counted), as a full socket buffer
# would drop them: a flood while the loop is blocked must not exhaust the memory.
MAX_QUEUE = 65536
# drain() yields the GIL up to this many times, this long, so that a sample zenoh's callback
# has stamped but not queued yet is queued first (see ZenohTransport.drain).
DRAIN_YIELDS = 3
_DRAIN_YIELD_S = 20e-6


# -- shutdown safety net ------------------------------------------------------------------------

# zenoh-python runs subscriber callbacks on non-daemon Python threads that live as long as the
# session: a process that forgets to close its session never exits (threading's shutdown waits
# for them).  So every open session is also closed when the interpreter shuts down, before the
# non-daemon threads are joined (threading._register_atexit; atexit would run too late).
_LIVE: weakref.WeakSet[Any] = weakref.WeakSet()
_hooked = False


def close_at_shutdown(obj: Any) -> None:
    """Call ``obj.close()`` at interpreter shutdown, before non-daemon threads are joined."""
    global _hooked
    _LIVE.add(obj)
    if not _hooked:
        register = getattr(threading, "_register_atexit", None)
        if register is not None:
            try:
                register(_close_all)
            except RuntimeError:  # already shutting down
                return
        _hooked = True


def _close_all() -> None:
    for obj in list(_LIVE):
        try:
            obj.close()
        except Exception:  # noqa: BLE001 - best effort at shutdown
            pass


# -- the interface ------------------------------------------------------------------------------


class Transport(abc.ABC):
    """Send and receive whole datagrams to/from the one peer of a process shell.

    ``local`` is a printable local address or endpoint; ``stats`` is a dict of counters:
    ``sent``, ``received``, ``send_errors`` (and, for Zenoh, ``queue_drops``: samples dropped
    because :data:`MAX_QUEUE` were waiting for the loop).
    """

    local: str
    stats: dict[str, int]

    @abc.abstractmethod
    def start(self, loop: asyncio.AbstractEventLoop, on_datagram: OnDatagram) -> None:
        """Begin delivering: ``on_datagram(data, arrival_ns)`` is called on the loop thread."""

    @abc.abstractmethod
    def drain(self) -> list[tuple[bytes, int]]:
        """Everything that has arrived and not been delivered yet, as (data, arrival_ns).

        Synchronous, for a shell that has kept the loop blocked; what it returns is not
        delivered again through ``on_datagram``.
        """

    @abc.abstractmethod
    def send(self, data: bytes) -> bool:
        """Send one datagram to the peer; never raises, False if it could not be sent."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop and release everything; idempotent."""

    def info(self) -> dict[str, Any]:
        """A JSON-able description for the shells' ready lines."""
        return {"local": self.local}

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- UDP ------------------------------------------------------------------------------------------


class UdpTransport(Transport):
    """A non-blocking UDP socket bound to ``listen`` that sends to ``peer``.

    The socket is bound at construction (so ``local`` has the actual port).  On readiness the
    socket is drained completely. With ``kernel_stamps`` (the sensor node's) every datagram
    carries the kernel's receive time (``SO_TIMESTAMPNS``, on CLOCK_MONOTONIC), so one read
    late (the node woke late) still has the time it arrived, before its actuation instant;
    the read's own time if the stamp is missing. Without (the base station's) a datagram has
    the time it was read: a station held off (a stall) judges a backlog by when it gets to
    it, which its staleness checks against replays after a stall rely on.
    """

    def __init__(self, listen: tuple[str, int], peer: tuple[str, int],
                 kernel_stamps: bool = False) -> None:
        self.sock: socket.socket | None = udp_socket(listen)
        self.kernel_stamps = kernel_stamps
        if kernel_stamps:
            enable_timestamps(self.sock)
        self.peer = peer
        self.local = addr_str(self.sock.getsockname())
        self.stats = {"sent": 0, "received": 0, "send_errors": 0}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._on_datagram: OnDatagram | None = None
        self._fd = -1

    def start(self, loop: asyncio.AbstractEventLoop, on_datagram: OnDatagram) -> None:
        if self.sock is None:
            raise RuntimeError("transport is closed")
        if self._loop is not None:
            raise RuntimeError("transport already started")
        self._loop, self._on_datagram = loop, on_datagram
        self._fd = self.sock.fileno()
        loop.add_reader(self._fd, self._on_readable)

    def _read(self) -> list[tuple[bytes, int]]:
        out: list[tuple[bytes, int]] = []
        if self.sock is None:
            return out
        while True:
            if self.kernel_stamps:
                batch = drain_stamped(self.sock)
            else:
                now = time.monotonic_ns()
                batch = [(d, now) for d in drain(self.sock)]
            out.extend(batch)
            if len(batch) < 1024:  # the drains' bound: below it, the queue is empty
                break
        self.stats["received"] += len(out)
        return out

    def _on_readable(self) -> None:
        cb = self._on_datagram
        assert cb is not None
        for data, t in self._read():
            # One datagram whose handling fails must not lose the rest of the batch.
            try:
                cb(data, t)
            except Exception:
                self.stats["callback_errors"] = self.stats.get("callback_errors", 0) + 1
                _log.exception("transport: the handler failed on a %d-byte datagram", len(data))

    def drain(self) -> list[tuple[bytes, int]]:
        return self._read()

    def send(self, data: bytes) -> bool:
        if self.sock is None:
            self.stats["send_errors"] += 1
            return False
        ok = send(self.sock, data, self.peer)
        self.stats["sent" if ok else "send_errors"] += 1
        return ok

    def close(self) -> None:
        if self.sock is None:
            return
        if self._loop is not None and self._fd >= 0:
            try:
                self._loop.remove_reader(self._fd)
            except (RuntimeError, ValueError):
                pass  # the loop is already closed
        self.sock.close()
        self.sock = None

    def info(self) -> dict[str, Any]:
        return {"transport": "udp", "local": self.local, "peer": addr_str(self.peer)}


# -- Zenoh: keys and settings ---------------------------------------------------------------------


@dataclass(frozen=True)
class RobotKeys:
    """The four key expressions of one robot (see the module docstring)."""

    measurement: str
    control: str
    raw_measurement: str
    raw_control: str


def robot_keys(robot: str) -> RobotKeys:
    """The key expressions of robot ``robot`` (validated)."""
    base = f"{KEY_PREFIX}/{validate_robot_id(robot)}"
    return RobotKeys(
        measurement=f"{base}/measurement",
        control=f"{base}/control",
        raw_measurement=f"{base}/raw/measurement",
        raw_control=f"{base}/raw/control",
    )


def _loopback(port: int) -> str:
    return f"tcp/{DEFAULT_HOST}:{port}"


@dataclass(frozen=True)
class ZenohSettings:
    """How a process joins the Zenoh network.

    ``listen``/``connect`` are Zenoh endpoints (``tcp/127.0.0.1:47448``); ``None`` means the
    role's loopback default (:meth:`resolve`).  ``config_file``, if set, is a Zenoh JSON5
    configuration used as is, instead of everything else here.
    """

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] | None = None
    connect: list[str] | None = None
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    config_file: str | None = None
    ports: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_PORTS))

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise ConfigError(f"zenoh mode must be 'peer' or 'client', got {self.mode!r}")
        for name in ("listen", "connect"):
            eps = getattr(self, name)
            if eps is None:
                continue
            if isinstance(eps, str):
                raise ConfigError(f"zenoh {name} must be a list of endpoints, not a string")
            object.__setattr__(self, name, [_check_endpoint(e) for e in eps])
        if self.mode == "client" and self.listen:
            raise ConfigError("zenoh client mode does not listen: drop the listen endpoints")

    def resolve(self, role: Role, relay: bool = False) -> ZenohSettings:
        """Fill unset endpoints with the loopback defaults of ``role`` (relay: one in between)."""
        if role not in ("sensor", "base", "relay"):
            raise ConfigError(f"zenoh role must be sensor, base or relay, got {role!r}")
        if self.config_file is not None:
            return self
        listen, connect = self.listen, self.connect
        if self.mode == "client":
            listen = []
            if connect is None:
                connect = [DEFAULT_ROUTER]
        else:
            p = {**DEFAULT_PORTS, **self.ports}
            if listen is None:
                listen = [_loopback(p[role])]
            if connect is None:
                targets = {
                    "relay": [],
                    "base": ["relay"] if relay else [],
                    "sensor": ["base", "relay"] if relay else ["base"],
                }[role]
                connect = [_loopback(p[t]) for t in targets]
        return replace(self, listen=list(listen), connect=list(connect))

    @classmethod
    def from_mapping(cls, m: dict[str, Any]) -> ZenohSettings:
        """From a config table (e.g. a TOML ``[zenoh]``): keys mode, listen, connect,
        multicast_scouting, gossip_scouting, config_file, ports; unknown keys are errors."""
        known = {"mode", "listen", "connect", "multicast_scouting", "gossip_scouting",
                 "config_file", "ports"}
        unknown = set(m) - known
        if unknown:
            raise ConfigError(f"unknown zenoh settings {sorted(unknown)}")
        kw = dict(m)
        if "ports" in kw:
            kw["ports"] = {**DEFAULT_PORTS, **{str(k): int(v) for k, v in kw["ports"].items()}}
        return cls(**kw)

    def as_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict (for the summaries)."""
        return asdict(self)


def _check_endpoint(e: str) -> str:
    if not isinstance(e, str) or not _ENDPOINT_RE.fullmatch(e.strip()):
        raise ConfigError(
            f"invalid zenoh endpoint {e!r}: expected PROTOCOL/ADDRESS such as tcp/127.0.0.1:47448"
        )
    return e.strip()


def zenoh_config(settings: ZenohSettings) -> Any:
    """The ``zenoh.Config`` for ``settings`` (resolve the role defaults first).

    With ``config_file`` set, that file is loaded as is.  Otherwise the config is the Zenoh
    default with explicit mode, listen and connect endpoints (``None`` counts as none: the
    Zenoh default would listen on every interface), multicast and gossip scouting set as
    asked, shared memory off (every payload goes over the endpoints given) and a deeper tx
    queue for the REAL_TIME priority our publishers use.
    """
    import zenoh

    if settings.config_file is not None:
        return zenoh.Config.from_file(settings.config_file)
    c = zenoh.Config()
    listen = [] if settings.mode == "client" else list(settings.listen or [])
    c.insert_json5("mode", json.dumps(settings.mode))
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(list(settings.connect or [])))
    c.insert_json5("scouting/multicast/enabled", json.dumps(bool(settings.multicast_scouting)))
    c.insert_json5("scouting/gossip/enabled", json.dumps(bool(settings.gossip_scouting)))
    c.insert_json5("scouting/gossip/multihop", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    c.insert_json5("adminspace/enabled", "false")
    # Zenoh's DROP congestion control drops a sample that finds the priority's tx queue full
    # (2 batches) for 1 ms: under CPU contention on 2 cores a burst of 3 back-to-back puts (the
    # relay releasing datagrams due together) lost ~2 % of them.  A 16-batch queue and a 5 ms
    # wait lost none (bursts of 32, two CPU hogs running); losses must be the model's only.
    c.insert_json5("transport/link/tx/queue/size/real_time", str(TX_QUEUE_BATCHES))
    c.insert_json5(
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop", str(DROP_WAIT_US)
    )
    return c


def open_session(settings: ZenohSettings) -> Any:
    """``zenoh.open`` for ``settings``; Zenoh's errors (endpoint in use, bad config file,
    no router in client mode) become OSError, which the shells already report."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(settings))
    except zenoh.ZError as e:
        raise OSError(f"zenoh: {e}") from None


def _endpoint_arg(text: str) -> str:
    try:
        return _check_endpoint(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_zenoh_arguments(p: argparse.ArgumentParser, *, raw_flag: bool = False) -> None:
    """Add ``--zenoh-mode``, ``--zenoh-listen``, ``--zenoh-connect``, ``--zenoh-config``
    (and, with ``raw_flag``, ``--zenoh-raw`` for the sensor node and the base station)."""
    g = p.add_argument_group(
        "zenoh transport (with --transport zenoh)",
        "Defaults: peer mode on loopback TCP only, multicast scouting off; sensor listens on\n"
        f"tcp/127.0.0.1:{DEFAULT_PORTS['sensor']}, base on :{DEFAULT_PORTS['base']}, "
        f"netem relay on :{DEFAULT_PORTS['relay']}.",
    )
    g.add_argument("--zenoh-mode", choices=("peer", "client"), default=None,
                   help="peer (default; listens and connects directly) or client (connects "
                        f"to a zenohd router, default {DEFAULT_ROUTER})")
    g.add_argument("--zenoh-listen", action="append", type=_endpoint_arg, metavar="ENDPOINT",
                   default=None,
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:47448 (repeatable; "
                        "replaces the role's default)")
    g.add_argument("--zenoh-connect", action="append", type=_endpoint_arg, metavar="ENDPOINT",
                   default=None,
                   help="endpoint to connect to (repeatable; replaces the role's default)")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="a Zenoh JSON5 config file; overrides every other --zenoh-* flag "
                        "(several machines, routers, TLS, ...)")
    if raw_flag:
        g.add_argument("--zenoh-raw", action="store_true",
                       help="publish to the raw keys wsn/ugv/<id>/raw/*: a netem relay "
                            "(wsn-ugv netem --transport zenoh) sits in between")


def settings_from_args(
    args: argparse.Namespace, role: Role, *, relay: bool | None = None,
    base: ZenohSettings | None = None,
) -> ZenohSettings:
    """ZenohSettings from the flags of :func:`add_zenoh_arguments` over ``base`` (e.g. from
    the config file), resolved for ``role``.  ``relay`` (default: ``args.zenoh_raw``) says
    whether a netem relay sits between sensor and base (it changes the default connects)."""
    s = base or ZenohSettings()
    kw: dict[str, Any] = {}
    if getattr(args, "zenoh_config", None):
        kw["config_file"] = args.zenoh_config
    if getattr(args, "zenoh_mode", None):
        kw["mode"] = args.zenoh_mode
    if getattr(args, "zenoh_listen", None) is not None:
        kw["listen"] = list(args.zenoh_listen)
    if getattr(args, "zenoh_connect", None) is not None:
        kw["connect"] = list(args.zenoh_connect)
    if kw.get("mode") == "client" and "listen" not in kw:
        kw["listen"] = None
    if relay is None:
        relay = bool(getattr(args, "zenoh_raw", False))
    return replace(s, **kw).resolve(role, relay=relay)


def make_transport(args: argparse.Namespace, role: Literal["sensor", "base"]) -> Transport:
    """The transport chosen by ``args.transport`` for a process shell: UDP from
    ``args.listen``/``args.peer``, or Zenoh from ``args.robot`` and the ``--zenoh-*`` flags."""
    kind = getattr(args, "transport", "udp")
    if kind == "udp":
        return UdpTransport(args.listen, args.peer, kernel_stamps=role == "sensor")
    if kind == "zenoh":
        raw = bool(getattr(args, "zenoh_raw", False))
        return ZenohTransport(args.robot, role, settings_from_args(args, role, relay=raw), raw)
    raise UsageError(f"unknown transport {kind!r}: give --transport udp or zenoh")


# -- Zenoh: the transport -------------------------------------------------------------------------


class ZenohTransport(Transport):
    """One robot's sensor or base side on Zenoh: publishes one key, subscribes to the other.

    ``role="sensor"`` publishes measurements and subscribes to control, ``"base"`` the other
    way round; ``raw=True`` publishes to the raw key, for a netem relay in between.  The
    session opens and the subscriber is declared at construction (samples that arrive before
    :meth:`start` wait in the queue, as they would in a socket's buffer).
    """

    def __init__(
        self,
        robot: str,
        role: Literal["sensor", "base"],
        zcfg: ZenohSettings,
        raw: bool = False,
    ) -> None:
        keys = robot_keys(robot)
        if role == "sensor":
            pub = keys.raw_measurement if raw else keys.measurement
            sub = keys.control
        elif role == "base":
            pub = keys.raw_control if raw else keys.control
            sub = keys.measurement
        else:
            raise ValueError(f"role must be 'sensor' or 'base', got {role!r}")
        settings = zcfg.resolve(role, relay=raw)
        session = open_session(settings)
        self.robot, self.role, self.raw = robot, role, raw
        self.settings = settings
        try:
            self._setup(session, sub, pub, own_session=True)
        except BaseException:
            session.close()
            raise
        close_at_shutdown(self)

    @classmethod
    def on_session(cls, session: Any, sub_key: str, pub_key: str) -> ZenohTransport:
        """A transport on an existing session (the relay's two directions share one);
        :meth:`close` then leaves the session open for its owner to close."""
        self = cls.__new__(cls)
        self.robot, self.role, self.raw, self.settings = None, None, None, None
        self._setup(session, sub_key, pub_key, own_session=False)
        return self

    def _setup(self, session: Any, sub_key: str, pub_key: str, *, own_session: bool) -> None:
        import zenoh

        self._session = session
        self._own_session = own_session
        self.sub_key, self.pub_key = sub_key, pub_key
        self.stats = {"sent": 0, "received": 0, "send_errors": 0, "queue_drops": 0}
        self._queue: deque[tuple[bytes, int]] = deque()
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._on_datagram: OnDatagram | None = None
        self._wake_pending = False
        self._closed = False
        self._inflight = 0
        self.drain_yields = DRAIN_YIELDS
        # Express: no batching (lower latency); DROP: a full queue loses the sample, as a full
        # socket buffer would, instead of blocking the shell.
        self._pub = session.declare_publisher(
            pub_key,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        before = set(threading.enumerate())
        self._sub = session.declare_subscriber(sub_key, self._on_sample)
        # zenoh runs the callback on a Python thread it starts here; close() waits for it.
        self.threads = [t for t in threading.enumerate() if t not in before]
        self.local = f"zenoh:{session.zid()} pub {pub_key} sub {sub_key}"

    # zenoh's thread ------------------------------------------------------------------------------

    def _on_sample(self, sample: Any) -> None:
        # In flight from before its arrival time is taken until it is queued (or dropped):
        # drain() waits for such a sample, which has its time but may not be queued yet.
        with self._lock:
            self._inflight += 1
        try:
            t = time.monotonic_ns()
            try:
                data = sample.payload.to_bytes()
            except Exception:  # noqa: BLE001 - never let zenoh's thread see an exception
                return
            with self._lock:
                if self._closed:
                    return
                self.stats["received"] += 1
                if len(self._queue) >= MAX_QUEUE:
                    self.stats["queue_drops"] += 1
                    return
                self._queue.append((data, t))
                loop = self._loop
                wake = loop is not None and not self._wake_pending
                if wake:
                    self._wake_pending = True
        finally:
            with self._lock:
                self._inflight -= 1
        if wake:
            try:
                loop.call_soon_threadsafe(self._deliver)  # type: ignore[union-attr]
            except RuntimeError:  # the loop is closed: the process is going away
                pass

    # the loop thread ---------------------------------------------------------------------------

    def start(self, loop: asyncio.AbstractEventLoop, on_datagram: OnDatagram) -> None:
        with self._lock:
            if self._closed:
                raise RuntimeError("transport is closed")
            if self._loop is not None:
                raise RuntimeError("transport already started")
            self._on_datagram = on_datagram
            self._loop = loop
            wake = bool(self._queue)
            self._wake_pending = wake
        if wake:
            loop.call_soon_threadsafe(self._deliver)

    def _deliver(self) -> None:
        with self._lock:
            self._wake_pending = False
            if self._closed:
                return
        cb = self._on_datagram
        q = self._queue
        assert cb is not None
        try:
            while q:
                data, t = q.popleft()
                cb(data, t)
        finally:
            # If the callback raised, deliver the rest on the next loop pass.
            if q:
                with self._lock:
                    again = not self._wake_pending and not self._closed
                    self._wake_pending = self._wake_pending or again
                if again and self._loop is not None:
                    self._loop.call_soon(self._deliver)

    def drain(self) -> list[tuple[bytes, int]]:
        """Everything queued now, as (data, arrival_ns); never waits for a sample that has
        not taken its arrival time yet.

        A sample's arrival time is taken on zenoh's callback thread once it holds the GIL,
        so a sample still waiting for the GIL has a later time than this call and is not
        this call's to return: waiting for it (as an earlier version did, 0.2-0.3 ms before
        every actuation of the sensor node) only delays what the caller does with the rest.
        Only a sample that has its time but is not queued yet (its callback in flight) is
        waited for, up to ``drain_yields`` x 20 us. The sensor node reads the queue through
        its spin before each actuation (``DeadlineTimer.sleep_until``'s ``poll``), while
        the GIL switch interval lets zenoh's thread in.
        """
        q = self._queue
        for _ in range(self.drain_yields):
            if not self._inflight:
                break
            time.sleep(_DRAIN_YIELD_S)
        out: list[tuple[bytes, int]] = []
        while q:
            out.append(q.popleft())
        return out

    def send(self, data: bytes) -> bool:
        if self._closed:
            self.stats["send_errors"] += 1
            return False
        try:
            self._pub.put(data)
        except Exception:  # noqa: BLE001 - ZError (session closed, ...) or bad payload type
            self.stats["send_errors"] += 1
            return False
        self.stats["sent"] += 1
        return True

    def matched(self) -> bool:
        """True if a subscriber for what this transport publishes is known (it is connected)."""
        if self._closed:
            return False
        try:
            st = self._pub.matching_status
        except Exception:  # noqa: BLE001
            return False
        # zenoh 1.x returns a MatchingStatus (the stubs say bool).
        return bool(getattr(st, "matching", st))

    def peers(self) -> list[str]:
        """The Zenoh ids of the peers (or routers) this session is connected to."""
        if self._closed:
            return []
        info = self._session.info
        return [str(z) for z in (*info.peers_zid(), *info.routers_zid())]

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        if self._own_session:
            try:
                # Closing the session undeclares the publisher and subscriber and stops zenoh's
                # callback thread; undeclaring them one by one first is not needed.
                self._session.close()
            except Exception:  # noqa: BLE001 - closing twice or at interpreter exit
                pass
            self.join_threads()
        self._pub = self._sub = None
        self._session = None if self._own_session else self._session

    def join_threads(self, timeout: float = 2.0) -> bool:
        """Wait for zenoh's callback thread, once the session is closed, to finish (it needs
        the GIL to exit, so it may outlive ``session.close()`` by a few ms); True if gone."""
        t_end = time.monotonic() + timeout
        for t in self.threads:
            if t is not threading.current_thread():
                t.join(max(0.0, t_end - time.monotonic()))
        self.threads = [t for t in self.threads if t.is_alive()]
        return not self.threads

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def info(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "transport": "zenoh",
            "local": self.local,
            "pub": self.pub_key,
            "sub": self.sub_key,
        }
        if self.settings is not None:
            s = self.settings
            out.update(robot=self.robot, role=self.role, raw=self.raw, mode=s.mode,
                       listen=s.listen, connect=s.connect, config_file=s.config_file)
        return out

