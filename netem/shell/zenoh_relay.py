"""The netem proxy for Zenoh: a relay from the raw keys to the impaired keys of one robot.

The sensor node and the base station publish to ``wsn/ugv/<id>/raw/measurement`` and
``wsn/ugv/<id>/raw/control`` (``--transport zenoh --zenoh-raw``); this relay subscribes to
both, stamps each sample on arrival (``time.monotonic_ns()`` on zenoh's callback thread),
feeds it to the same sans-IO :class:`netem.link.Link` as the UDP proxy (eq. (2) delay, eqs.
(3)-(4) Bernoulli loss; ``sc`` = stream 0 for measurements, ``ca`` = stream 1 for control,
``SeedSequence([seed, stream, 0|1])``) and republishes it at its release time to
``wsn/ugv/<id>/measurement`` or ``wsn/ugv/<id>/control``, the keys the receivers subscribe to.

It is the Zenoh port of the same :class:`netem.engine.NetemEngine` as the UDP proxy, driven by
the same :class:`netem.shell.service.NetemService`: the one re-armed timerfd
(:class:`~wsn_io.rtclock.AbsTimer`) with the learnt ``--timer-advance``, the
added-error accounting (actual publish time - scheduled release), the stall monitor, the UDP
``--control`` endpoint (``netem-ctl`` works unchanged), the trace (header
``direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate,queue_ns,drop_reason``) and the
``--stats`` JSON.  Only the
ports differ: a Zenoh subscriber in and a Zenoh publisher (express, drop on congestion) out.

What the receivers see is the model's delay plus the relay's added error plus one Zenoh hop
(relay -> receiver, ~0.1-0.3 ms on loopback); the hop sender -> relay happens before
``t_in_ns`` and is not part of the emulated delay.

``python -m netem.shell.zenoh_relay --robot ugv1 --sc-eta 0.02 --sc-phi 0.01 --sc-loss 0.1 ...``, or
``wsn-ugv netem --transport zenoh ...``.  It prints ``netem: ready {json}`` on stderr when it
is ready; SIGINT/SIGTERM flush the trace, print and write the statistics, close the Zenoh
session and exit 0.  Zenoh endpoints: see
:mod:`wsn_io.transport` (default: peer, listening on
tcp/127.0.0.1:47447, multicast scouting off).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import os
import signal
import sys
from functools import partial
from typing import Any

from netem.delay import ShiftedExponentialDelay
from netem.engine import NetemEngine
from netem.link import Link
from netem.loss import BernoulliLoss
from netem.shell.flags import (
    DEFAULT_SPIN_NS,
    STREAMS,
    UsageError,
    add_model_arguments,
    add_output_arguments,
    fail,
    link_from_args,
)
from netem.shell.outputs import (
    addr_str,
    check_stats_dir,
    open_trace,
    report_stats,
    udp_socket,
    wait_for_stop,
)
from netem.shell.service import NetemService
from netem.shell.trace import TraceWriter
from wsn_io.hostprobe import apply_realtime, undo_realtime
from wsn_io.keyfiles import control_token_for
from wsn_io.transport import (
    ZenohSettings,
    ZenohTransport,
    add_zenoh_arguments,
    close_at_shutdown,
    open_session,
    robot_keys,
    settings_from_args,
    validate_robot_id,
)

__all__ = ["ZenohRelay", "add_arguments", "run", "main"]

# Flags of netem/shell/proxy.py's UDP modes, meaningless here (set only when both share a parser).
_UDP_FLAGS = ("listen", "forward", "sensor_side", "base_side", "sensor", "base")


def _publisher(transport: ZenohTransport) -> Any:
    def send(data: bytes) -> None:
        if not transport.send(data):
            raise OSError("zenoh put failed")

    return send


class ZenohRelay:
    """The two directions of one robot between raw and impaired keys, on one Zenoh session.

    ``models`` maps ``"sc"``/``"ca"`` to ``(delay, loss probability)`` or to a ready
    :class:`netem.link.Link`.  The session opens and the subscribers are declared at
    construction (samples wait until :meth:`start`); the other keyword arguments are those
    of :class:`netem.shell.service.NetemService`.
    """

    def __init__(
        self,
        robot: str,
        zcfg: ZenohSettings,
        models: dict[str, tuple[ShiftedExponentialDelay | None, float] | Link],
        seed: int = 0,
        *,
        trace: TraceWriter | None = None,
        control_sock: Any = None,
        timer: str = "timerfd",
        stall_monitor: bool = True,
        advance: str | int = "auto",
        stall_threshold_ms: float = 5.0,
        sink: Any = None,
        control_token: bytes | None = None,
        spin_ns: int = DEFAULT_SPIN_NS,
        host_probe: bool = True,
        max_rate_hz: float | None = None,
    ) -> None:
        keys = robot_keys(robot)
        unknown = set(models) - set(STREAMS)
        if unknown:
            raise UsageError(f"unknown directions {sorted(unknown)}; use sc and ca")
        self.robot = robot
        self.settings = zcfg.resolve("relay")
        self.links: dict[str, Link] = {}
        for d, m in models.items():
            if isinstance(m, Link):
                if m.direction != d:
                    raise UsageError(f"link {m.direction!r} given for direction {d!r}")
                self.links[d] = m
            else:
                delay, loss = m
                self.links[d] = Link(d, delay, BernoulliLoss(loss), seed, STREAMS[d],
                                     keep_records=False)
        self.engine = NetemEngine(self.links.values())
        self.keys = {
            "sc": (keys.raw_measurement, keys.measurement),
            "ca": (keys.raw_control, keys.control),
        }
        self._service_kw = dict(trace=trace, control_sock=control_sock, timer=timer,
                                stall_monitor=stall_monitor, advance=advance,
                                stall_threshold_ms=stall_threshold_ms, sink=sink,
                                control_token=control_token, spin_ns=spin_ns,
                                host_probe=host_probe, max_rate_hz=max_rate_hz)
        self.trace = trace
        self.service: NetemService | None = None
        self._closed = False
        self.session = open_session(self.settings)
        try:
            self.ports = {
                d: ZenohTransport.on_session(self.session, *self.keys[d]) for d in self.links
            }
        except BaseException:
            self.session.close()
            raise
        self.zid = str(self.session.zid())
        close_at_shutdown(self)

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start relaying on ``loop`` (call it from a coroutine running on that loop)."""
        if self._closed:
            raise RuntimeError("relay is closed")
        if self.service is not None:
            raise RuntimeError("relay already started")
        if asyncio.get_running_loop() is not loop:
            raise RuntimeError("start(loop) must be called on the running loop")
        self.service = NetemService(
            self.engine,
            {d: _publisher(port) for d, port in self.ports.items()},
            extra_stats=self._zenoh_stats,
            **self._service_kw,  # type: ignore[arg-type]
        )
        self.service.start()
        for d, port in self.ports.items():
            port.start(loop, partial(self._feed, d))

    def _feed(self, direction: str, data: bytes, t_ns: int) -> None:
        if self.service is not None:
            self.service.feed(direction, data, t_ns)

    @property
    def timer_backend(self) -> str | None:
        """The release timer in use once started (``timerfd`` or ``asyncio``), else None."""
        return None if self.service is None else self.service.timer_backend

    def ready_info(self) -> dict[str, Any]:
        """The ``netem: ready`` object (without pid and control, which the shell adds)."""
        s = self.settings
        return {
            "transport": "zenoh",
            "robot": self.robot,
            "links": {
                d: {"in": self.keys[d][0], "out": self.keys[d][1], **link.config()}
                for d, link in self.links.items()
            },
            "zenoh": {"zid": self.zid, "mode": s.mode, "listen": s.listen,
                      "connect": s.connect, "config_file": s.config_file},
            "timer": self.timer_backend,
        }

    def _zenoh_stats(self) -> dict[str, Any]:
        return {
            "transport": "zenoh",
            "robot": self.robot,
            "zenoh": {
                "zid": self.zid,
                "keys": {d: {"in": k[0], "out": k[1]} for d, k in self.keys.items()},
                "ports": {d: dict(p.stats) for d, p in self.ports.items()},
            },
        }

    def stats(self, events: int = 100) -> dict[str, Any]:
        """The service's statistics, plus the Zenoh keys and per-port counters."""
        if self.service is not None:
            return self.service.stats(events)
        return {**self.engine.stats(), **self._zenoh_stats()}

    def close(self) -> None:
        """Stop receiving, close the session, account for pending datagrams, flush the trace;
        idempotent."""
        if self._closed:
            return
        self._closed = True
        for p in self.ports.values():
            p.close()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 - already closed
            pass
        for p in self.ports.values():
            p.join_threads()
        if self.service is not None:
            self.service.close()
        elif self.trace is not None:
            self.trace.close()


