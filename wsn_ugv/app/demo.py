"""`wsn-ugv demo`: the three processes on loopback, the path once (or ``--laps L`` times)
in real time.

It starts the netem proxy (two directions), the base station and the sensor node as
separate processes, waits until the base station has reached the path end and stopped,
stops the others with SIGTERM, and writes a run folder: the processes' traces and logs,
their summaries, and ``summary.json`` (``completed``, ``J1``-``J4``, ``J1_true``,
``J2_true``, ``packets``, ``rejected``, ``lateness_ms``, ``rtt_ms``, ``addresses``, ...),
computed by the same :func:`wsn_ugv.app.sim.summarize_run` as in virtual time.

Ports, from ``--port-base N``: sensor node N, proxy sensor side N+1, proxy base side N+2,
base station N+3, proxy control N+4. ``--malformed RATE`` sends malformed datagrams to every
one of them; ``--laps L`` sets ``run.laps``; ``--fault SPEC`` (:mod:`wsn_ugv.app.faults`)
kills and restarts processes and ``summary.json`` then has ``faults`` (docs/design.md,
"Failure semantics").
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from common.config import ConfigError, dump_toml, load_config, resolve_scenario, run_t_max, validate
from common.energy import energy_brief, energy_summary, expand_sizes
from common.system import build_system
from wsn_io.files import write_json_atomic
from wsn_io.hostprobe import host_limited
from wsn_io.keyfiles import write_secret
from wsn_io.lifecycle import die_with_parent
from wsn_io.viz import (
    RerunArgError,
    RerunSink,
    add_rerun_arguments,
    new_recording_id,
    open_hint,
    parse_rerun,
    spawn_viewer,
    url_host,
)
from wsn_ugv.app.attack import Attack, CaptureError
from wsn_ugv.app.faults import Fault, FaultSpecError, Timeline, fault_effects, parse_faults
from wsn_ugv.app.sim import RunData, index_fields, summarize_run

READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of `wsn-ugv demo`."""
    p.add_argument(
        "--scenario", default="e", help="d or e (or any scenario with a network; default e)"
    )
    p.add_argument("--out", default=None, help="run folder (default runs/demo-<time>-<scenario>)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the summary here")
    p.add_argument(
        "--port-base",
        type=int,
        default=47100,
        metavar="N",
        help="ports N..N+4 on 127.0.0.1 (default 47100)",
    )
    p.add_argument("--config", default=None, help="TOML file merged over the defaults")
    p.add_argument("--seed", type=int, default=None, help="seed (default: run.seed)")
    p.add_argument(
        "--pin-cpus",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="with 2+ CPUs, pin the netem proxy to the last one and the sensor node and base "
        "station to the others, so the actuator's spin and the proxy's releases never wait "
        "for each other (default on)",
    )
    p.add_argument(
        "--malformed",
        type=float,
        default=0.0,
        metavar="RATE",
        help="malformed datagrams per second sent to every port during the run",
    )
    p.add_argument(
        "--attack",
        type=float,
        default=0.0,
        metavar="RATE",
        help="forged, untagged, tampered and replayed datagrams per second to the sensor node "
        "and to the base station (captured on lo: needs root); summary.json 'attack'",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="give up after this many seconds (default laps x run.t_max + 20)",
    )
    p.add_argument(
        "--laps",
        type=int,
        default=None,
        metavar="L",
        help="drive the closed path L times (run.laps; default from the configuration)",
    )
    p.add_argument(
        "--transport",
        choices=["udp", "zenoh"],
        default="udp",
        help="udp (default) or zenoh: peers on tcp/127.0.0.1:N+5..N+7, the keys "
        "wsn/ugv/ugv1/raw/* relayed by the netem proxy to wsn/ugv/ugv1/*",
    )
    p.add_argument(
        "--fault",
        default=None,
        metavar="SPEC",
        help="faults to inject: comma-separated kill:PROC@T and restart:PROC@T, PROC one of "
        "sensor, base, netem, T seconds from the start (kill = SIGKILL; restart = start "
        "again, the base with --resume), e.g. kill:base@8,restart:base@9",
    )
    add_rerun_arguments(p, save_folder=True)


ROLES = ("netem", "base", "sensor")


