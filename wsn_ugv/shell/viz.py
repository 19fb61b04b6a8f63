"""The live view of a wall-clock run in Rerun (rerun-sdk 0.41).

Each wall-clock process (sensor node, base station, netem proxy, demo) makes its own
:class:`RerunSink`: its own ``rerun.RecordingStream`` (never the global one) with the
application id ``"wsn-ugv"`` and a recording id shared by all the processes of one run, so a
viewer merges their data into one recording (``rerun run/sensor.rrd run/base.rrd`` merges
saved files the same way).

The control loop never waits for Rerun: ``log_*`` only appends a plain tuple to a bounded
queue (median 0.4-0.7 us back to back, about 5 us right after a sleep, when caches are cold;
``benchmarks/bench_viz.py``). A background thread drains the queue every ``flush_interval``
(50 ms) and logs it: a few rows with ``RecordingStream.log``, a burst of rows (>=
``COLUMNAR_MIN_ROWS``) with one ``send_columns`` per entity, yielding the GIL between
rows/entities so a waiting control thread is held up at most for one Rerun call (the slowest
log_slot in the benchmark: about 0.4 ms). When Rerun falls behind and the queue is full, new
items are dropped and counted (``stats["dropped_queue_full"]``), never blocked on. ``close()``
drains what is queued, flushes, finalises the file or closes the connection or server and
stops the thread; it is idempotent and also runs at exit.

Modes (``--rerun MODE [ARG]``, :func:`add_rerun_arguments`):

* ``off`` (the default): no recording stream, no thread; every ``log_*`` returns at once.
* ``save FILE``: write an .rrd file (the footer is written at ``close()``).
* ``connect [URL]``: stream to a viewer or server (default
  ``rerun+http://127.0.0.1:9876/proxy``).
* ``spawn [PORT]``: start a native viewer listening on ``--rerun-bind`` (default 127.0.0.1)
  port PORT (default 9876), or use the one already there, and stream to it.
* ``serve [PORT]``: host a gRPC server in this process, bound to ``--rerun-bind`` (default
  127.0.0.1, never 0.0.0.0 unless asked), port PORT (default by role: base and demo 9876,
  sensor 9877, netem 9878, so the processes of one run do not collide; 0 picks a free port).
  Open it with ``rerun rerun+http://127.0.0.1:9876/proxy`` (several URLs may be given).

Entity paths (stable: tests and users' scripts read them; "(S)" logged by the sensor node,
"(B)" by the base station, "(any)" by whoever calls the method):

* ``world`` -- a static ``Transform3D`` scale (1, -1, 1), so that y points up in the 2D
  view (Rerun's 2D views draw +y downwards); the data below it are untouched world
  coordinates in metres.
* ``world/reference`` -- ``LineStrips2D``, static, the reference path (``path_xy``).
* ``world/true`` (S) -- ``Points2D``, the true position at every fast slot.
* ``world/robot`` (S) -- ``Arrows2D``, the true pose at every slot (origin at the robot,
  pointing along its heading, 0.06 m long).
* ``world/odometry`` (B) -- ``Points2D``, the odometry pose at every processed measurement.
* ``speed/{right,left}/true`` (S, every slot), ``speed/{right,left}/measured`` (S, every
  sample kNT), ``speed/{right,left}/estimated`` and ``speed/{right,left}/reference`` (B, every
  processed measurement) -- ``Scalars``, rad/s.
* ``disturbance/true`` (S, every slot), ``disturbance/estimate`` (B) -- ``Scalars``, volts.
* ``voltage/right``, ``voltage/left`` (S, every slot) -- ``Scalars``, the applied actions, V.
* ``events/sensor_trigger`` (S) and ``events/controller_trigger`` (B) -- ``Scalars`` 1.0,
  one row each time the trigger fires (a sample sent, a packet sent).
* ``events/packet/sc``, ``events/packet/ca`` (any) -- ``TextLog`` ``"<event> seq=<seq>"``
  with level DEBUG (sent), INFO (delivered), WARN (late, dropped).
* ``actuator/buffer_depth`` (S) -- ``Scalars``, the future actions left in the buffer.
* ``actuator/dry`` (S) -- ``Scalars`` 1.0 (the buffer ran dry this slot) or 0.0, every slot.
* ``network/rtt_ms`` (any) -- ``Scalars``, one row per ``log_rtt``.
* ``network/gap_m`` (B) -- ``Scalars``, m = k - k_ls of (16) at each processed measurement.
* ``timing/lateness_ms`` (S) -- ``Scalars``, the actuation lateness at every slot.

Series styles (names, colours, markers) are logged once, static, on each entity when it
first gets data.

Timelines (``log_time`` is switched off, so these are the only ones):

* ``wall`` -- a *timestamp* timeline: the caller's ``t_ns`` (``time.monotonic_ns()``, i.e.
  CLOCK_MONOTONIC) plus a fixed offset to UNIX time, ``time.time_ns() - time.monotonic_ns()``,
  captured when the sink is created. Every process converts with its own offset, so the
  processes of one machine line up to within microseconds, and the viewer shows real dates.
  Every row is on it.
* ``sample`` -- the sample index k (sequence); fast-slot data use k = slot // N.
* ``slot`` -- the fast slot index (sequence); sample-rate data use slot = k N.
  Packet events carry only ``wall`` (their sequence numbers are not sample indexes).

Blueprint (:func:`default_blueprint`): on the left the 2D view of ``world/**`` (y up, fitted
to the scene; the true and odometry trajectories drawn with their whole history up to the
time cursor through per-entity visible time ranges, the robot arrow at the cursor) above a
text-log view of ``events/packet/**``; on the right a column of time-series views: right
wheel speeds (true, measured, estimated, reference), left wheel speeds, disturbance (true,
estimate), voltages, buffer depth + RTT + lateness, and the events (triggers, dry slots, m).
The time panel starts on ``wall``. Only the roles in :data:`BLUEPRINT_ROLES` (``base`` and
``demo``) send it, as the recording's default blueprint, so two processes never fight over
the layout; the viewer's "reset blueprint" brings it back.

Readers: :func:`read_rrd` reads .rrd files back with Rerun's own ``rerun.chunk.RrdReader``
(per entity: rows per timeline, times, component values), :func:`read_blueprint` lists the
views of the blueprints stored in them and :func:`open_hint` gives the command to open them.
"""

