"""wsn_io.viz: the Rerun live view (argument parsing, the sink, .rrd round trips)."""

from __future__ import annotations

import argparse
import math
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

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
from tests.cores import answer, sample
from wsn_io import viz

N = 2
N_SLOTS, N_SAMPLES, N_STEPS = 50, 25, 20
PATH_XY = np.array([[0.0, 0.0], [0.24, 0.0], [0.24, 0.48], [-0.24, 0.48], [-0.24, 0.0], [0, 0]])
PACKETS = [
    ("sc", "sent", 0),
    ("sc", "delivered", 0),
    ("ca", "sent", 0),
    ("ca", "dropped", 0),
    ("sc", "sent", 1),
    ("ca", "late", 1),
    ("ca", "sent", 1),
]
N_RTT = 7


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wsn-ugv sensor")
    viz.add_rerun_arguments(p)
    return p


def sink_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("rerun-sink-")]


def slot_row(i: int, t0: int) -> tuple:
    theta = 0.05 * i
    return (
        i,
        t0 + i * 100_000_000,
        (6.0 + 0.01 * i, 5.5 - 0.01 * i),  # u (right, left)
        (0.8 + 0.001 * i, 0.7 - 0.001 * i),  # true wheel speeds
        0.1 * math.sin(i),  # d
        (0.01 * i, 0.002 * i, theta),  # true pose
        40 - i % 20,  # buffer depth
        i % 17 == 0,  # dry
        20_000 + 1000 * i,  # lateness, ns
        10 <= i < 15,  # the safety watchdog holds the actuator
    )


def slot_event(slot, t_ns, u, w, d, pose, depth, dry, lateness_ns, safe) -> SlotPlayed:
    """The core's event of a slot with these values (what the sink reads of it)."""
    return SlotPlayed(slot, t_ns, t_ns + lateness_ns, u, 0, 0, dry, w, d, pose, safe, depth)


def step_event(k, t_ns, y_hat, y_ref, d_hat, pose, sent, m) -> StationStep:
    return StationStep(k, t_ns, m, y_hat, y_hat, d_hat, pose, (0.0, 0.0), y_ref, (0.0, 0.0),
                       sent, False, False)


def packet_event(t_ns, direction, event, seq):
    """The core's event that the sink shows as ``event`` on ``direction``."""
    if event == "sent":
        return (MeasurementSent if direction == "sc" else ControlSent)(t_ns, seq, seq, 40)
    if event in ("delivered", "late") and direction == "ca":
        return ControlReceived(t_ns, seq, seq, "buffered" if event == "delivered" else "stale")
    if event == "delivered":
        return PacketReleased(PacketFate(direction, seq, t_ns - 5, t_ns, 5, False), t_ns)
    return PacketFate(direction, seq, t_ns, None, None, True)


def log_synthetic_run(sensor: viz.RerunSink, base: viz.RerunSink, t0: int) -> dict:
    slots = [slot_row(i, t0) for i in range(N_SLOTS)]
    for r in slots:
        sensor.log(slot_event(*r))
    sensor.log(SafeStop(t0 + 10 * 100_000_000, 10, "stop", "open_loop"))
    sensor.log(SafeStop(t0 + 15 * 100_000_000, 15, "resume", "fresh_packet"))
    sent_samples = 0
    for k in range(N_SAMPLES):
        sent = k % 3 == 0
        sent_samples += sent
        sensor.log(SampleTaken(k, t0 + k * N * 100_000_000, (0.8 + 0.01 * k, 0.7), sent, None))
    sent_steps = 0
    for k in range(N_STEPS):
        sent = k % 2 == 0
        sent_steps += sent
        base.log(step_event(
            k,
            t0 + k * N * 100_000_000 + 3_000_000,
            (0.8, 0.7),
            (0.82, 0.68),
            0.05 * k,
            (0.02 * k, -0.01 * k, 0.1),
            sent,
            1 + k % 3,
        ))
    for j, (direction, event, seq) in enumerate(PACKETS):
        base.log(packet_event(t0 + j * 1_000_000, direction, event, seq))
    for k in range(N_RTT):
        base.log(RoundTrip(t0 + k * 200_000_000 + 50_000_000, k, 30_000_000 + k * 1_000_000))
    return {"slots": slots, "sent_samples": sent_samples, "sent_steps": sent_steps}