def rerun_plan(
    values: list[str] | None, bind: str, out: Path, recording_id: str
) -> tuple[dict[str, list[str]], RerunSink | None, list[Path], str]:
    """The --rerun flags of each child for the demo's --rerun, and what the demo itself hosts.

    save (the default): every process saves OUT/<role>.rrd; connect URL: every process
    streams to URL; spawn: the demo starts a viewer on 127.0.0.1 and every process streams
    to it; serve: the demo hosts a gRPC server on 127.0.0.1 (and sends the blueprint) and
    every process streams to it; off: nothing.
    """
    values = list(values or ["save"])
    rid = ["--rerun-recording-id", recording_id]
    host: RerunSink | None = None
    if values[0] == "save":
        # For the demo, save takes a folder (default: the run folder), one file per process.
        if len(values) > 2:
            raise RerunArgError("demo: --rerun save takes at most one folder")
        folder = Path(values[1]) if len(values) == 2 else out
        files = [folder / f"{r}.rrd" for r in ROLES]
        flags = {r: ["--rerun", "save", str(folder / f"{r}.rrd")] + rid for r in ROLES}
        return flags, None, files, f"open the recording with: {open_hint(files)}"
    spec = parse_rerun(values, bind)
    if spec.mode == "off":
        return {r: ["--rerun", "off"] for r in ROLES}, None, [], "live view off"
    if spec.mode == "connect":
        url = spec.url
    elif spec.mode == "spawn":
        port = spec.port("demo")
        spawn_viewer(port, spec.bind)
        url = f"rerun+http://{url_host(spec.bind)}:{port}/proxy"
    else:  # serve
        host = RerunSink(spec, "demo", recording_id)
        url = host.url
    flags = {r: ["--rerun", "connect", url] + rid for r in ROLES}
    return flags, host, [], f"live view: rerun {url}"


def transport_plan(transport: str, N: int) -> tuple[dict[str, str], dict[str, list[str]]]:
    """Each process's addresses and flags, all on 127.0.0.1 from port N."""
    lo = "127.0.0.1"
    addr = {"netem_control": f"{lo}:{N + 4}"}
    if transport == "udp":
        addr.update(
            sensor=f"{lo}:{N}",
            netem_sensor_side=f"{lo}:{N + 1}",
            netem_base_side=f"{lo}:{N + 2}",
            base=f"{lo}:{N + 3}",
        )
        flags = {
            "netem": [
                "--sensor-side",
                addr["netem_sensor_side"],
                "--base-side",
                addr["netem_base_side"],
                "--sensor",
                addr["sensor"],
                "--base",
                addr["base"],
            ],
            "base": ["--listen", addr["base"], "--peer", addr["netem_base_side"]],
            "sensor": ["--listen", addr["sensor"], "--peer", addr["netem_sensor_side"]],
        }
        return addr, flags
    relay, base, sensor = (f"tcp/{lo}:{N + i}" for i in (5, 6, 7))
    addr.update(netem=relay, base=base, sensor=sensor)
    z = ["--transport", "zenoh"]
    flags = {
        "netem": z + ["--zenoh-listen", relay],
        "base": z + ["--zenoh-raw", "--zenoh-listen", base, "--zenoh-connect", relay],
        "sensor": z
        + [
            "--zenoh-raw",
            "--zenoh-listen",
            sensor,
            "--zenoh-connect",
            relay,
            "--zenoh-connect",
            base,
        ],
    }
    return addr, flags


class Child:
    """A child process whose stderr goes to a log file and is watched for its ready line."""

    def __init__(self, name: str, argv: list[str], log: Path, append: bool = False) -> None:
        self.name = name
        self.argv = argv
        self.log_path = log
        self.ready = threading.Event()
        self.t_ready: float | None = None  # time.monotonic() of the ready line
        self.info: dict[str, Any] = {}
        self._log = open(log, "a" if append else "w", buffering=1)
        self._log.write("$ " + " ".join(argv) + "\n")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            argv,
            stdout=self._log,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            start_new_session=True,
            # Created from the demo's main thread, which lives as long as the demo: the
            # child goes when the demo goes, however it goes.
            preexec_fn=die_with_parent,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._log.write(line)
            if not self.ready.is_set() and line.startswith(f"{self.name}: ready "):
                self.t_ready = time.monotonic()
                try:
                    self.info = json.loads(line.split("ready ", 1)[1])
                except json.JSONDecodeError:
                    self.info = {}
                self.ready.set()

    def wait_ready(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the child's ``ready`` line; False if it did not come."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.ready.wait(0.05):
                return True
            if self.proc.poll() is not None:
                return False
        return False

    def kill(self) -> int | None:
        """SIGKILL (a crash: no clean-up, no summary); returns the exit code."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=2)
        self._log.write(f"[demo: killed with SIGKILL, exit {self.proc.returncode}]\n")
        return self.proc.returncode

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int:
        """SIGTERM, then SIGKILL if it does not go; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=2)
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode


#: The files a process writes in the run folder that a restarted one would overwrite (kept as
#: ``<stem>.boot<i><suffix>``); the base station appends to its traces instead.
BOOT_FILES = {
    "sensor": ("sensor_slots.csv", "sensor_samples.csv", "sensor_sends.csv",
               "sensor_summary.json", "sensor.rrd"),
    "base": ("base.rrd",),
    "netem": ("netem.csv", "netem_stats.json", "netem.rrd"),
}