from __future__ import annotations

import argparse
import atexit
import functools
import ipaddress
import os
import shlex
import shutil
import socket
import sys
import threading
import time
import uuid
import weakref
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

APP_ID = "wsn-ugv"
MODES = ("off", "save", "connect", "spawn", "serve")
ROLES = ("sensor", "base", "netem", "demo")
BLUEPRINT_ROLES = frozenset({"base", "demo"})
DEFAULT_BIND = "127.0.0.1"
DEFAULT_VIEWER_PORT = 9876
DEFAULT_CONNECT_URL = f"rerun+http://127.0.0.1:{DEFAULT_VIEWER_PORT}/proxy"
SERVE_PORTS = {"base": 9876, "demo": 9876, "sensor": 9877, "netem": 9878}
URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
PACKET_DIRECTIONS = ("sc", "ca")
PACKET_EVENTS = {"sent": "DEBUG", "delivered": "INFO", "late": "WARN", "dropped": "WARN"}
COLUMNAR_MIN_ROWS = 16
ROBOT_ARROW_M = 0.06
TIMELINES = ("wall", "sample", "slot")

ENTITY_PATHS = (
    "world/reference",
    "world/true",
    "world/odometry",
    "world/robot",
    "speed/right/true",
    "speed/right/measured",
    "speed/right/estimated",
    "speed/right/reference",
    "speed/left/true",
    "speed/left/measured",
    "speed/left/estimated",
    "speed/left/reference",
    "disturbance/true",
    "disturbance/estimate",
    "voltage/right",
    "voltage/left",
    "events/sensor_trigger",
    "events/controller_trigger",
    "events/packet/sc",
    "events/packet/ca",
    "actuator/buffer_depth",
    "actuator/dry",
    "network/rtt_ms",
    "network/gap_m",
    "timing/lateness_ms",
)

# Queue item kinds (the first element of every queued tuple).
_SLOT, _SAMPLE, _STEP, _PACKET, _RTT = range(5)


class RerunArgError(ValueError):
    """A --rerun value that does not parse; the message says what is expected."""


# --------------------------------------------------------------------------- arguments


@dataclass(frozen=True)
class RerunSpec:
    """Where a sink sends its data: ``mode`` with its argument, and the bind address."""

    mode: str = "off"
    arg: str | None = None
    bind: str = DEFAULT_BIND

    @property
    def enabled(self) -> bool:
        return self.mode != "off"

    def port(self, role: str = "base") -> int:
        """The port of ``spawn`` / ``serve`` (the argument, else the default for the role)."""
        if self.arg is not None:
            return int(self.arg)
        if self.mode == "serve":
            return SERVE_PORTS.get(role, DEFAULT_VIEWER_PORT)
        return DEFAULT_VIEWER_PORT

    @property
    def url(self) -> str:
        """The URL of ``connect``."""
        return self.arg if self.arg is not None else DEFAULT_CONNECT_URL


_USAGE = "expected one of: save FILE | connect [URL] | spawn [PORT] | serve [PORT] | off"


def _check_port(mode: str, value: str) -> str:
    try:
        port = int(value)
    except ValueError:
        raise RerunArgError(f"{mode}: PORT must be an integer, got {value!r}") from None
    if not 0 <= port <= 65535:
        raise RerunArgError(f"{mode}: PORT must be in 0..65535, got {port}")
    return str(port)


def _check_bind(value: str) -> str:
    try:
        ipaddress.ip_address(value)
    except ValueError:
        raise RerunArgError(f"bind address must be an IP address, got {value!r}") from None
    return value


def parse_rerun(values: list[str] | None, bind: str = DEFAULT_BIND) -> RerunSpec:
    """The ``--rerun`` values (``None``: not given) as a validated :class:`RerunSpec`.

    Raises :class:`RerunArgError` (a ``ValueError``) with a message naming the problem.
    """
    bind = _check_bind(bind)
    if not values:
        return RerunSpec("off", None, bind)
    mode, rest = values[0], list(values[1:])
    if mode not in MODES:
        raise RerunArgError(f"unknown mode {mode!r}; {_USAGE}")
    if mode == "off":
        if rest:
            raise RerunArgError(f"off takes no argument, got {rest}")
        return RerunSpec("off", None, bind)
    if len(rest) > 1:
        raise RerunArgError(f"{mode} takes at most one argument, got {rest}")
    arg = rest[0] if rest else None
    if mode == "save":
        if arg is None or not arg.strip():
            raise RerunArgError("save needs a FILE, e.g. --rerun save run/sensor.rrd")
        if arg.endswith(os.sep) or Path(arg).is_dir():
            raise RerunArgError(f"save: {arg!r} is a directory, expected a file such as x.rrd")
    elif mode == "connect":
        if arg is not None and not arg.startswith(URL_SCHEMES):
            raise RerunArgError(
                f"connect: URL must start with {', '.join(URL_SCHEMES)} and end in /proxy, "
                f"e.g. {DEFAULT_CONNECT_URL}; got {arg!r}"
            )
    elif arg is not None:  # spawn, serve
        arg = _check_port(mode, arg)
    return RerunSpec(mode, arg, bind)


