"""The Rerun sink of a wall-clock process: the control loop enqueues, a thread logs.

``log(event)`` only appends a core's event (:mod:`common.events`: the very objects the
cores emit, :class:`~common.events.SlotPlayed` ...) to a bounded queue; a background thread
drains it every ``flush_interval`` and logs it (a burst of rows with one ``send_columns``
per entity), yielding the GIL between calls. A full queue drops and counts,
never blocks. Each sink has its own ``rerun.RecordingStream`` (never the global one) with the
application id ``"wsn-ugv"`` and the run's recording id, so a viewer merges the processes.
"""

from __future__ import annotations

import argparse
import atexit
import functools
import threading
import time
import weakref
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from common.events import (
    ControlReceived,
    ControlSent,
    MeasurementSent,
    PacketFate,
    PacketReleased,
    RoundTrip,
    SafeStop,
    SampleTaken,
    SlotPlayed,
    StationStep,
)
from wsn_io.viz.blueprint import BLUEPRINT_ROLES, STYLES, default_blueprint
from wsn_io.viz.flags import (
    APP_ID,
    ROLES,
    RerunSpec,
    recording_id_from_args,
    spec_from_args,
)
from wsn_io.viz.spawn import check_port_free, free_port, spawn_viewer, url_host

PACKET_DIRECTIONS = ("sc", "ca")
PACKET_EVENTS = {"sent": "DEBUG", "delivered": "INFO", "late": "WARN", "dropped": "WARN"}
COLUMNAR_MIN_ROWS = 16
SAVE_FLUSH_S = 5.0  # the Rerun SDK's batcher tick for a file (save)
LIVE_FLUSH_S = 1.0  # ... and for a viewer or server (connect, spawn, serve)
ROBOT_ARROW_M = 0.06


class RefusedRecord(NamedTuple):
    """Refusal counts by reason, so far (:meth:`RerunSink.log_refused`)."""

    t_ns: int
    counts: tuple[tuple[str, int], ...]


#: Where :meth:`RerunSink.log_summary` puts a run's summary figures (the demo's recording).
SUMMARY_PATH = "summary"
#: What the live view shows of the cores' events, each kind as one group of rows.
LOGGED = frozenset({SlotPlayed, SampleTaken, StationStep, SafeStop, RoundTrip})
#: The events shown as packet events (``events/packet/<direction>``).
PACKET_KINDS = frozenset(
    {MeasurementSent, ControlReceived, ControlSent, PacketFate, PacketReleased}
)

Record = (
    SlotPlayed | SampleTaken | StationStep | SafeStop | RoundTrip | MeasurementSent
    | ControlReceived | ControlSent | PacketFate | PacketReleased | RefusedRecord
)


def packet_row(ev: Any) -> tuple[int, str, str, int]:
    """(t_ns, direction, event, seq) of a packet event: a measurement sent (``sc``), a
    control packet sent or received (``ca``: delivered, or late when not played), a datagram
    dropped or released by netem (its link's direction)."""
    kind = type(ev)
    if kind is MeasurementSent:
        return ev.t_ns, "sc", "sent", ev.seq
    if kind is ControlSent:
        return ev.t_ns, "ca", "sent", ev.seq
    if kind is ControlReceived:
        return ev.t_ns, "ca", "delivered" if ev.played else "late", ev.seq
    if kind is PacketReleased:
        f = ev.fate
        return (ev.t_ns if f.t_out_ns is None else f.t_out_ns), f.direction, "delivered", f.seq
    return ev.t_in_ns, ev.direction, "dropped" if ev.dropped else "sent", ev.seq


def _close_weak(ref: weakref.ReferenceType[RerunSink]) -> None:
    sink = ref()
    if sink is not None:
        sink.close(timeout=2.0)