class Faults:
    """Applies a --fault schedule to the demo's children: the current process of each role,
    every one started, and what was done when (times in s from the sensor node's slot 0)."""

    def __init__(
        self, faults: list[Fault], children: dict[str, Child], argvs: dict[str, list[str]],
        out: Path, t0_ns: int,
    ) -> None:
        self.pending = list(faults)
        self.current = dict(children)
        self.all = list(children.values())
        self.argvs = argvs
        self.out = out
        self.t0_ns = t0_ns
        self.boots = dict.fromkeys(children, 0)
        self.alive = dict.fromkeys(children, True)
        self.done: list[dict[str, Any]] = []
        self._restarted: dict[int, tuple[dict[str, Any], Child, float]] = {}

    def now_s(self) -> float:
        """Seconds since the sensor node's slot 0."""
        return (time.monotonic_ns() - self.t0_ns) / 1e9

    def due(self) -> None:
        """Apply every fault whose time has come; note the ready times of restarted ones."""
        while self.pending and self.now_s() >= self.pending[0].t:
            self._apply(self.pending.pop(0))
        for key, (rec, ch, t_start) in list(self._restarted.items()):
            if ch.t_ready is not None:
                rec["ready_after_s"] = round(ch.t_ready - t_start, 3)
                del self._restarted[key]

    def _apply(self, f: Fault) -> None:
        rec: dict[str, Any] = {"what": f.what, "proc": f.proc, "at": f.t}
        name = f.proc
        if f.what == "kill":
            ch = self.current[name]
            rec["done_at"] = round(self.now_s(), 3)
            rec["pid"] = ch.proc.pid
            rec["exit"] = ch.kill()
            self.alive[name] = False
            print(f"demo: fault {f}: killed {name} (pid {ch.proc.pid})", file=sys.stderr)
        else:
            boot = self.boots[name]
            for fn in BOOT_FILES[name]:
                p = self.out / fn
                if p.exists():
                    p.replace(p.with_name(f"{p.stem}.boot{boot}{p.suffix}"))
            argv = list(self.argvs[name]) + (["--resume"] if name == "base" else [])
            t_start = time.monotonic()
            ch = Child(name, argv, self.out / f"{name}.log", append=True)
            rec["done_at"] = round(self.now_s(), 3)
            rec["pid"] = ch.proc.pid
            self.boots[name] = boot + 1
            self.current[name] = ch
            self.all.append(ch)
            self.alive[name] = True
            self._restarted[id(rec)] = (rec, ch, t_start)
            print(f"demo: fault {f}: started {name} again (pid {ch.proc.pid})", file=sys.stderr)
        self.done.append(rec)

    def finished(self) -> bool:
        """The run is over: the base station stopped by itself, or nothing can end it."""
        base = self.current["base"]
        if self.alive["base"] and base.proc.poll() is not None:
            return True
        if any(f.proc == "base" and f.what == "restart" for f in self.pending):
            return False
        if not self.alive["base"]:
            # The base station is gone for good: the run ends with the sensor node.
            sensor = self.current["sensor"]
            return not self.alive["sensor"] or sensor.proc.poll() is not None
        return False

    def sensor_starts(self) -> list[int]:
        """CLOCK_MONOTONIC start_ns of every boot of the sensor node that became ready."""
        return [
            int(ch.info["start_ns"])
            for ch in self.all
            if ch.name == "sensor" and ch.info.get("start_ns") is not None
        ]


def _read_csv(path: Path) -> list[dict[str, str]]:
    try:
        with open(path, newline="") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def demo_timeline(out: Path, n_boots: int, t0_ns: int, T: float) -> Timeline:
    """The per-slot timeline of every sensor boot and the base's measurement arrivals, from
    the run folder's traces (times in s from ``t0_ns``), for :func:`fault_effects`."""
    files = [out / f"sensor_slots.boot{i}.csv" for i in range(n_boots - 1)]
    files.append(out / "sensor_slots.csv")
    t, boot, kp, w, safe = [], [], [], [], []
    for b, path in enumerate(files):
        for r in _read_csv(path):
            try:
                t.append((int(r["t_ns"]) - t0_ns) / 1e9)
                kp.append(int(r["kp"]) if r["kp"] not in ("", None) else -1)
                w.append((float(r["w_r"]), float(r["w_l"])))
                safe.append(r.get("safe_stop") in ("True", "1", "true"))
                boot.append(b)
            except (KeyError, ValueError):
                continue  # a row cut short by a kill -9
    meas = []
    for r in _read_csv(out / "base_steps.csv"):
        try:
            meas.append((int(r["t_ns"]) - t0_ns) / 1e9)
        except (KeyError, ValueError):
            continue
    return Timeline(
        t=np.array(t, dtype=float),
        boot=np.array(boot, dtype=int),
        kp=np.array(kp, dtype=int),
        w=np.array(w, dtype=float).reshape(-1, 2),
        safe=np.array(safe, dtype=bool),
        meas_t=np.sort(np.array(meas, dtype=float)),
        T=T,
    )