class _RerunAction(argparse.Action):
    """Validates ``--rerun MODE [ARG]`` at parse time; stores the raw list of strings.

    ``save`` without a FILE is accepted when the parser's default says so
    (``save_folder``): the demo saves one file per process into its run folder.
    """

    save_folder = False

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        try:
            if not (self.save_folder and values[0] == "save" and len(values) <= 2):
                parse_rerun(list(values))
        except RerunArgError as e:
            raise argparse.ArgumentError(self, str(e)) from None
        setattr(namespace, self.dest, list(values))


def _bind_type(value: str) -> str:
    try:
        return _check_bind(value)
    except RerunArgError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_rerun_arguments(p: argparse.ArgumentParser, *, save_folder: bool = False) -> None:
    """Add ``--rerun MODE [ARG]``, ``--rerun-recording-id ID`` and ``--rerun-bind HOST``.

    ``args.rerun`` is the list of strings (``None`` when not given, i.e. off); turn it into a
    :class:`RerunSpec` with :func:`spec_from_args` (or ``parse_rerun(args.rerun, bind)``).
    With ``save_folder`` (the demo), ``save [DIR]`` takes a folder instead of a file.
    """
    g = p.add_argument_group("live view (Rerun)")
    action = (
        type("_RerunFolderAction", (_RerunAction,), {"save_folder": True})
        if (save_folder)
        else _RerunAction
    )
    save_help = (
        "'save [DIR]' (one .rrd per process; default: the run folder)"
        if (save_folder)
        else "'save FILE' (.rrd)"
    )
    g.add_argument(
        "--rerun",
        nargs="+",
        action=action,
        default=None,
        metavar=("MODE", "ARG"),
        help=f"live view: {save_help}, 'connect [URL]' (default "
        f"{DEFAULT_CONNECT_URL}), 'spawn [PORT]' (start a viewer), 'serve [PORT]' "
        "(host a gRPC server) or 'off' (default" + (": save)" if save_folder else ")"),
    )
    g.add_argument(
        "--rerun-recording-id",
        default=None,
        metavar="ID",
        help="Rerun recording id; give every process of one run the same one so the viewer "
        "merges them (default: a new random id)",
    )
    g.add_argument(
        "--rerun-bind",
        type=_bind_type,
        default=DEFAULT_BIND,
        metavar="HOST",
        help=f"address the 'serve' server and a 'spawn'ed viewer listen on (default "
        f"{DEFAULT_BIND})",
    )


def spec_from_args(args: argparse.Namespace) -> RerunSpec:
    """The :class:`RerunSpec` of parsed arguments (see :func:`add_rerun_arguments`)."""
    return parse_rerun(getattr(args, "rerun", None), getattr(args, "rerun_bind", DEFAULT_BIND))


def new_recording_id() -> str:
    """A fresh recording id (give the same one to every process of a run)."""
    return str(uuid.uuid4())


def recording_id_from_args(args: argparse.Namespace) -> str:
    """``--rerun-recording-id``, or a fresh id when it was not given."""
    rid = getattr(args, "rerun_recording_id", None)
    return rid if rid else new_recording_id()


# --------------------------------------------------------------------------- blueprint


def _history_ranges() -> Any:
    import rerun.blueprint as rrb

    return rrb.VisibleTimeRanges(
        [
            rrb.VisibleTimeRange(
                tl,
                start=rrb.TimeRangeBoundary.infinite(),
                end=rrb.TimeRangeBoundary.cursor_relative(),
            )
            for tl in TIMELINES
        ]
    )


def default_blueprint() -> Any:
    """The default layout (see the module docstring): world view left, time series right.

    The 2D view fits its bounds to the scene (the reference path is static, so the whole
    path is in view from the start)."""
    import rerun.blueprint as rrb

    world = rrb.Spatial2DView(
        name="world (m)",
        origin="/",
        contents=["world/**"],
        overrides={
            "/world/true": _history_ranges(),
            "/world/odometry": _history_ranges(),
        },
    )
    packets = rrb.TextLogView(name="packets", origin="events/packet")
    series = [
        rrb.TimeSeriesView(name="right wheel speed (rad/s)", origin="speed/right"),
        rrb.TimeSeriesView(name="left wheel speed (rad/s)", origin="speed/left"),
        rrb.TimeSeriesView(name="disturbance (V)", origin="disturbance"),
        rrb.TimeSeriesView(name="voltage (V)", origin="voltage"),
        rrb.TimeSeriesView(
            name="buffer depth, RTT (ms), lateness (ms)",
            origin="/",
            contents=["actuator/buffer_depth", "network/rtt_ms", "timing/lateness_ms"],
        ),
        rrb.TimeSeriesView(
            name="events",
            origin="/",
            contents=[
                "events/sensor_trigger",
                "events/controller_trigger",
                "actuator/dry",
                "network/gap_m",
            ],
        ),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world, packets, row_shares=[4, 1]),
            rrb.Vertical(*series),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline="wall"),
        collapse_panels=False,
    )


