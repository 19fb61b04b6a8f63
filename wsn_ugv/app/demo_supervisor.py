"""The supervisor of `wsn-ugv demo` (:mod:`wsn_ugv.app.demo`): the three child processes,
their addresses and command lines, the faults it injects, the malformed-datagram sender and
the Rerun plan.

:func:`process_argvs` builds each child's command line from a
:class:`~wsn_ugv.app.demo_options.DemoOptions` and the resolved system; :class:`Child` runs
one with its stderr in a log file and waits for its ready line; :class:`Faults` kills and
restarts them on schedule.
"""


from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.config import config_paths, dump_toml, run_t_max
from common.link_params import DIRECTIONS, LinkParams
from wsn_io.lifecycle import die_with_parent
from wsn_io.viz import (
    RerunArgError,
    RerunSink,
    RerunSpec,
    open_hint,
    parse_rerun,
    spawn_viewer,
    url_host,
)
from wsn_ugv.app.demo_options import DemoOptions
from wsn_ugv.app.faults import Fault

READY_TIMEOUT_S = 30.0


STOP_TIMEOUT_S = 10.0


ROLES = ("netem", "base", "sensor")


def rerun_plan(
    values: list[str] | None, bind: str, out: Path, recording_id: str
) -> tuple[dict[str, list[str]], RerunSink | None, list[Path], str, RerunSpec | None]:
    """The --rerun flags of each child for the demo's --rerun, what the demo itself hosts,
    the files, the hint, and where the demo's own summary goes (:func:`summary_sink`).

    save (the default): every process saves OUT/<role>.rrd (the demo its summary in
    OUT/demo.rrd); connect URL: every process streams to URL; spawn: the demo starts a
    viewer on 127.0.0.1 and every process streams to it; serve: the demo hosts a gRPC
    server on 127.0.0.1 (and sends the blueprint) and every process streams to it (the
    summary goes to the hosted server); off: nothing.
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
        own = folder / "demo.rrd"
        return (flags, None, [*files, own], f"open the recording with: "
                f"{open_hint([*files, own])}", parse_rerun(["save", str(own)], bind))
    spec = parse_rerun(values, bind)
    if spec.mode == "off":
        return {r: ["--rerun", "off"] for r in ROLES}, None, [], "live view off", None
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
    own = None if host is not None else parse_rerun(["connect", url], bind)
    return flags, host, [], f"live view: rerun {url}", own


def summary_sink(
    host: RerunSink | None, spec: RerunSpec | None, recording_id: str
) -> RerunSink | None:
    """Where the demo logs the run's summary (:meth:`RerunSink.log_summary`): the server it
    hosts, else a sink of its own to ``spec`` (:func:`rerun_plan`), in the children's
    recording; None with the view off. The caller closes a sink it did not host."""
    if host is not None:
        return host
    if spec is None:
        return None
    return RerunSink(spec, "demo", recording_id, send_blueprint=False)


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


def interrupt(signum: int, frame: Any) -> None:  # noqa: ANN401 - a signal handler's frame
    """A SIGTERM handler that interrupts as Ctrl-C does (KeyboardInterrupt), once.

    Parameters
    ----------
    signum, frame
        What :func:`signal.signal` passes to a handler (unused).
    """
    # Once: a second SIGTERM must not cut the clean-up short.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def on_sigterm(handler: Any) -> Any:  # noqa: ANN401 - a signal handler or SIG_DFL/SIG_IGN
    """Install a SIGTERM handler from the main thread (elsewhere Python refuses: None).

    Parameters
    ----------
    handler
        The new handler (:func:`interrupt`, or the one a previous call returned).

    Returns
    -------
    The handler it replaced, or None off the main thread (nothing installed).
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, handler)


def process_argvs(
    opts: DemoOptions,
    cfg: dict[str, Any],
    system: Any,  # noqa: ANN401 - a common.system.System
    seed: int,
    out: Path,
    addr: dict[str, str],
    flags: dict[str, list[str]],
    rr_flags: dict[str, list[str]],
) -> dict[str, list[str]]:
    """The command line of each child (``netem``, ``base``, ``sensor``): its transport
    ``addr`` and ``flags`` (:func:`transport_plan`), the run folder's key, token, traces and
    summaries, the network model of the configuration as the proxy's flags, the Rerun flags
    and the CPUs. With ``--laps`` the merged configuration goes to ``OUT/config.toml`` for all."""
    sc = system.scenario
    key_file, token_file = out / "auth.key", out / "control.token"
    net = system.cfg["network"]
    py = sys.executable
    paths = config_paths(opts.config)
    config_file = paths[0] if len(paths) == 1 else None
    if opts.laps is not None or len(paths) > 1:
        # The processes read the same merged configuration (laps included, or the files of
        # several --config flags merged in order).
        config_file = str(out / "config.toml")
        Path(config_file).write_text(dump_toml(cfg) + "\n")
    common_args = ["--scenario", sc.name] + (["--config", config_file] if config_file else [])
    model = []
    for d in DIRECTIONS:
        # The proxy's flags of the one definition (common.link_params): the paper's always,
        # the impairments only when on (so a default run's argv is as before).
        params = LinkParams.from_toml(net[d])
        if params.delay_trace is not None:  # the proxy may start in another directory
            params = params.changed(delay_trace=os.path.abspath(params.delay_trace))
        model += params.to_argv(d)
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
        cpus = cpu_plan(opts.pin_cpus).get(name)
        if cpus:
            argv += ["--cpus", cpus]
    return {"netem": netem_argv, "base": base_argv, "sensor": sensor_argv}