def safe_stop_counts(tl: Timeline) -> tuple[int, float]:
    """(safe stops, seconds under the watchdog) over every boot of a timeline."""
    if len(tl.t) == 0:
        return 0, 0.0
    starts = tl.safe.copy()
    starts[1:] &= ~tl.safe[:-1] | (tl.boot[1:] != tl.boot[:-1])
    return int(starts.sum()), float(tl.safe.sum() * tl.T)


class Malformed(threading.Thread):
    """Sends malformed datagrams at a fixed rate to every port (a soak test of the codecs)."""

    def __init__(self, ports: list[int], rate: float, seed: int) -> None:
        super().__init__(daemon=True)
        self.ports = ports
        self.period = 1.0 / rate
        self.rng = np.random.default_rng([seed, 99])
        self.sent = 0
        self._halt = threading.Event()

    def _payload(self) -> bytes:
        import msgpack

        kind = int(self.rng.integers(0, 5))
        if kind == 0:  # random bytes
            return self.rng.bytes(int(self.rng.integers(0, 200)))
        if kind == 1:  # valid msgpack, wrong shape
            return msgpack.packb({"v": 1, "t": "meas", "id": "ugv1", "seq": "x"})
        if kind == 2:  # NaN in the payload
            return msgpack.packb(
                {
                    "v": 1,
                    "t": "meas",
                    "id": "ugv1",
                    "seq": 1,
                    "k": 1,
                    "ts": 1,
                    "p": {"w": [float("nan"), 0.0], "ack": -1, "log": [], "n": 0},
                }
            )
        if kind == 3:  # truncated control packet
            return msgpack.packb(
                {
                    "v": 1,
                    "t": "ctrl",
                    "id": "ugv1",
                    "seq": 1,
                    "k": 1,
                    "ts": 1,
                    "p": {"u": [[1.0, 2.0]] * 40, "N": 2},
                }
            )[:37]
        return b"\xc1" * 1400  # msgpack's never-used byte, a full datagram of it

    def run(self) -> None:
        """The thread: send garbage to every port at the rate until :meth:`stop`."""
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        nxt = time.monotonic()
        while not self._halt.is_set():
            for p in self.ports:
                try:
                    s.sendto(self._payload(), ("127.0.0.1", p))
                    self.sent += 1
                except OSError:
                    pass
            nxt += self.period
            self._halt.wait(max(0.0, nxt - time.monotonic()))
        s.close()

    def stop(self) -> None:
        """Stop sending and join the thread."""
        self._halt.set()
        self.join(timeout=2)