def _styles() -> dict[str, Any]:
    """Static style of each entity, logged once when it first gets data."""
    import rerun as rr

    green, blue, orange, grey = (44, 160, 44), (31, 119, 180), (255, 127, 14), (110, 110, 110)
    red, purple = (214, 39, 40), (148, 103, 189)

    def line(name: str, color: tuple[int, int, int], step: bool = False) -> Any:
        return rr.SeriesLines(
            names=name,
            colors=[color],
            widths=1.5,
            interpolation_mode="StepAfter" if step else None,
        )

    def points(name: str, color: tuple[int, int, int], marker: str, size: float = 4.0) -> Any:
        return rr.SeriesPoints(names=name, colors=[color], markers=marker, marker_sizes=size)

    s: dict[str, Any] = {
        "world/true": rr.Points2D.from_fields(radii=0.004, colors=[green]),
        "world/odometry": rr.Points2D.from_fields(radii=0.004, colors=[blue]),
        "world/robot": rr.Arrows2D.from_fields(radii=0.006, colors=[red]),
        "disturbance/true": line("true d", green, step=True),
        "disturbance/estimate": line("estimate d-hat", blue, step=True),
        "voltage/right": line("right u", orange, step=True),
        "voltage/left": line("left u", purple, step=True),
        "events/sensor_trigger": points("sensor sent", green, "Circle"),
        "events/controller_trigger": points("controller sent", blue, "Diamond"),
        "actuator/dry": points("dry slot", red, "Cross", 3.0),
        "network/gap_m": points("m (samples since last)", orange, "Square", 3.0),
        "actuator/buffer_depth": line("buffer depth", grey, step=True),
        "network/rtt_ms": points("RTT (ms)", blue, "Circle", 3.0),
        "timing/lateness_ms": line("lateness (ms)", orange),
    }
    for side in ("right", "left"):
        s[f"speed/{side}/true"] = line(f"{side} true", green)
        s[f"speed/{side}/measured"] = points(f"{side} measured", grey, "Circle", 3.0)
        s[f"speed/{side}/estimated"] = line(f"{side} estimated", blue, step=True)
        s[f"speed/{side}/reference"] = line(f"{side} reference", orange, step=True)
    return s


# --------------------------------------------------------------------------- servers


def url_host(bind: str) -> str:
    """The host to put in a URL for a server bound to ``bind``."""
    ip = ipaddress.ip_address(bind)
    if ip.is_unspecified:
        return "127.0.0.1" if ip.version == 4 else "[::1]"
    return f"[{bind}]" if ip.version == 6 else bind


def _free_port(bind: str) -> int:
    fam = socket.AF_INET6 if ipaddress.ip_address(bind).version == 6 else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.bind((bind, 0))
        return int(s.getsockname()[1])


def _check_port_free(bind: str, port: int) -> None:
    """Raise OSError now if ``bind:port`` is taken (Rerun would only log it, later)."""
    fam = socket.AF_INET6 if ipaddress.ip_address(bind).version == 6 else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # only a listener blocks it
        try:
            s.bind((bind, port))
        except OSError as e:
            raise OSError(e.errno, f"cannot serve Rerun on {bind}:{port}: {e.strerror}") from e


def _rerun_executable() -> str | None:
    """The ``rerun`` binary: next to this Python (the venv's bin) or on PATH."""
    here = Path(sys.executable).with_name("rerun")
    if here.exists():
        return str(here)
    return shutil.which("rerun")


def _viewer_listening(port: int, host: str = "127.0.0.1") -> bool:
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=0.2):
            return True
    except OSError:
        return False


def spawn_viewer(port: int = DEFAULT_VIEWER_PORT, bind: str = DEFAULT_BIND) -> int | None:
    """Start a native viewer listening on ``bind:port`` unless one already listens there.

    ``rr.spawn`` starts ``rerun --port PORT`` (which binds 0.0.0.0); this passes
    ``--bind`` as well, through the binding ``rr.spawn`` uses. Returns the viewer's pid
    (``None`` when one was already there).
    """
    import rerun_bindings

    if _viewer_listening(port, url_host(bind)):
        return None
    exe = _rerun_executable()
    return rerun_bindings.spawn(
        port=port,
        memory_limit="75%",
        server_memory_limit="1GiB",
        hide_welcome_screen=True,
        detach_process=True,
        executable_name="rerun",
        executable_path=exe,
        extra_args=["--bind", bind],
        extra_env=[("RERUN_APP_ONLY", "true")],
    )


# --------------------------------------------------------------------------- the sink


def _close_weak(ref: weakref.ReferenceType[RerunSink]) -> None:
    sink = ref()
    if sink is not None:
        sink.close(timeout=2.0)