class RerunSink:
    """Logs to Rerun from a background thread: the control loop only enqueues a record (a
    named tuple, a few us), never waits for Rerun.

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
        self._q: deque[Record] = deque()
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
        # Chunks of many rows: a viewer pays per chunk when it loads a file or a stream (the
        # SDK's default, a chunk per entity every 0.2 s, took the web viewer minutes to load
        # on a busy machine); a live viewer sees the data at most LIVE_FLUSH_S late.
        tick = SAVE_FLUSH_S if spec.mode == "save" else LIVE_FLUSH_S
        rec = rr.RecordingStream(
            APP_ID,
            recording_id=self.recording_id,
            batcher_config=rr.ChunkBatcherConfig(flush_tick=tick),
        )
        rec.set_log_time_enabled(False)
        bp = None
        if send_blueprint and self.role in BLUEPRINT_ROLES:
            bp = default_blueprint()
            self.blueprint_sent = True
        if spec.mode == "save":
            self.path = Path(spec.arg or "")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            rec.save(self.path)
        elif spec.mode == "connect":
            self.url = spec.url
            rec.connect_grpc(self.url)
        elif spec.mode == "spawn":
            port = spec.port(self.role)
            self.viewer_pid = spawn_viewer(port, spec.bind)
            self.url = f"rerun+http://{url_host(spec.bind)}:{port}/proxy"
            rec.connect_grpc(self.url)
        elif spec.mode == "serve":
            port = spec.port(self.role)
            if port == 0:
                port = free_port(spec.bind)
            check_port_free(spec.bind, port)
            self.serve_port = port
            sink = rr.GrpcServerSink(bind_ip=spec.bind, port=port)
            rec.set_sinks(sink)
            self.url = f"rerun+http://{url_host(spec.bind)}:{port}/proxy"
        else:  # pragma: no cover - parse_rerun rejects anything else
            raise ValueError(f"unknown mode {spec.mode!r}")
        if bp is not None:
            # Active as well as default: a default blueprint does not replace the layout the
            # viewer has already made up for data that arrived first (another process's, or
            # another file's), so the viewer would show its own heuristic layout instead.
            rec.send_blueprint(bp, make_active=True, make_default=True)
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
        """Whether the sink logs anything (False for ``--rerun off`` or after a failure)."""
        return not self._off

    # ---- the caller's side: enqueue only

    def _put(self, item: Record) -> None:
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

    def log(self, ev: Any) -> None:  # noqa: ANN401 - any core event
        """A core's event (:mod:`common.events`), as the core emitted it: a slot (true pose,
        wheel speeds, actions, disturbance, buffer depth, dry flag, actuation lateness, the
        watchdog's hold), a sample (a trigger event if sent), a base-station step (odometry,
        estimated and reference speeds, d-hat, m, a controller trigger event if sent), a safe
        stop or resume (``events/safe_stop``), a round trip, or a packet event (a datagram
        sent, delivered, late or dropped). Events the view does not show (a netem datagram
        scheduled, odometry and d-hat finals, refusals, which :meth:`log_refused` counts) are
        ignored here."""
        if self._off:
            return
        kind = type(ev)
        if kind in LOGGED or (kind in PACKET_KINDS and (kind is not PacketFate or ev.dropped)):
            self._put(ev)

    def log_summary(self, rows: Sequence[tuple[str, str]], title: str = "run summary") -> None:
        """A run's summary figures, once the run is over: one static markdown table at
        :data:`SUMMARY_PATH`.

        Parameters
        ----------
        rows
            ``(figure, value as text)`` pairs in order; the app names and formats them
            (the kit knows no figure).
        title
            The table's heading.
        """
        if self._off or self._rec is None:
            return
        import rerun as rr

        table = "| figure | value |\n|---|---|\n" + "".join(f"| {n} | {v} |\n" for n, v in rows)
        try:
            # From the caller's thread: a RecordingStream takes logs from any thread, and the
            # run (and with it the queue's traffic) is over.
            self._rec.log(SUMMARY_PATH, rr.TextDocument(f"# {title}\n\n{table}",
                                                        media_type=rr.MediaType.MARKDOWN),
                          static=True)
        except Exception as e:  # the view is never the run's failure
            self.stats["errors"] += 1
            self.stats["last_error"] = f"log_summary: {type(e).__name__}: {e}"

    def log_refused(self, t_ns: int, counts: dict[str, int]) -> None:
        """The datagrams refused so far by reason (malformed, MAC, replay, implausible, old
        epoch, stale, ...): one series ``refused/<reason>`` each. The shells call it at
        most twice a second, when a count changed."""
        if self._off:
            return
        self._put(RefusedRecord(t_ns, tuple(sorted((str(r), int(n)) for r, n in counts.items()))))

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
        items: list[Record] = []
        pop = q.popleft
        while True:
            try:
                items.append(pop())
            except IndexError:
                break
        if not items:
            return
        groups: dict[type, list[Any]] = {}
        for it in items:
            kind = type(it)
            # Every packet event goes to one group: they share the packet entities.
            groups.setdefault(PacketFate if kind in PACKET_KINDS else kind, []).append(it)
        for kind, rows in groups.items():
            try:
                self._emit_kind(kind, rows)
            except Exception as e:  # keep the thread alive whatever Rerun does
                self.stats["errors"] += 1
                self.stats["last_error"] = f"{type(e).__name__}: {e}"
            self.stats["logged"] += len(rows)

    def _emit_kind(self, kind: type, rows: list[Any]) -> None:
        import rerun as rr

        n, off = self.n, self._offset_ns
        if kind is PacketFate:
            packets = [packet_row(r) for r in rows]
            for direction in PACKET_DIRECTIONS:
                sel = [p for p in packets if p[1] == direction]
                if sel:
                    self._emit_packets(direction, sel)
            bad = [p for p in packets if p[1] not in PACKET_DIRECTIONS]
            if bad:
                raise ValueError(f"packet event: unknown direction {bad[0][1]!r}")
            return
        wall = np.array([r.t_ns for r in rows], np.int64) + off
        ones = np.ones(len(rows))
        if kind is SlotPlayed:
            slot = np.array([r.slot for r in rows], np.int64)
            times = {"wall": wall, "slot": slot, "sample": slot // n}
            u = np.array([r.u for r in rows], float).reshape(-1, 2)
            w = np.array([r.w for r in rows], float).reshape(-1, 2)
            pose = np.array([r.pose for r in rows], float).reshape(-1, 3)
            xy, th = pose[:, :2], pose[:, 2]
            vec = ROBOT_ARROW_M * np.column_stack((np.cos(th), np.sin(th)))
            dry = np.array([1.0 if r.dry else 0.0 for r in rows])
            safe = np.array([1.0 if r.safe_stop else 0.0 for r in rows])

            def col(name: str, scale: float = 1.0) -> np.ndarray:
                return np.array([getattr(r, name) for r in rows], float) * scale

            lateness = np.array([r.now_ns - r.t_ns for r in rows], float) * 1e-6

            series = [
                ("world/true", rr.Points2D, {"positions": xy}, None),
                ("world/robot", rr.Arrows2D, {"origins": xy, "vectors": vec}, None),
                ("speed/right/true", rr.Scalars, {"scalars": w[:, 0]}, None),
                ("speed/left/true", rr.Scalars, {"scalars": w[:, 1]}, None),
                ("voltage/right", rr.Scalars, {"scalars": u[:, 0]}, None),
                ("voltage/left", rr.Scalars, {"scalars": u[:, 1]}, None),
                ("disturbance/true", rr.Scalars, {"scalars": col("d")}, None),
                ("actuator/buffer_depth", rr.Scalars, {"scalars": col("buffer_depth")}, None),
                ("actuator/dry", rr.Scalars, {"scalars": dry}, None),
                ("actuator/safe_stop", rr.Scalars, {"scalars": safe}, None),
                ("timing/lateness_ms", rr.Scalars, {"scalars": lateness}, None),
            ]
        elif kind is SampleTaken:
            k = np.array([r.k for r in rows], np.int64)
            times = {"wall": wall, "sample": k, "slot": k * n}
            y = np.array([r.y for r in rows], float).reshape(-1, 2)
            sent = np.array([bool(r.sent) for r in rows])
            series = [
                ("speed/right/measured", rr.Scalars, {"scalars": y[:, 0]}, None),
                ("speed/left/measured", rr.Scalars, {"scalars": y[:, 1]}, None),
                ("events/sensor_trigger", rr.Scalars, {"scalars": ones}, sent),
            ]
        elif kind is StationStep:
            k = np.array([r.k for r in rows], np.int64)
            times = {"wall": wall, "sample": k, "slot": k * n}
            y_hat = np.array([r.y_hat for r in rows], float).reshape(-1, 2)
            y_ref = np.array([r.y_ref for r in rows], float).reshape(-1, 2)
            pose = np.array([r.pose for r in rows], float).reshape(-1, 3)
            d_hat = np.array([r.d_hat for r in rows], float)
            m = np.array([r.m for r in rows], float)
            sent = np.array([bool(r.sent) for r in rows])
            series = [
                ("world/odometry", rr.Points2D, {"positions": pose[:, :2]}, None),
                ("speed/right/estimated", rr.Scalars, {"scalars": y_hat[:, 0]}, None),
                ("speed/left/estimated", rr.Scalars, {"scalars": y_hat[:, 1]}, None),
                ("speed/right/reference", rr.Scalars, {"scalars": y_ref[:, 0]}, None),
                ("speed/left/reference", rr.Scalars, {"scalars": y_ref[:, 1]}, None),
                ("disturbance/estimate", rr.Scalars, {"scalars": d_hat}, None),
                ("network/gap_m", rr.Scalars, {"scalars": m}, None),
                ("events/controller_trigger", rr.Scalars, {"scalars": ones}, sent),
            ]
        elif kind is SafeStop:
            slot = np.array([r.slot for r in rows], np.int64)
            times = {"wall": wall, "slot": slot, "sample": slot // n}
            text = np.array([f"{r.kind} ({r.reason}) at slot {r.slot}" for r in rows], object)
            level = np.array(["WARN" if r.kind == "stop" else "INFO" for r in rows], object)
            series = [("events/safe_stop", rr.TextLog, {"text": text, "level": level}, None)]
        elif kind is RefusedRecord:
            for r in rows:
                t = {"wall": np.array([r.t_ns], np.int64) + off}
                self._emit(t, [(f"refused/{reason}", rr.Scalars,
                                {"scalars": np.array([float(n)])}, None)
                               for reason, n in r.counts])
            return
        elif kind is RoundTrip:
            k = np.array([r.k for r in rows], np.int64)
            times = {"wall": wall, "sample": k, "slot": k * n}
            rtt = np.array([r.rtt_ns for r in rows], dtype=float) * 1e-6
            series = [("network/rtt_ms", rr.Scalars, {"scalars": rtt}, None)]
        else:  # pragma: no cover
            raise ValueError(f"unknown record type {kind}")
        self._emit(times, series)

    def _emit_packets(self, direction: str, rows: list[tuple[int, str, str, int]]) -> None:
        import rerun as rr

        times = {"wall": np.array([r[0] for r in rows], np.int64) + self._offset_ns}
        text = np.array([f"{r[2]} seq={int(r[3])}" for r in rows], dtype=object)
        level = np.array([PACKET_EVENTS.get(r[2], "ERROR") for r in rows], dtype=object)
        self._emit(
            times,
            [(f"events/packet/{direction}", rr.TextLog, {"text": text, "level": level}, None)],
        )

    def _style(self, path: str) -> None:
        if path in self._styled:
            return
        self._styled.add(path)
        style = STYLES.get(path)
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