def _load(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _packets(
    netem: dict[str, Any] | None, sensor: dict[str, Any] | None, base: dict[str, Any] | None
) -> dict[str, dict[str, int | None]]:
    out: dict[str, dict[str, int | None]] = {}
    links = (netem or {}).get("links", {})
    sent = {"sc": (sensor or {}).get("sent"), "ca": (base or {}).get("sent")}
    for d in ("sc", "ca"):
        ln = links.get(d, {})
        out[d] = {
            "sent": sent[d],
            "received_by_proxy": ln.get("received"),
            "delivered": ln.get("delivered"),
            "dropped": ln.get("dropped"),
            "reordered": ln.get("reordered"),
            "duplicated": ln.get("duplicated"),
        }
    return out


def run(args: argparse.Namespace) -> int:
    """`wsn-ugv demo`: the three processes on loopback, the path once, summary.json."""
    try:
        cfg = load_config(args.config)
        if getattr(args, "laps", None) is not None:
            cfg["run"]["laps"] = args.laps
            validate(cfg, "--laps")
        sc = resolve_scenario(cfg, args.scenario)
    except ConfigError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2
    if not sc.network:
        print(f"demo: scenario {sc.name} has no network; use d or e", file=sys.stderr)
        return 2
    if not 1024 <= args.port_base <= 65530:
        print("demo: --port-base must be in 1024..65530", file=sys.stderr)
        return 2
    system = build_system(sc)
    seed = cfg["run"]["seed"] if args.seed is None else args.seed
    out = (
        Path(args.out)
        if args.out
        else Path("runs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}-{sc.name}"
    )
    if args.malformed > 0 and args.transport != "udp":
        print("demo: --malformed sends UDP datagrams; use it with --transport udp", file=sys.stderr)
        return 2
    if args.attack > 0 and args.transport != "udp":
        print("demo: --attack sends UDP datagrams; use it with --transport udp", file=sys.stderr)
        return 2
    faults: list[Fault] = []
    if args.fault is not None:
        try:
            faults = parse_faults(args.fault)
        except FaultSpecError as e:
            print(f"demo: error: --fault: {e}", file=sys.stderr)
            return 2
    out.mkdir(parents=True, exist_ok=True)
    # A fresh key and control token per run, never readable by others (mode 0600).
    key_file, token_file = out / "auth.key", out / "control.token"
    write_secret(key_file, overwrite=True)
    write_secret(token_file, overwrite=True)
    recording_id = args.rerun_recording_id or new_recording_id()
    try:
        rr_flags, rr_host, rr_files, rr_hint = rerun_plan(
            args.rerun, args.rerun_bind, out, recording_id
        )
    except (RerunArgError, OSError) as e:
        print(f"demo: error: --rerun: {e}", file=sys.stderr)
        return 2
    N = args.port_base
    addr, flags = transport_plan(args.transport, N)
    net = system.cfg["network"]
    py = sys.executable
    config_file = args.config
    if getattr(args, "laps", None) is not None:
        # The processes read the same merged configuration, laps included.
        config_file = str(out / "config.toml")
        Path(config_file).write_text(dump_toml(cfg) + "\n")
    common_args = ["--scenario", sc.name] + (["--config", config_file] if config_file else [])
    model = []
    for d in ("sc", "ca"):
        c = net[d]
        for key in ("eta", "phi", "cap", "loss"):
            model += [f"--{d}-{key}", repr(c[key])]
        # The impairments beyond the paper, only when on (so a default run's argv is as before).
        ge = [c["ge_p"], c["ge_r"], c["ge_1h"], c["ge_1k"]]
        if ge[0] > 0 or ge[3] > 0:
            model += [f"--{d}-gemodel", ",".join(map(repr, ge))]
        if c["duplicate"] > 0:
            model += [f"--{d}-duplicate", repr(c["duplicate"])]
        if c["delay_trace"]:
            model += [f"--{d}-delay-trace", os.path.abspath(c["delay_trace"]),
                      f"--{d}-delay-trace-mode", c["delay_trace_mode"]]
    # The [link] plug-in, only when it is not the paper's (so a default run's argv is as
    # before): the proxy builds its links from the same plug-in as the simulator.
    link = system.cfg["link"]
    if link["kind"] != "shifted_exp_bernoulli" or link["params"]:
        model += ["--link", link["kind"],
                  "--link-params", json.dumps(link["params"])]
    netem_argv = [
        py,
        "-m",
        "netem",
        *flags["netem"],
        "--seed",
        str(seed),
        "--control",
        addr["netem_control"],
        "--control-token-file",
        str(token_file),
        "--trace",
        str(out / "netem.csv"),
        "--stats",
        str(out / "netem_stats.json"),
        *model,
        *rr_flags["netem"],
    ]
    base_argv = [
        py,
        "-m",
        "base_station",
        *flags["base"],
        "--out",
        str(out),
        "--key-file",
        str(key_file),
        *common_args,
        *rr_flags["base"],
    ]
    sensor_argv = [
        py,
        "-m",
        "sensor_node",
        *flags["sensor"],
        "--out",
        str(out),
        "--seed",
        str(seed),
        "--duration",
        str(run_t_max(sc.cfg) + 5.0),
        "--key-file",
        str(key_file),
        *common_args,
        *rr_flags["sensor"],
    ]
    for name, argv in (("netem", netem_argv), ("base", base_argv), ("sensor", sensor_argv)):
        cpus = cpu_plan(getattr(args, "pin_cpus", True)).get(name)
        if cpus:
            argv += ["--cpus", cpus]
    timeout = args.timeout if args.timeout is not None else run_t_max(sc.cfg) + 20.0
    if faults:
        timeout += faults[-1].t  # the last fault may restart the mission
    children: list[Child] = []
    fuzz: Malformed | None = None
    attack: Attack | None = None
    failures: list[str] = []
    orch: Faults | None = None
    t_wall0 = time.time()
    if args.attack > 0:
        try:
            attack = Attack(
                {"sensor": (N, N + 1), "base": (N + 3, N + 2)},
                args.attack,
                seed,
                out / "base_steps.csv",
                rows=system.h * system.N,
                N=system.N,
            )
        except CaptureError as e:
            print(f"demo: error: --attack: {e}", file=sys.stderr)
            return 2
    # SIGTERM (a supervisor, `timeout`, a test) interrupts like Ctrl-C, so that the clean-up
    # below stops every child, the restarted ones too.
    old_term = _on_sigterm(_interrupt)
    try:
        for name, argv in (("netem", netem_argv), ("base", base_argv)):
            ch = Child(name, argv, out / f"{name}.log")
            children.append(ch)
            if not ch.wait_ready(READY_TIMEOUT_S):
                raise RuntimeError(f"{name} did not start (see {ch.log_path})")
        sensor = Child("sensor", sensor_argv, out / "sensor.log")
        children.append(sensor)
        if not sensor.wait_ready(READY_TIMEOUT_S):
            raise RuntimeError(f"sensor did not start (see {sensor.log_path})")
        print(
            f"demo: scenario {sc.name}, seed {seed}, {args.transport} on 127.0.0.1 ports "
            f"{N}..{N + (7 if args.transport == 'zenoh' else 4)}; run folder {out}; {rr_hint}",
            file=sys.stderr,
        )
        if args.malformed > 0:
            fuzz = Malformed([N, N + 1, N + 2, N + 3], args.malformed, seed)
            fuzz.start()
        if attack is not None:
            attack.start()
        orch = Faults(
            faults,
            {ch.name: ch for ch in children},
            {"netem": netem_argv, "base": base_argv, "sensor": sensor_argv},
            out,
            int(sensor.info.get("start_ns") or time.monotonic_ns()),
        )
        t_end = time.monotonic() + timeout
        while not orch.finished():
            if time.monotonic() > t_end:
                failures.append(f"timeout: the base station did not finish within {timeout} s")
                break
            orch.due()
            time.sleep(0.01)
        orch.due()  # ready times of late restarts
    except RuntimeError as e:
        failures.append(str(e))
    except KeyboardInterrupt:
        failures.append("interrupted")
    finally:
        # Whatever happened, no child is left behind.
        codes = {}
        try:
            if fuzz is not None:
                fuzz.stop()
            if attack is not None:
                attack.stop()
        finally:
            # The current process of each role gives the exit code; killed ones are faults.
            current = orch.current if orch is not None else {ch.name: ch for ch in children}
            for ch in reversed(orch.all if orch is not None else children):
                code = ch.stop()
                if current.get(ch.name) is ch:
                    codes[ch.name] = code
            if rr_host is not None:
                rr_host.close()
            if old_term is not None:
                _on_sigterm(old_term)
    for name, code in codes.items():
        if code not in (0, None):
            failures.append(f"{name} exited with {code} (see {out / (name + '.log')})")
    restarted = {r["proc"] for r in orch.done if r["what"] == "restart"} if orch else set()
    summary = build_summary(
        system, out, seed, addr, codes, failures, fuzz, t_wall0, attack, restarted
    )
    if orch is not None and orch.sensor_starts():
        t0 = orch.sensor_starts()[0]
        tl = demo_timeline(out, orch.boots["sensor"] + 1, t0, system.T)
        summary["safe_stops"], summary["safe_stop_s"] = safe_stop_counts(tl)
        if faults:
            applied = [Fault(r["what"], r["proc"], r["done_at"]) for r in orch.done]
            effects = fault_effects(applied, tl)
            summary["faults"] = [
                {**rec, **{k: v for k, v in eff.items() if k not in ("what", "proc", "at")}}
                for rec, eff in zip(orch.done, effects, strict=True)
            ]
            summary["faults"] += [
                {"what": f.what, "proc": f.proc, "at": f.t, "done_at": None,
                 "note": "not applied: the run ended first"}
                for f in orch.pending
            ]
    summary["rerun"] = {
        "recording_id": recording_id,
        "files": [str(f) for f in rr_files],
        "hint": rr_hint,
    }
    write_json_atomic(out / "summary.json", summary)
    if args.json:
        write_json_atomic(args.json, summary)
    print_summary(summary, out)
    return 0 if summary["ok"] else 1


def _interrupt(signum: int, frame: Any) -> None:
    # Once: a second SIGTERM must not cut the clean-up short.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def _on_sigterm(handler: Any) -> Any:
    """Install a SIGTERM handler from the main thread (elsewhere Python refuses: None)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, handler)


def build_summary(
    system: Any,
    out: Path,
    seed: int,
    addr: dict[str, str],
    codes: dict[str, int],
    failures: list[str],
    fuzz: Malformed | None,
    t_wall0: float,
    attack: Attack | None = None,
    restarted: Iterable[str] = (),
) -> dict[str, Any]:
    """summary.json of a run folder: J1-J4 (40)-(43) from the processes' own summaries,
    the packet counts, the timing and what went wrong. ``restarted``: the processes that
    ``--fault`` started again (their summaries cover their last boot)."""
    sensor = _load(out / "sensor_summary.json")
    base = _load(out / "base_summary.json")
    netem = _load(out / "netem_stats.json")
    summary: dict[str, Any] = {
        "scenario": system.scenario.name,
        "seed": seed,
        "transport": ((sensor or {}).get("transport") or {}).get("transport", "udp"),
        "addresses": addr,
        "exit_codes": codes,
        "wall_time_s": time.time() - t_wall0,
    }
    if sensor is None or base is None:
        failures.append("a process left no summary")
        summary.update({"completed": False, "ok": False, "failures": failures})
        return summary
    start = sensor["start_ns"]
    truth = sensor["truth"]
    data = RunData(
        odometry={int(k): tuple(v) for k, v in base["odometry"].items()},
        done_k=base["done_k"],
        d_hat={int(k): v for k, v in base["d_hat"].items()},
        slot=np.array(truth["slot"], dtype=int),
        true_pose=np.array(truth["pose"]),
        true_d=np.array(truth["d"]),
        final_xy=tuple(truth["final_xy"]),
        t_start=sensor["t_start"],
        sc_sends=np.array(sensor["sends"]),
        # (A base station that outlived a sensor reboot also sent before this boot's slot 0.)
        ca_sends=np.array(
            [(t - start) / 1e9 for t in base["sends_ns"] if t >= start], dtype=float
        ),
        t_end=sensor["slots"] * system.T,
    )
    st = summarize_run(system, data)
    summary.update(
        {
            "completed": st.completed,
            "reached_end": st.reached,
            "t_start": data.t_start,
            "t_done": st.t_done,
            **index_fields(st.costs, st.costs_true),
            "disturbance_rms_error_ratio": st.disturbance_rms_error_ratio,
            "packets": _packets(netem, sensor, base),
            "rejected": {
                "sensor": sum(sensor["rejected"].values()),
                "base": sum(base["rejected"].values()),
                "by_reason": {"sensor": sensor["rejected"], "base": base["rejected"]},
            },
            # Every refusal of each process by reason, its own checks included (the station's
            # implausible, stale, old_epoch, superseded; the node's control_*).
            "refused": {"sensor": sensor.get("refused"), "base": base.get("refused")},
            "malformed_sent": fuzz.sent if fuzz else 0,
            "auth": {
                "sensor": sensor.get("auth"),
                "base": base.get("auth"),
                "key_mismatch": any(
                    (p.get("auth") or {}).get("key_mismatch") for p in (sensor, base)
                ),
            },
            "lateness_ms": sensor["lateness_ms"],
            "rtt_ms": sensor["rtt_ms"],
            "stalls": {
                "sensor": _stall_brief(sensor.get("stalls")),
                "netem": _stall_brief((netem or {}).get("stall_monitor")),
            },
            "netem_added_error_us": (netem or {}).get("added_error_us"),
            **_host_fields(sensor, base, netem),
            "base_compute_ms": base.get("compute_ms"),
            "dry_slots": sensor.get("dry_slots"),
            # The last boot's; the demo recounts them over every boot from the traces.
            "safe_stops": sensor.get("safe_stops"),
            "safe_stop_s": sensor.get("safe_stop_s"),
            "resyncs": base.get("resyncs"),
            "old_epoch": {"sensor": sensor.get("old_epoch"), "base": base.get("old_epoch")},
            "max_path_error_m": st.max_path_error_m,
            "late_fraction": (
                sensor["late_round_trips"] / sensor["round_trips"]
                if sensor.get("round_trips")
                else None
            ),
        }
    )
    summary["energy"] = demo_energy(system, sensor, base)
    if summary["auth"]["key_mismatch"]:
        failures.append(
            "auth.key_mismatch: a process rejected every datagram of its peer for its MAC "
            "(different keys, or a key on one side only)"
        )
    if attack is not None:
        summary["attack"] = attack.report(
            {"sensor": sensor.get("rejected"), "base": base.get("rejected")}, restarted
        )
        if not summary["attack"]["matched"]:
            failures.append(
                "attack: the rejections counted differ from what was sent "
                f"(expected {summary['attack']['expected_rejected']}, "
                f"observed {summary['attack']['observed_rejected']})"
            )
    if not st.completed:
        failures.append("the robot did not complete the path")
    summary["failures"] = failures
    summary["ok"] = not failures
    return summary


def demo_energy(system: Any, sensor: dict, base: dict) -> dict[str, Any] | None:
    """The ``energy`` section (common/energy.py) from the datagram sizes the two processes
    counted and the sensor's per-slot truth; None for summaries that predate the counts.

    A resumed base station counts its own boot only, so after a base restart its radio
    figures cover the last boot.
    """
    sizes_s, sizes_b = sensor.get("datagram_bytes"), base.get("datagram_bytes")
    truth = sensor["truth"]
    if sizes_s is None or sizes_b is None or "u" not in truth:
        return None
    n = len(truth["u"])
    return energy_summary(
        system.cfg,
        expand_sizes(sizes_s["sent"]),
        expand_sizes(sizes_s["received"]),
        expand_sizes(sizes_b["sent"]),
        expand_sizes(sizes_b["received"]),
        sensor["slots"] * system.T,
        sum(sizes_s["sent"].values()),
        np.array(truth["u"], dtype=float).reshape(n, 2),
        np.array(truth["w"], dtype=float).reshape(n, 2),
        np.array(truth["d"], dtype=float),
    )


def add_summarize_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of `wsn-ugv summarize`."""
    p.add_argument("folder", help="a run folder with sensor_summary.json and base_summary.json")
    p.add_argument("--scenario", default="e")
    p.add_argument("--config", default=None)
    p.add_argument("--json", default=None, metavar="FILE", help="also write the summary here")


def run_summarize(args: argparse.Namespace) -> int:
    """`wsn-ugv summarize DIR`: summary.json for a run made by separate processes."""
    try:
        cfg = load_config(args.config)
        system = build_system(resolve_scenario(cfg, args.scenario))
    except ConfigError as e:
        print(f"summarize: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.folder)
    sensor = _load(out / "sensor_summary.json") or {}
    base = _load(out / "base_summary.json") or {}
    addr = {"sensor": sensor.get("listen"), "base": base.get("listen")}
    summary = build_summary(
        system, out, sensor.get("seed", cfg["run"]["seed"]), addr, {}, [], None, time.time()
    )
    summary.pop("wall_time_s", None)
    write_json_atomic(out / "summary.json", summary)
    if args.json:
        write_json_atomic(args.json, summary)
    print_summary(summary, out)
    return 0 if summary["ok"] else 1


def cpu_plan(pin: bool) -> dict[str, str]:
    """``--cpus`` of each process: the proxy alone on the last allowed CPU, the sensor node
    and the base station on the others; nothing with fewer than 2 CPUs or ``pin`` off."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (OSError, AttributeError):
        return {}
    if not pin or len(cpus) < 2:
        return {}
    rest = ",".join(map(str, cpus[:-1]))
    return {"netem": str(cpus[-1]), "sensor": rest, "base": rest}


def _host_brief(host: dict | None) -> dict | None:
    """A process's host probe without the stall windows."""
    if not host:
        return None
    out = dict(host)
    if "stalls" in out:
        out["stalls"] = {k: v for k, v in out["stalls"].items() if k != "windows_ns"}
    return out


def _host_fields(sensor: dict, base: dict, netem: dict | None) -> dict:
    """``host`` (each process's probe), the ratios of the product's p99s to the host's p99
    in the same run, and ``host_limited``: whether the worse host timer p99 of the proxy and
    the sensor node exceeded HOST_NOISE_SHARE of the mean emulated delay."""
    netem = netem or {}
    hosts = {"sensor": sensor.get("host"), "base": base.get("host"), "netem": netem.get("host")}
    # The two whose timers are the emulation: the proxy's releases and the actuator's slots
    # (the base station answers on arrival, at normal priority; its probe is reported too).
    p99s = [h["timer_wake_us"]["p99"] for k, h in hosts.items()
            if k != "base" and h and (h.get("timer_wake_us") or {}).get("p99") is not None]
    links = (netem.get("links") or {}).values()
    means = [(ls["delay_ms"]["mean"], ls["delivered"]) for ls in links
             if (ls.get("delay_ms") or {}).get("mean") is not None and ls.get("delivered")]
    n = sum(k for _, k in means)
    mean_s = sum(m * k for m, k in means) / n / 1e3 if n else None
    worst = {"timer_wake_us": {"p99": max(p99s)}} if p99s else {}
    return {
        "host": {k: _host_brief(v) for k, v in hosts.items()},
        "lateness_over_host_p99": sensor.get("lateness_over_host_p99"),
        "netem_added_error_over_host_p99": netem.get("added_error_over_host_p99"),
        **host_limited(worst, mean_s),
    }


def _stall_brief(m: dict[str, Any] | None) -> dict[str, Any] | None:
    if not m:
        return None
    return {k: m.get(k) for k in ("stalls", "stall_max_ms", "stall_total_ms", "by_kind")}


def print_summary(s: dict[str, Any], out: Path) -> None:
    """The demo's summary as a few lines on stdout."""
    def f(v: Any, nd: int = 2) -> str:
        return "n/a" if v is None else f"{v:.{nd}f}"

    print(f"demo: scenario {s['scenario']} {'completed' if s.get('completed') else 'FAILED'}")
    if "J1" in s:
        print(
            f"  J1 = {f(s['J1'])} mm  J2 = {f(s['J2'])} mm  J3 = {f(s['J3'])} s  "
            f"J4 = {f(s['J4'])} %   (true pose: J1 = {f(s['J1_true'])}, "
            f"J2 = {f(s['J2_true'])} mm)"
        )
        lat, rtt = s["lateness_ms"], s["rtt_ms"]
        print(
            f"  actuation lateness p50 {f(lat['p50'], 3)} p99 {f(lat['p99'], 3)} "
            f"max {f(lat['max'], 3)} ms; rtt p50 {f(rtt['p50'], 1)} p99 {f(rtt['p99'], 1)} "
            f"max {f(rtt['max'], 1)} ms"
        )
        for d, p in s["packets"].items():
            print(
                f"  {d}: sent {p['sent']} delivered {p['delivered']} dropped {p['dropped']} "
                f"reordered {p['reordered']}"
            )
        if s.get("energy"):
            print("  " + energy_brief(s["energy"]))
        print(
            f"  rejected malformed datagrams: sensor {s['rejected']['sensor']}, "
            f"base {s['rejected']['base']} (sent {s['malformed_sent']})"
        )
        refused = {
            name: {r: n for r, n in (by or {}).items() if n}
            for name, by in s.get("refused", {}).items()
        }
        if any(refused.values()):
            print(f"  refused by reason: {refused}")
        if "attack" in s:
            a = s["attack"]
            print(
                f"  attack: sent {a['total']} ({a['sent']}); rejected as expected: "
                f"{'yes' if a['matched'] else 'NO'} {a['observed_rejected']}"
            )
    for msg in s.get("failures", []):
        print(f"  failure: {msg}")
    print(f"  run folder: {out}  (summary.json)")
    if s.get("rerun", {}).get("hint"):
        print(f"  {s['rerun']['hint']}")