class RerunSink:
    """Logs to Rerun from a background thread: the control loop only enqueues plain tuples
    (a few us), never waits for Rerun.

    ``role`` is ``"sensor"``, ``"base"``, ``"netem"`` or ``"demo"``; only ``base`` and
    ``demo`` send the blueprint (when ``send_blueprint``). ``path_xy`` (n x 2, m) is logged
    once, static, as ``world/reference``. ``n`` is the dual-rate multiplicity N (for the
    ``sample`` timeline of fast-slot data and the ``slot`` timeline of sample data).

    Pass values the caller does not mutate afterwards (tuples, floats, ints): they are read
    by the background thread later. ``stats``: ``enqueued``, ``logged`` (items the thread
    has logged), ``dropped_queue_full``, ``dropped_closed`` (calls after ``close()``),
    ``max_enqueue_ns`` (the longest enqueue on the caller's thread), ``errors`` and
    ``last_error`` (exceptions from Rerun in the thread, which keeps going).
    """

    def __init__(
        self,
        spec: RerunSpec,
        role: str,
        recording_id: str,
        path_xy: np.ndarray | None = None,
        send_blueprint: bool = True,
        *,
        n: int = 2,
        queue_size: int = 65536,
        flush_interval: float = 0.05,
    ) -> None:
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        if not isinstance(spec, RerunSpec):
            raise TypeError(f"spec must be a RerunSpec (see parse_rerun), got {type(spec)}")
        if n < 1 or queue_size < 1 or flush_interval <= 0:
            raise ValueError("n and queue_size must be >= 1 and flush_interval > 0")
        self.spec, self.role, self.recording_id = spec, role, str(recording_id)
        self.n = int(n)
        self.stats: dict[str, Any] = {
            "enqueued": 0,
            "logged": 0,
            "dropped_queue_full": 0,
            "dropped_closed": 0,
            "max_enqueue_ns": 0,
            "errors": 0,
            "last_error": None,
        }
        self.url: str | None = None  # connect/spawn/serve: where a viewer finds the data
        self.path: Path | None = None  # save: the file
        self.viewer_pid: int | None = None  # spawn: the viewer we started (None: reused)
        self.serve_port: int | None = None  # serve: the port actually served
        self.blueprint_sent = False
        self._q: deque[tuple[Any, ...]] = deque()
        self._maxlen = int(queue_size)
        self._flush_interval = float(flush_interval)
        self._closed = False
        self._close_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rec: Any = None
        self._styled: set[str] = set()
        self._atexit: Any = None
        self._off = not spec.enabled
        if self._off:
            self._closed = True  # nothing to close; log_* return at once
            return
        # CLOCK_MONOTONIC -> UNIX ns, fixed for the life of the sink.
        self._offset_ns = time.time_ns() - time.monotonic_ns()
        self._rec = self._open(path_xy, send_blueprint)
        self._thread = threading.Thread(target=self._run, name=f"rerun-sink-{role}", daemon=True)
        self._thread.start()
        self._atexit = functools.partial(_close_weak, weakref.ref(self))
        atexit.register(self._atexit)

    # ---- set-up (in __init__, not on the control path)

    def _open(self, path_xy: np.ndarray | None, send_blueprint: bool) -> Any:
        import rerun as rr

        spec = self.spec
        rec = rr.RecordingStream(APP_ID, recording_id=self.recording_id)
        rec.set_log_time_enabled(False)
        bp = None
        if send_blueprint and self.role in BLUEPRINT_ROLES:
            bp = default_blueprint()
            self.blueprint_sent = True
        if spec.mode == "save":
            self.path = Path(spec.arg or "")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            rec.save(self.path, default_blueprint=bp)
        elif spec.mode == "connect":
            self.url = spec.url
            rec.connect_grpc(self.url, default_blueprint=bp)
        elif spec.mode == "spawn":
            port = spec.port(self.role)
            self.viewer_pid = spawn_viewer(port, spec.bind)
            self.url = f"rerun+http://{url_host(spec.bind)}:{port}/proxy"
            rec.connect_grpc(self.url, default_blueprint=bp)
        elif spec.mode == "serve":
            port = spec.port(self.role)
            if port == 0:
                port = _free_port(spec.bind)
            _check_port_free(spec.bind, port)
            self.serve_port = port
            sink = rr.GrpcServerSink(bind_ip=spec.bind, port=port)
            rec.set_sinks(sink, default_blueprint=bp)
            self.url = f"rerun+http://{url_host(spec.bind)}:{port}/proxy"
        else:  # pragma: no cover - parse_rerun rejects anything else
            raise ValueError(f"unknown mode {spec.mode!r}")
        rec.log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        if path_xy is not None and len(path_xy):
            xy = np.asarray(path_xy, dtype=float).reshape(-1, 2)
            rec.log(
                "world/reference",
                rr.LineStrips2D([xy], colors=[(150, 150, 150)], radii=0.002),
                static=True,
            )
        return rec

    @property
    def enabled(self) -> bool:
        return not self._off

    # ---- the caller's side: enqueue only

    def _put(self, item: tuple[Any, ...]) -> None:
        t0 = time.perf_counter_ns()
        st = self.stats
        if self._closed:
            st["dropped_closed"] += 1
            return
        if len(self._q) >= self._maxlen:
            st["dropped_queue_full"] += 1
        else:
            self._q.append(item)
            st["enqueued"] += 1
        dt = time.perf_counter_ns() - t0
        if dt > st["max_enqueue_ns"]:
            st["max_enqueue_ns"] = dt

    def log_slot(
        self,
        slot: int,
        t_ns: int,
        u: tuple[float, float],
        w_true: tuple[float, float],
        d: float,
        pose: tuple[float, float, float],
        buffer_depth: int,
        dry: bool,
        lateness_ns: int,
    ) -> None:
        """Sensor node, every fast slot: true position and pose, true wheel speeds, actions,
        disturbance, actuator buffer depth, dry flag and actuation lateness."""
        if self._off:
            return
        self._put((_SLOT, slot, t_ns, u, w_true, d, pose, buffer_depth, dry, lateness_ns))

    def log_sample(self, k: int, t_ns: int, y: tuple[float, float], sent: bool) -> None:
        """Sensor node, every sample kNT: the measured wheel speeds; a trigger event if sent."""
        if self._off:
            return
        self._put((_SAMPLE, k, t_ns, y, sent))

    def log_step(
        self,
        k: int,
        t_ns: int,
        y_hat: tuple[float, float],
        y_ref: tuple[float, float],
        d_hat: float,
        pose: tuple[float, float, float],
        sent: bool,
        m: int,
    ) -> None:
        """Base station, per processed measurement: odometry pose, estimated and reference
        wheel speeds, disturbance estimate, m, and a controller trigger event if sent."""
        if self._off:
            return
        self._put((_STEP, k, t_ns, y_hat, y_ref, d_hat, pose, sent, m))

    def log_packet(self, t_ns: int, direction: str, event: str, seq: int) -> None:
        """A packet event: direction ``sc``/``ca``, event sent/dropped/late/delivered."""
        if self._off:
            return
        self._put((_PACKET, t_ns, direction, event, seq))

    def log_rtt(self, t_ns: int, k: int, rtt_ns: int) -> None:
        """A round-trip time (sample k sent, its answer applied/received), in ns."""
        if self._off:
            return
        self._put((_RTT, t_ns, k, rtt_ns))

    # ---- the background thread

    def _run(self) -> None:
        while True:
            stopping = self._stop.wait(self._flush_interval)
            self._drain()
            if stopping:
                self._drain()
                return

    def _drain(self) -> None:
        q = self._q
        items: list[tuple[Any, ...]] = []
        pop = q.popleft
        while True:
            try:
                items.append(pop())
            except IndexError:
                break
        if not items:
            return
        groups: dict[int, list[tuple[Any, ...]]] = {}
        for it in items:
            groups.setdefault(it[0], []).append(it)
        for kind, rows in groups.items():
            try:
                self._emit_kind(kind, rows)
            except Exception as e:  # keep the thread alive whatever Rerun does
                self.stats["errors"] += 1
                self.stats["last_error"] = f"{type(e).__name__}: {e}"
            self.stats["logged"] += len(rows)

    def _emit_kind(self, kind: int, rows: list[tuple[Any, ...]]) -> None:
        import rerun as rr

        n, off = self.n, self._offset_ns
        if kind == _SLOT:
            a = np.array(
                [
                    (
                        r[1],
                        r[2],
                        r[3][0],
                        r[3][1],
                        r[4][0],
                        r[4][1],
                        r[5],
                        r[6][0],
                        r[6][1],
                        r[6][2],
                        r[7],
                        1.0 if r[8] else 0.0,
                        r[9],
                    )
                    for r in rows
                ],
                dtype=float,
            )
            slot = a[:, 0].astype(np.int64)
            times = {
                "wall": np.array([r[2] for r in rows], np.int64) + off,
                "slot": slot,
                "sample": slot // n,
            }
            xy, th = a[:, 7:9], a[:, 9]
            vec = ROBOT_ARROW_M * np.column_stack((np.cos(th), np.sin(th)))
            series = [
                ("world/true", rr.Points2D, {"positions": xy}, None),
                ("world/robot", rr.Arrows2D, {"origins": xy, "vectors": vec}, None),
                ("speed/right/true", rr.Scalars, {"scalars": a[:, 4]}, None),
                ("speed/left/true", rr.Scalars, {"scalars": a[:, 5]}, None),
                ("voltage/right", rr.Scalars, {"scalars": a[:, 2]}, None),
                ("voltage/left", rr.Scalars, {"scalars": a[:, 3]}, None),
                ("disturbance/true", rr.Scalars, {"scalars": a[:, 6]}, None),
                ("actuator/buffer_depth", rr.Scalars, {"scalars": a[:, 10]}, None),
                ("actuator/dry", rr.Scalars, {"scalars": a[:, 11]}, None),
                ("timing/lateness_ms", rr.Scalars, {"scalars": a[:, 12] * 1e-6}, None),
            ]
        elif kind == _SAMPLE:
            k = np.array([r[1] for r in rows], np.int64)
            times = {
                "wall": np.array([r[2] for r in rows], np.int64) + off,
                "sample": k,
                "slot": k * n,
            }
            y = np.array([r[3] for r in rows], dtype=float).reshape(-1, 2)
            sent = np.array([bool(r[4]) for r in rows])
            series = [
                ("speed/right/measured", rr.Scalars, {"scalars": y[:, 0]}, None),
                ("speed/left/measured", rr.Scalars, {"scalars": y[:, 1]}, None),
                ("events/sensor_trigger", rr.Scalars, {"scalars": np.ones(len(rows))}, sent),
            ]
        elif kind == _STEP:
            k = np.array([r[1] for r in rows], np.int64)
            times = {
                "wall": np.array([r[2] for r in rows], np.int64) + off,
                "sample": k,
                "slot": k * n,
            }
            a = np.array(
                [(r[3][0], r[3][1], r[4][0], r[4][1], r[5], r[6][0], r[6][1], r[8]) for r in rows],
                dtype=float,
            )
            sent = np.array([bool(r[7]) for r in rows])
            series = [
                ("world/odometry", rr.Points2D, {"positions": a[:, 5:7]}, None),
                ("speed/right/estimated", rr.Scalars, {"scalars": a[:, 0]}, None),
                ("speed/left/estimated", rr.Scalars, {"scalars": a[:, 1]}, None),
                ("speed/right/reference", rr.Scalars, {"scalars": a[:, 2]}, None),
                ("speed/left/reference", rr.Scalars, {"scalars": a[:, 3]}, None),
                ("disturbance/estimate", rr.Scalars, {"scalars": a[:, 4]}, None),
                ("network/gap_m", rr.Scalars, {"scalars": a[:, 7]}, None),
                ("events/controller_trigger", rr.Scalars, {"scalars": np.ones(len(rows))}, sent),
            ]
        elif kind == _RTT:
            k = np.array([r[2] for r in rows], np.int64)
            times = {
                "wall": np.array([r[1] for r in rows], np.int64) + off,
                "sample": k,
                "slot": k * n,
            }
            rtt = np.array([r[3] for r in rows], dtype=float) * 1e-6
            series = [("network/rtt_ms", rr.Scalars, {"scalars": rtt}, None)]
        elif kind == _PACKET:
            for direction in PACKET_DIRECTIONS:
                sel = [r for r in rows if r[2] == direction]
                if sel:
                    self._emit_packets(direction, sel)
            bad = [r for r in rows if r[2] not in PACKET_DIRECTIONS]
            if bad:
                raise ValueError(f"log_packet: unknown direction {bad[0][2]!r}")
            return
        else:  # pragma: no cover
            raise ValueError(f"unknown item kind {kind}")
        self._emit(times, series)

    def _emit_packets(self, direction: str, rows: list[tuple[Any, ...]]) -> None:
        import rerun as rr

        times = {"wall": np.array([r[1] for r in rows], np.int64) + self._offset_ns}
        text = np.array([f"{r[3]} seq={int(r[4])}" for r in rows], dtype=object)
        level = np.array([PACKET_EVENTS.get(r[3], "ERROR") for r in rows], dtype=object)
        self._emit(
            times,
            [(f"events/packet/{direction}", rr.TextLog, {"text": text, "level": level}, None)],
        )

    def _style(self, path: str) -> None:
        if path in self._styled:
            return
        self._styled.add(path)
        style = _STYLES_CACHE.get(path)
        if style is not None:
            self._rec.log(path, style, static=True)

    def _emit(
        self,
        times: dict[str, np.ndarray],
        series: Sequence[tuple[str, Any, dict[str, np.ndarray], np.ndarray | None]],
    ) -> None:
        """Log rows: per row (few rows) or one ``send_columns`` per entity (many rows)."""
        import rerun as rr

        rec = self._rec
        nrows = len(times["wall"])
        for path, *_ in series:
            self._style(path)
        if nrows >= COLUMNAR_MIN_ROWS:
            for path, arch, fields, mask in series:
                if mask is not None and not mask.any():
                    continue
                sel = slice(None) if mask is None else mask
                idx = [rr.TimeColumn("wall", timestamp=times["wall"][sel].astype("datetime64[ns]"))]
                idx += [
                    rr.TimeColumn(tl, sequence=v[sel]) for tl, v in times.items() if tl != "wall"
                ]
                cols = {
                    f: (v[sel].tolist() if v.dtype == object else v[sel]) for f, v in fields.items()
                }
                rec.send_columns(path, indexes=idx, columns=arch.columns(**cols))
                time.sleep(0)  # let a waiting control thread have the GIL
            return
        seqs = [(tl, v) for tl, v in times.items() if tl != "wall"]
        wall = times["wall"]
        rec.reset_time()  # set_time is sticky: drop the timelines of the previous kind
        for i in range(nrows):
            rec.set_time("wall", timestamp=np.datetime64(int(wall[i]), "ns"))
            for tl, v in seqs:
                rec.set_time(tl, sequence=int(v[i]))
            for path, arch, fields, mask in series:
                if mask is not None and not mask[i]:
                    continue
                kw = {}
                for f, v in fields.items():
                    x = v[i]
                    kw[f] = x if v.dtype == object else (x.tolist() if x.ndim else float(x))
                rec.log(path, arch(**kw))
            time.sleep(0)

    # ---- shutting down

    def close(self, timeout: float = 5.0) -> None:
        """Log what is queued, flush, finalise the file / close the connection or server, and
        stop the thread (waiting at most ``timeout`` s). Idempotent."""
        with self._close_lock:
            if self._thread is None or self._stop.is_set():
                self._closed = True
                return
            self._closed = True
            self._stop.set()
        deadline = time.monotonic() + max(timeout, 0.0)
        self._thread.join(timeout)
        if self._thread.is_alive():
            self.stats["errors"] += 1
            self.stats["last_error"] = f"close: the logging thread did not stop in {timeout} s"
        rec, self._rec = self._rec, None
        if rec is not None:
            try:
                rec.flush(timeout_sec=max(deadline - time.monotonic(), 0.1))
            except Exception as e:
                self.stats["errors"] += 1
                self.stats["last_error"] = f"flush: {e}"
            try:
                rec.disconnect()  # writes the .rrd footer, closes connections and servers
            except Exception as e:
                self.stats["errors"] += 1
                self.stats["last_error"] = f"disconnect: {e}"
        if self._atexit is not None:
            atexit.unregister(self._atexit)
            self._atexit = None

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _LazyStyles:
    """The styles dict, built on first use (importing rerun only when a sink logs)."""

    _d: dict[str, Any] | None = None

    def get(self, path: str) -> Any:
        if self._d is None:
            self._d = _styles()
        return self._d.get(path)