# ------------------------------------------------------------------------ arguments


@pytest.mark.parametrize(
    "argv, mode, arg",
    [
        ([], "off", None),
        (["--rerun", "off"], "off", None),
        (["--rerun", "save", "run/sensor.rrd"], "save", "run/sensor.rrd"),
        (
            ["--rerun", "connect", "rerun+http://127.0.0.1:9876/proxy"],
            "connect",
            "rerun+http://127.0.0.1:9876/proxy",
        ),
        (["--rerun", "connect"], "connect", None),
        (["--rerun", "spawn"], "spawn", None),
        (["--rerun", "spawn", "9900"], "spawn", "9900"),
        (["--rerun", "serve"], "serve", None),
        (["--rerun", "serve", "0"], "serve", "0"),
    ],
)
def test_rerun_argument_forms(argv, mode, arg):
    args = parser().parse_args(argv)
    spec = viz.spec_from_args(args)
    assert (spec.mode, spec.arg, spec.bind) == (mode, arg, "127.0.0.1")
    assert spec.enabled == (mode != "off")
    assert args.rerun_recording_id is None


def test_rerun_defaults_and_ports():
    args = parser().parse_args(
        ["--rerun", "serve", "--rerun-recording-id", "run-1", "--rerun-bind", "::1"]
    )
    spec = viz.spec_from_args(args)
    assert spec.bind == "::1" and viz.recording_id_from_args(args) == "run-1"
    assert spec.port("base") == 9876 and spec.port("sensor") == 9877
    assert viz.parse_rerun(["spawn"]).port("sensor") == 9876
    assert viz.parse_rerun(["connect"]).url == viz.DEFAULT_CONNECT_URL
    rid = viz.recording_id_from_args(parser().parse_args([]))
    assert rid and rid != viz.recording_id_from_args(parser().parse_args([]))


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--rerun", "save"], "save needs a FILE"),
        (["--rerun", "bogus"], "unknown mode 'bogus'"),
        (["--rerun", "save", "a.rrd", "b.rrd"], "at most one argument"),
        (["--rerun", "off", "x"], "off takes no argument"),
        (["--rerun", "spawn", "abc"], "PORT must be an integer"),
        (["--rerun", "serve", "70000"], "PORT must be in 0..65535"),
        (["--rerun", "connect", "http://127.0.0.1:9876"], "URL must start with"),
        (["--rerun"], "expected at least one argument"),
        (["--rerun-bind", "localhost"], "bind address must be an IP address"),
    ],
)
def test_rerun_argument_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        parser().parse_args(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert "--rerun" in err


def test_parse_rerun_raises_value_error(tmp_path):
    assert viz.parse_rerun(None) == viz.RerunSpec("off", None, "127.0.0.1")
    with pytest.raises(ValueError, match="save needs a FILE"):
        viz.parse_rerun(["save"])
    with pytest.raises(ValueError, match="is a directory"):
        viz.parse_rerun(["save", str(tmp_path)])
    with pytest.raises(viz.RerunArgError, match="bind"):
        viz.parse_rerun(["serve"], bind="0.0.0.0.0")


def test_sink_rejects_bad_role():
    with pytest.raises(ValueError, match="role"):
        viz.RerunSink(viz.RerunSpec(), "robot", "rid")


# ------------------------------------------------------------------------ round trip


@pytest.fixture(params=["columnar", "per_row"])
def emit_path(request, monkeypatch):
    """Run a test through both ways the thread logs: send_columns bursts and per-row log."""
    if request.param == "per_row":
        monkeypatch.setattr(viz.sink, "COLUMNAR_MIN_ROWS", 10**9)
    return request.param


def test_synthetic_run_round_trip(tmp_path, emit_path):
    rid = viz.new_recording_id()
    f_sensor, f_base = tmp_path / "run" / "sensor.rrd", tmp_path / "run" / "base.rrd"
    sensor = viz.RerunSink(
        viz.parse_rerun(["save", str(f_sensor)]), "sensor", rid, path_xy=PATH_XY, n=N
    )
    base = viz.RerunSink(viz.parse_rerun(["save", str(f_base)]), "base", rid, n=N)
    t0 = time.monotonic_ns()
    logged = log_synthetic_run(sensor, base, t0)
    sensor.close()
    base.close()
    n_sensor = N_SLOTS + N_SAMPLES + 2  # + the two safe-stop events
    n_base = N_STEPS + len(PACKETS) + N_RTT
    assert sensor.stats["enqueued"] == sensor.stats["logged"] == n_sensor
    assert base.stats["enqueued"] == base.stats["logged"] == n_base
    for s in (sensor, base):
        assert s.stats["dropped_queue_full"] == 0 and s.stats["errors"] == 0, s.stats
    assert not sink_threads()

    stores = viz.rrd_stores([f_sensor, f_base])
    recs = [s for s in stores if s["kind"] == "recording"]
    assert len(recs) == 2
    assert {(s["application_id"], s["recording_id"]) for s in recs} == {("wsn-ugv", rid)}

    d = viz.read_rrd([f_sensor, f_base])
    counts = {
        "world/true": N_SLOTS,
        "world/robot": N_SLOTS,
        "world/odometry": N_STEPS,
        "disturbance/true": N_SLOTS,
        "disturbance/estimate": N_STEPS,
        "voltage/right": N_SLOTS,
        "voltage/left": N_SLOTS,
        "events/sensor_trigger": logged["sent_samples"],
        "events/controller_trigger": logged["sent_steps"],
        "events/packet/sc": sum(p[0] == "sc" for p in PACKETS),
        "events/packet/ca": sum(p[0] == "ca" for p in PACKETS),
        "actuator/buffer_depth": N_SLOTS,
        "actuator/dry": N_SLOTS,
        "actuator/safe_stop": N_SLOTS,
        "network/rtt_ms": N_RTT,
        "network/gap_m": N_STEPS,
        "timing/lateness_ms": N_SLOTS,
    }
    for side in ("right", "left"):
        counts[f"speed/{side}/true"] = N_SLOTS
        counts[f"speed/{side}/measured"] = N_SAMPLES
        counts[f"speed/{side}/estimated"] = N_STEPS
        counts[f"speed/{side}/reference"] = N_STEPS
    assert set(viz.ENTITY_PATHS) <= set(d), set(viz.ENTITY_PATHS) - set(d)
    for path, n in counts.items():
        e = d[path]
        if path.startswith("events/packet/"):
            assert e["rows"] == {"wall": n}, path
        else:
            assert e["rows"] == {"wall": n, "sample": n, "slot": n}, (path, e["rows"])
        assert e["n"] == n

    # the reference path: static, exactly what was given
    ref = d["world/reference"]
    assert ref["n"] == 0 and ref["static_rows"] >= 1
    np.testing.assert_allclose(ref["static"]["LineStrips2D:strips"], PATH_XY, atol=1e-6)

    # the true trajectory, point by point (float32 in the file), and its timelines
    wt = d["world/true"]
    pos = np.array(wt["values"]["Points2D:positions"])
    assert pos.shape == (N_SLOTS, 2)
    np.testing.assert_allclose(pos, [r[5][:2] for r in logged["slots"]], atol=1e-6)
    assert wt["times"]["slot"] == list(range(N_SLOTS))
    assert wt["times"]["sample"] == [i // N for i in range(N_SLOTS)]
    offset = np.array(wt["times"]["wall"]) - np.array([r[1] for r in logged["slots"]])
    assert np.all(offset == offset[0])  # one fixed monotonic -> UNIX offset
    assert abs(offset[0] - (time.time_ns() - time.monotonic_ns())) < 1e9
    robot = d["world/robot"]["values"]
    np.testing.assert_allclose(robot["Arrows2D:origins"], pos, atol=1e-6)
    th = np.array([r[5][2] for r in logged["slots"]])
    vec = viz.ROBOT_ARROW_M * np.column_stack((np.cos(th), np.sin(th)))
    np.testing.assert_allclose(robot["Arrows2D:vectors"], vec, atol=1e-6)

    # scalar values
    def scalars(path):
        return d[path]["values"]["Scalars:scalars"]

    np.testing.assert_allclose(scalars("voltage/right"), [r[2][0] for r in logged["slots"]])
    np.testing.assert_allclose(scalars("speed/left/true"), [r[3][1] for r in logged["slots"]])
    np.testing.assert_allclose(scalars("actuator/dry"), [float(r[7]) for r in logged["slots"]])
    np.testing.assert_allclose(scalars("timing/lateness_ms"), [r[8] / 1e6 for r in logged["slots"]])
    np.testing.assert_allclose(
        scalars("actuator/safe_stop"), [float(r[9]) for r in logged["slots"]]
    )
    safe = d["events/safe_stop"]
    assert safe["values"]["TextLog:text"] == [
        "stop (open_loop) at slot 10", "resume (fresh_packet) at slot 15"
    ]
    assert safe["values"]["TextLog:level"] == ["WARN", "INFO"]
    assert safe["times"]["slot"] == [10, 15]
    np.testing.assert_allclose(
        scalars("speed/right/measured"), [0.8 + 0.01 * k for k in range(N_SAMPLES)]
    )
    assert d["speed/right/measured"]["times"]["slot"] == [k * N for k in range(N_SAMPLES)]
    np.testing.assert_allclose(scalars("disturbance/estimate"), [0.05 * k for k in range(N_STEPS)])
    np.testing.assert_allclose(scalars("network/rtt_ms"), [30.0 + k for k in range(N_RTT)])
    assert scalars("events/sensor_trigger") == [1.0] * logged["sent_samples"]
    assert d["events/sensor_trigger"]["times"]["sample"] == list(range(0, N_SAMPLES, 3))
    np.testing.assert_allclose(
        d["world/odometry"]["values"]["Points2D:positions"],
        [(0.02 * k, -0.01 * k) for k in range(N_STEPS)],
        atol=1e-6,
    )
    texts = d["events/packet/ca"]["values"]["TextLog:text"]
    assert texts == ["sent seq=0", "dropped seq=0", "late seq=1", "sent seq=1"]
    assert d["events/packet/ca"]["values"]["TextLog:level"] == ["DEBUG", "WARN", "WARN", "DEBUG"]

    # styles are static and do not count as samples
    assert d["speed/right/true"]["static"]["SeriesLines:names"] == "right true"

    # the blueprint: in base.rrd only (the base role sends it)
    bps = [s for s in stores if s["kind"] == "blueprint"]
    assert [s["path"] for s in bps] == [str(f_base)]
    assert viz.read_blueprint(f_sensor) == []
    views = viz.read_blueprint(f_base)
    classes = sorted(v["class"] for v in views)
    # The text document shows the demo's summary figures (RerunSink.log_summary).
    assert classes == ["2D", "TextDocument", "TextLog"] + ["TimeSeries"] * 6
    assert {v["origin"] for v in views if v["class"] == "TextDocument"} == {viz.SUMMARY_PATH}
    origins = {v["origin"] for v in views if v["class"] == "TimeSeries"}
    assert {"speed/right", "speed/left", "disturbance", "voltage"} <= origins


@pytest.mark.parametrize(
    "role, send, expected",
    [
        ("base", True, 1),
        ("demo", True, 1),
        ("base", False, 0),
        ("sensor", True, 0),
        ("netem", True, 0),
    ],
)
def test_blueprint_only_from_base_or_demo(tmp_path, role, send, expected):
    f = tmp_path / f"{role}.rrd"
    s = viz.RerunSink(viz.parse_rerun(["save", str(f)]), role, "rid", send_blueprint=send)
    s.log(RoundTrip(time.monotonic_ns(), 1, 1_000_000))
    s.close()
    assert s.blueprint_sent == bool(expected)
    assert sum(st["kind"] == "blueprint" for st in viz.rrd_stores(f)) == expected
    assert viz.read_rrd(f)["network/rtt_ms"]["n"] == 1


def test_bad_packet_direction_is_counted_not_fatal(tmp_path):
    f = tmp_path / "x.rrd"
    s = viz.RerunSink(viz.parse_rerun(["save", str(f)]), "netem", "rid")
    t = time.monotonic_ns()
    s.log(PacketFate("sideways", 1, t, None, None, True))  # a link of another name
    s.log(packet_event(t, "sc", "sent", 2))
    s.close()
    assert s.stats["errors"] == 1 and "sideways" in s.stats["last_error"]
    assert viz.read_rrd(f)["events/packet/sc"]["values"]["TextLog:text"] == ["sent seq=2"]


# ------------------------------------------------------------------------ the caller's side


def test_off_logs_nothing_and_costs_nothing(monkeypatch):
    # --rerun off: no thread, no Rerun, and every log call returns before it enqueues
    # anything (no _put, nothing queued or counted). Rerun is a tripwire here: any use of it
    # (an import inside log, a recording opened) is seen. What a call costs is measured by
    # benchmarks/bench_viz.py (mode off, the baseline of its save mode).
    touched: list[str] = []

    class Tripwire:
        def __getattr__(self, name: str) -> None:
            touched.append(name)
            raise AssertionError(f"--rerun off touched rerun.{name}")

    monkeypatch.setitem(sys.modules, "rerun", Tripwire())
    puts = []
    monkeypatch.setattr(viz.RerunSink, "_put", lambda self, item: puts.append(item))
    before = threading.active_count()
    s = viz.RerunSink(viz.parse_rerun(None), "sensor", "rid")
    assert not s.enabled and s._rec is None and s._thread is None
    assert threading.active_count() == before
    stats0 = dict(s.stats)
    t0 = time.monotonic_ns()
    costs = []
    for i in range(5000):
        a = time.perf_counter_ns()
        s.log(slot_event(*slot_row(i, t0)))
        costs.append(time.perf_counter_ns() - a)
        s.log(SampleTaken(i, t0, (0.0, 0.0), True, None))
        s.log(step_event(i, t0, (0, 0), (0, 0), 0.0, (0, 0, 0), True, 1))
        s.log(packet_event(t0, "sc", "sent", i))
        s.log(packet_event(t0, "sc", "dropped", i))
        s.log(RoundTrip(t0, i, 1))
        s.log_refused(t0, {"bad_mac": i})
    assert puts == [] and touched == [] and len(s._q) == 0
    assert s.stats == stats0 and all(not v for v in stats0.values()), s.stats
    # A gross guard only, 10x and more above a loaded host's median (a few us): it catches
    # an off path that does the work of an on one (formats a record, imports Rerun per call).
    assert statistics.median(costs) < 100_000, statistics.median(costs)  # ns
    s.close()
    s.close()
    assert threading.active_count() == before and touched == []


def test_full_queue_drops_and_counts_instead_of_blocking(tmp_path):
    f = tmp_path / "full.rrd"
    # The thread sleeps 60 s between drains, so nothing leaves the queue of 10 before close().
    s = viz.RerunSink(
        viz.parse_rerun(["save", str(f)]), "sensor", "rid", queue_size=10, flush_interval=60.0
    )
    t0 = time.monotonic_ns()
    start = time.perf_counter()
    for i in range(1000):
        s.log(slot_event(*slot_row(i, t0)))
    elapsed = time.perf_counter() - start
    # Gross guards: a put that waited for the thread would wait its 60 s; 1000 calls take a
    # few ms even on a loaded host, and one call's worst is a preemption, well under 1 s.
    assert elapsed < 0.5
    assert s.stats["enqueued"] == 10 and s.stats["dropped_queue_full"] == 990
    assert s.stats["max_enqueue_ns"] < 1_000_000_000
    s.close()  # wakes the thread, which logs the 10 queued items
    assert s.stats["logged"] == 10
    assert viz.read_rrd(f)["world/true"]["times"]["slot"] == list(range(10))


def test_close_is_idempotent_and_leaves_no_thread(tmp_path):
    s = viz.RerunSink(viz.parse_rerun(["save", str(tmp_path / "c.rrd")]), "base", "rid")
    assert len(sink_threads()) == 1
    s.log(RoundTrip(time.monotonic_ns(), 0, 5_000_000))
    s.close()
    assert not sink_threads()
    s.close()
    s.close(timeout=0.0)
    s.log(RoundTrip(time.monotonic_ns(), 1, 5_000_000))  # after close: counted, ignored
    assert s.stats["dropped_closed"] == 1 and s.stats["logged"] == 1
    with viz.RerunSink(viz.parse_rerun(["save", str(tmp_path / "d.rrd")]), "demo", "rid"):
        assert len(sink_threads()) == 1
    assert not sink_threads()


# ------------------------------------------------------------------------ servers


def tcp_listeners() -> set[tuple[str, int]]:
    """(address, port) of every listening TCP socket on this machine, from /proc/net/tcp*."""
    out = set()
    for name, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        p = Path(name)
        if not p.exists():
            continue
        for line in p.read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] != "0A":  # TCP_LISTEN
                continue
            addr_hex, port_hex = fields[1].split(":")
            raw = bytes.fromhex(addr_hex)
            if v6:
                raw = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
                addr = socket.inet_ntop(socket.AF_INET6, raw)
            else:
                addr = socket.inet_ntop(socket.AF_INET, raw[::-1])
            out.add((addr, int(port_hex, 16)))
    return out


def wait_for(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def test_serve_binds_loopback_only(tmp_path):
    s = viz.RerunSink(viz.parse_rerun(["serve", "0"]), "base", "rid", path_xy=PATH_XY)
    try:
        port = s.serve_port
        assert port and s.url == f"rerun+http://127.0.0.1:{port}/proxy"
        assert wait_for(lambda: any(p == port for _, p in tcp_listeners()))
        on_port = {a for a, p in tcp_listeners() if p == port}
        assert on_port == {"127.0.0.1"}, on_port
        s.log(RoundTrip(time.monotonic_ns(), 0, 1_000_000))
        # an SDK can stream into it: a second process's sink would use "connect URL"
        c = viz.RerunSink(viz.parse_rerun(["connect", s.url]), "sensor", "rid")
        c.log(SampleTaken(0, time.monotonic_ns(), (0.1, 0.2), True, None))
        c.close(timeout=2.0)
        assert c.stats["logged"] == 1 and c.stats["errors"] == 0, c.stats
    finally:
        s.close()
    assert s.stats["errors"] == 0, s.stats
    assert wait_for(lambda: all(p != port for _, p in tcp_listeners()))


def test_serve_port_in_use_is_an_error_now():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(OSError, match=f"127.0.0.1:{port}"):
            viz.RerunSink(viz.parse_rerun(["serve", str(port)]), "sensor", "rid")
    assert not sink_threads()


def test_spawn_asks_the_viewer_to_bind_loopback(monkeypatch):
    import rerun_bindings

    calls = []
    monkeypatch.setattr(viz.spawn, "_viewer_listening", lambda port, host: False)
    monkeypatch.setattr(rerun_bindings, "spawn", lambda **kw: calls.append(kw) or 4242)
    assert viz.spawn_viewer(9911) == 4242
    assert calls[0]["port"] == 9911
    assert calls[0]["extra_args"] == ["--bind", "127.0.0.1"]
    viz.spawn_viewer(9912, bind="::1")
    assert calls[1]["extra_args"] == ["--bind", "::1"]
    monkeypatch.setattr(viz.spawn, "_viewer_listening", lambda port, host: True)
    assert viz.spawn_viewer(9911) is None and len(calls) == 2  # reuse a running viewer


def test_spawn_reuses_a_listening_viewer(monkeypatch):
    """spawn mode with something already on the port connects to it (no new viewer)."""
    import rerun_bindings

    monkeypatch.setattr(rerun_bindings, "spawn", lambda **kw: pytest.fail("spawned a viewer"))
    server = viz.RerunSink(viz.parse_rerun(["serve", "0"]), "base", "rid")
    try:
        port = server.serve_port
        s = viz.RerunSink(viz.parse_rerun(["spawn", str(port)]), "demo", "rid")
        assert s.viewer_pid is None and s.url == f"rerun+http://127.0.0.1:{port}/proxy"
        s.log(RoundTrip(time.monotonic_ns(), 0, 2_000_000))
        s.close(timeout=2.0)
        assert s.stats["logged"] == 1 and s.stats["errors"] == 0, s.stats
    finally:
        server.close()


@pytest.mark.skip(reason="spawn starts a native viewer window: no display here")
def test_spawn_real_viewer():  # pragma: no cover
    s = viz.RerunSink(viz.parse_rerun(["spawn"]), "demo", viz.new_recording_id())
    s.close()


def test_open_hint():
    hint = viz.open_hint(["run/sensor.rrd", Path("run/base.rrd")])
    exe, *files = hint.split()
    assert Path(exe).name == "rerun" and files == ["run/sensor.rrd", "run/base.rrd"]
    assert viz.open_hint("my run/a.rrd").endswith("'my run/a.rrd'")


# ------------------------------------------------------------------------ the blueprint, active


def activations(rrd: Path) -> list[tuple[str, str]]:
    """(make_active, make_default) of every blueprint activation in an .rrd, as Rerun's own
    `rerun rrd print` reads them."""
    import re
    import subprocess
    import sys

    out = subprocess.run(
        [str(Path(sys.executable).with_name("rerun")), "rrd", "print", str(rrd)],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout
    pat = r"BlueprintActivationCommand\(.*make_active: (\w+), make_default: (\w+)\)"
    return re.findall(pat, out)


@pytest.mark.parametrize("mode", ["save", "connect"])
def test_the_blueprint_is_sent_active_not_only_default(tmp_path, mode):
    """A default blueprint does not replace the layout a viewer has already made for data
    that came first (another process's stream, another file), so the sink sends it active:
    the user sees the project's views whether the run is saved, served or streamed."""
    import os
    import signal
    import subprocess
    import sys

    from tests import browser
    from tests.ports import free_ports

    f = tmp_path / "base.rrd"
    viewer = None
    if mode == "save":
        values = ["save", str(f)]
    else:  # a viewer-less Rerun server that saves what it receives
        (port,) = free_ports(1)
        viewer = subprocess.Popen(
            [str(Path(sys.executable).with_name("rerun")), "--bind", "127.0.0.1", "--port",
             str(port), "--save", str(f)],
            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "rerun.log", "w"),
            start_new_session=True, env=browser.quiet_rerun_env(tmp_path / "home"),
            # Ctrl-C stops it below: not ignored, even if this pytest was started with
            # SIGINT ignored (cmd & in a script), which a child would inherit.
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        assert wait_for(lambda: any(p == port for _, p in tcp_listeners()), 30)
        values = ["connect", f"rerun+http://127.0.0.1:{port}/proxy"]
    try:
        s = viz.RerunSink(viz.parse_rerun(values), "base", "rid", path_xy=PATH_XY)
        s.log(RoundTrip(time.monotonic_ns(), 1, 1_000_000))
        s.close()
    finally:
        if viewer is not None:
            # The server writes what it receives as it comes: wait for the blueprint in
            # the file (not a fixed time), then stop it. Its exit on Ctrl-C is Rerun's
            # business, not the sink's: a server still running 10 s later is killed,
            # and the log says so.
            wait_for(lambda: f.exists() and bool(activations(f)), 60)
            os.killpg(viewer.pid, signal.SIGINT)
            try:
                viewer.wait(timeout=10)
            except subprocess.TimeoutExpired:
                print(f"rerun server still running 10 s after SIGINT: killed "
                      f"({(tmp_path / 'rerun.log').read_text()[-500:]!r})")
                os.killpg(viewer.pid, signal.SIGKILL)
                viewer.wait(timeout=10)
    assert activations(f) == [("true", "true")]


def test_refusals_by_reason_reach_the_live_view(tmp_path):
    # Issue 16: every refusal reason (the station's implausible included) is in Rerun.
    f = tmp_path / "base.rrd"
    s = viz.RerunSink(viz.parse_rerun(["save", str(f)]), "base", "rid")
    t = time.monotonic_ns()
    s.log_refused(t, {"implausible": 3, "replay": 1})
    s.log_refused(t + 600_000_000, {"implausible": 5, "replay": 1, "stale": 2})
    s.close()
    d = viz.read_rrd(f)
    assert d["refused/implausible"]["values"]["Scalars:scalars"] == [3.0, 5.0]
    assert d["refused/stale"]["values"]["Scalars:scalars"] == [2.0]
    assert d["refused/replay"]["n"] == 2


def test_the_sinks_show_the_cores_own_events(tmp_path):
    """The live view reads the very events the cores emit (no copy of their fields): a
    short closed loop of the sans-IO node and station, every event handed to the sinks as
    the shells do, and the recording holds one row per slot, sample, step and round trip."""
    from base_station.station import BaseStation
    from common.config import load_config, resolve_scenario
    from common.system import build_system
    from sensor_node.node import SensorNode

    system = build_system(resolve_scenario(load_config(), "e"))
    node, station = SensorNode(system, 2), BaseStation(system)
    rid = viz.new_recording_id()
    f_s, f_b = tmp_path / "sensor.rrd", tmp_path / "base.rrd"
    sensor = viz.RerunSink(viz.parse_rerun(["save", str(f_s)]), "sensor", rid, n=system.N)
    base = viz.RerunSink(viz.parse_rerun(["save", str(f_b)]), "base", rid, n=system.N)
    seen: dict[type, list] = {}
    T = system.T_ns
    due: dict[int, list[bytes]] = {}
    for slot in range(60):
        t = slot * T
        for pkt in due.pop(slot, []):
            node.receive_datagram(pkt, t - 1)
        data = sample(node, t)
        node.actuate(t + 1000)
        if data is not None:
            for pkt in answer(station, data, t + 2000):
                due.setdefault(slot + 1, []).append(pkt)
        for core, sink in ((node, sensor), (station, base)):
            for ev in iter(core.next_event, None):
                seen.setdefault(type(ev), []).append(ev)
                sink.log(ev)
    sensor.close()
    base.close()
    assert sensor.stats["errors"] == base.stats["errors"] == 0
    d = viz.read_rrd([f_s, f_b])
    assert d["world/true"]["n"] == len(seen[SlotPlayed]) == 60
    assert d["speed/right/measured"]["n"] == len(seen[SampleTaken])
    assert d["world/odometry"]["n"] == len(seen[StationStep])
    assert d["network/rtt_ms"]["n"] == len(seen[RoundTrip]) > 5
    assert d["events/packet/sc"]["n"] == len(seen[MeasurementSent])
    assert d["events/packet/ca"]["n"] == len(seen[ControlSent]) + len(seen[ControlReceived])
    np.testing.assert_allclose(
        d["timing/lateness_ms"]["values"]["Scalars:scalars"], [1000 / 1e6] * 60
    )
    np.testing.assert_allclose(
        d["actuator/buffer_depth"]["values"]["Scalars:scalars"],
        [e.buffer_depth for e in seen[SlotPlayed]],
    )