# -- command line ---------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the relay's own flags, ``--robot`` and the ``--zenoh-*`` flags.

    The model, seed, trace, stats, control and timer flags are shared with the UDP proxy
    (:mod:`netem.shell.service`), with the same names and meanings; :mod:`netem.shell.cli` mounts
    both ports' flags for ``wsn-ugv netem`` / ``python -m netem --transport zenoh``.
    """
    parser.add_argument("--robot", type=_robot_arg, default="ugv1",
                        help="robot id: the keys wsn/ugv/<id>/... (default ugv1)")
    add_zenoh_arguments(parser)


def _robot_arg(text: str) -> str:
    try:
        return validate_robot_id(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


async def _amain(args: argparse.Namespace, settings: ZenohSettings,
                 models: dict[str, Link]) -> int:
    from wsn_io.viz import sink_from_args

    loop = asyncio.get_running_loop()
    control = None
    trace: TraceWriter | None = None
    relay: ZenohRelay | None = None
    sink = sink_from_args(args, "netem")
    # Before the session opens, so that zenoh's threads (which stamp the arrivals and hold
    # the GIL for the callbacks) inherit the priority and CPUs: a callback thread preempted
    # by another process while it holds the GIL would hold back every release.
    realtime = apply_realtime("netem", args.rt_priority, args.cpus)
    rt = realtime["rt_priority"]
    try:
        token = control_token_for(args, "netem")
        if getattr(args, "control", None) is not None:
            control = udp_socket(args.control)
        check_stats_dir(getattr(args, "stats", None))
        trace = open_trace(getattr(args, "trace", None))
        relay = ZenohRelay(
            args.robot, settings, models, args.seed,
            trace=trace, control_sock=control, timer=args.timer,
            stall_monitor=args.stall_monitor, advance=args.timer_advance,
            stall_threshold_ms=args.stall_threshold_ms, sink=sink, control_token=token,
            spin_ns=args.release_spin, host_probe=args.host_probe,
            max_rate_hz=args.max_rate,
        )
    except (OSError, ValueError) as e:  # e.g. a zenoh endpoint in use, a bad config file
        if control is not None:
            control.close()
        if trace is not None:
            trace.close()
        sink.close()
        undo_realtime(realtime)
        print(f"netem: error: {e}", file=sys.stderr)
        return 1

    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        # Startup garbage is long-lived: collect before anything is timed (as the UDP proxy).
        gc.collect()
        gc.freeze()
        relay.start(loop)
        if args.timer == "timerfd" and relay.timer_backend != "timerfd":
            print("netem: warning: timerfd unavailable, using asyncio timers", file=sys.stderr)
        ready = relay.ready_info()
        ready["control"] = addr_str(control.getsockname()) if control else None
        ready["rt_priority"] = rt
        ready["realtime"] = realtime
        ready["pid"] = os.getpid()
        print("netem: ready " + json.dumps(ready), file=sys.stderr, flush=True)
        await wait_for_stop(stop, args.duration, args.stop_when)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        relay.close()
        sink.close()
    report_stats(args, relay.stats(), rt)
    if control is not None:
        control.close()
    undo_realtime(realtime)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the relay for parsed ``args`` (see :func:`add_arguments`); return the exit code."""
    udp = [f"--{n.replace('_', '-')}" for n in _UDP_FLAGS if getattr(args, n, None) is not None]
    if udp:
        return fail(args, f"{', '.join(udp)}: UDP flags, not for --transport zenoh "
                          "(the relay uses the robot's Zenoh keys)")
    try:
        validate_robot_id(args.robot)
        settings = settings_from_args(args, "relay")
        models = {d: link_from_args(args, d, d) for d in STREAMS}
    except (UsageError, ValueError) as e:
        return fail(args, str(e))
    try:
        return asyncio.run(_amain(args, settings, models))
    except KeyboardInterrupt:
        return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m netem.shell.zenoh_relay``: the shared netem flags and the relay's own."""
    parser = argparse.ArgumentParser(
        prog="python -m netem.shell.zenoh_relay",
        description=(
            "Zenoh network emulator for one robot: subscribes to wsn/ugv/<id>/raw/{measurement,"
            "control}, applies the shifted-exponential delay (eq. (2)) and Bernoulli loss "
            "(eqs. (3)-(4)) per direction and republishes to wsn/ugv/<id>/{measurement,control}."
        ),
    )
    add_model_arguments(parser)
    add_output_arguments(parser)
    parser.add_argument("--transport", choices=("zenoh",), default="zenoh",
                        help="what to relay (this command relays Zenoh samples only)")
    add_arguments(parser)
    parser.set_defaults(_netem_parser=parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