_STYLES_CACHE = _LazyStyles()


def sink_from_args(
    args: argparse.Namespace,
    role: str,
    path_xy: np.ndarray | None = None,
    send_blueprint: bool = True,
    n: int = 2,
) -> RerunSink:
    """A :class:`RerunSink` from the arguments of :func:`add_rerun_arguments`."""
    return RerunSink(
        spec_from_args(args), role, recording_id_from_args(args), path_xy, send_blueprint, n=n
    )


# --------------------------------------------------------------------------- readers


def _column_values(arr: Any) -> list[Any]:
    import pyarrow as pa

    if pa.types.is_timestamp(arr.type) or pa.types.is_duration(arr.type):
        arr = arr.cast(pa.int64())
    return arr.to_pylist()


def _unwrap(v: Any) -> Any:
    """A component batch of one instance as the instance itself."""
    if isinstance(v, list) and len(v) == 1:
        return v[0]
    return v


def _read_store(reader: Any, store: Any, out: dict[str, dict], rows: dict[str, list]) -> None:
    for chunk in reader.stream(store=store):
        rb = chunk.to_record_batch()
        entity = chunk.entity_path.lstrip("/")
        timelines: list[str] = []
        comps: list[str] = []
        for f in rb.schema:
            kind = (f.metadata or {}).get(b"rerun:kind", b"").decode()
            if kind == "index":
                timelines.append(f.name)
            elif kind == "data":
                comps.append(f.name)
        e = out.setdefault(
            entity, {"rows": {}, "static_rows": 0, "times": {}, "values": {}, "static": {}}
        )
        cols = {name: _column_values(rb.column(name)) for name in timelines + comps}
        if chunk.is_static:
            e["static_rows"] += rb.num_rows
            for c in comps:
                for v in cols[c]:
                    if v is not None:
                        e["static"][c] = _unwrap(v)
            continue
        for tl in timelines:
            e["rows"][tl] = e["rows"].get(tl, 0) + rb.num_rows
        for i in range(rb.num_rows):
            rows.setdefault(entity, []).append(
                (
                    {tl: cols[tl][i] for tl in timelines},
                    {c: (None if cols[c][i] is None else _unwrap(cols[c][i])) for c in comps},
                )
            )


def read_rrd(paths: Iterable[str | Path] | str | Path) -> dict[str, dict]:
    """Read .rrd files back (their recordings, merged) with ``rerun.chunk.RrdReader``.

    Returns, per entity path (no leading slash, e.g. ``"world/true"``)::

        {"rows": {timeline: number of temporal rows on it},
         "n": number of temporal rows,
         "times": {timeline: [time of each row]},   # wall in UNIX ns, sequences as ints
         "values": {component: [value of each row]},  # e.g. "Points2D:positions": [[x, y]..]
         "static_rows": number of static rows, "static": {component: last static value}}

    Temporal rows are sorted by (wall, sample, slot); ``values`` are aligned with them (None
    where a row lacks the component); a batch of one instance is unwrapped (a Scalars row is a
    float, a Points2D row of one point is [x, y]). Positions are float32 in the file.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    rows: dict[str, list] = {}
    for p in paths:
        reader = RrdReader(Path(p))
        for store in reader.recordings():
            _read_store(reader, store, out, rows)
    for entity, e in out.items():
        rs = rows.get(entity, [])
        rs.sort(key=lambda r: tuple(r[0].get(tl, -(2**62)) for tl in TIMELINES))
        tls = sorted({tl for t, _ in rs for tl in t})
        comps = sorted({c for _, v in rs for c in v})
        e["n"] = len(rs)
        e["times"] = {tl: [t.get(tl) for t, _ in rs] for tl in tls}
        e["values"] = {c: [v.get(c) for _, v in rs] for c in comps}
    return out


def rrd_stores(paths: Iterable[str | Path] | str | Path) -> list[dict[str, str]]:
    """The stores in .rrd files: ``{"path", "kind", "application_id", "recording_id"}``."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    from rerun.chunk import RrdReader

    res = []
    for p in paths:
        reader = RrdReader(Path(p))
        for s in [*reader.recordings(), *reader.blueprints()]:
            res.append(
                {
                    "path": str(p),
                    "kind": s.kind,
                    "application_id": s.application_id,
                    "recording_id": s.recording_id,
                }
            )
    return res


def read_blueprint(paths: Iterable[str | Path] | str | Path) -> list[dict[str, Any]]:
    """The views of the blueprints stored in .rrd files: ``{"class", "origin", "name"}``
    (class ``"2D"``, ``"TimeSeries"``, ``"TextLog"`` ...)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    from rerun.chunk import RrdReader

    views = []
    for p in paths:
        reader = RrdReader(Path(p))
        for store in reader.blueprints():
            out: dict[str, dict] = {}
            rows: dict[str, list] = {}
            _read_store(reader, store, out, rows)
            for entity, rs in rows.items():
                if not entity.startswith("view/") or entity.count("/") != 1:
                    continue
                v: dict[str, Any] = {}
                for _, comps in rs:
                    v.update({c: x for c, x in comps.items() if x is not None})
                views.append(
                    {
                        "class": v.get("ViewBlueprint:class_identifier"),
                        "origin": v.get("ViewBlueprint:space_origin"),
                        "name": v.get("ViewBlueprint:display_name"),
                    }
                )
    return views


def open_hint(paths: Iterable[str | Path] | str | Path) -> str:
    """The command that opens .rrd files (or viewer URLs) in one viewer, merged, e.g.
    ``rerun run/sensor.rrd run/base.rrd`` (``.venv/bin/rerun`` when not on PATH)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    exe = "rerun"
    venv_exe = Path(sys.executable).with_name("rerun")
    on_path = shutil.which("rerun")
    if venv_exe.exists() and (on_path is None or Path(on_path).resolve() != venv_exe.resolve()):
        try:
            exe = os.path.relpath(venv_exe)
            if exe.startswith(".."):
                exe = str(venv_exe)
        except ValueError:
            exe = str(venv_exe)
    return " ".join([shlex.quote(exe), *(shlex.quote(str(p)) for p in paths)])
