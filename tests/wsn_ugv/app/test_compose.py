"""docker-compose.yml, run for real on a Docker engine, or emulated where none can start.

Real engine (``tests/engine.py``): a private dockerd in a network namespace with no route
off the machine, the project's image built from the real Dockerfile on a debootstrapped
Debian (Python 3.11) from wheels built on the host, with no network during the build, and
the real compose file run with ``docker compose`` (v2) or ``docker-compose`` (v1). Where
Playwright and Debian's chromium are there, the viewer is open in a browser on the same
machine during the run.

Fallback, where no engine can start: the test reads docker-compose.yml, interpolates it as
docker compose would (``${VAR}``, ``${VAR:-default}``, ``$$``), and runs each service's
command, with its environment, as a separate host: one Linux network namespace per service,
veth pairs on a bridge (itself in a namespace of its own, so the host's network is never
touched), and a hosts file per namespace (``ip netns exec`` bind-mounts
``/etc/netns/<ns>/hosts`` over ``/etc/hosts``, see ip-netns(8)) so that service names
resolve. The image's ``/runs`` volume becomes a temporary folder.

Either way the robot must complete the path; ``-s`` shows which of the two ran
(``compose: real engine`` or ``compose: netns fallback``).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from tests import browser, engine

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[3]
COMPOSE = ROOT / "docker-compose.yml"
SUBNET = "10.231.77"  # addresses exist only inside the namespaces this test creates

# Real processes in containers (or namespaces) on the wall clock, but nothing of the run is
# measured: it asserts completion and a gross stop guard, which hold under any load. So it
# runs in the parallel tier, the two tests on one worker, handed out first.
pytestmark = [pytest.mark.live, pytest.mark.xdist_group("compose")]

# Gross guard (issue 23): the sensor node and the proxy stop within this of the base
# station's summary (--stop-when; they took under a second on a loaded 2-core host).
STOP_GUARD_S = 10.0


def interpolate(text: str, env: dict[str, str]) -> str:
    """Compose variable interpolation: ${VAR}, ${VAR:-default}, ${VAR-default}, $VAR, $$."""

    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name = m.group("braced") or m.group("bare")
        op, default = m.group("op"), m.group("default") or ""
        val = env.get(name)
        if op == ":-":
            return val if val else default
        if op == "-":
            return val if val is not None else default
        return val or ""

    pat = re.compile(r"\$\$|\$\{(?P<braced>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?-)"
                     r"(?P<default>[^}]*))?\}|\$(?P<bare>[A-Za-z_][A-Za-z0-9_]*)")
    return pat.sub(sub, text)


def test_interpolation_follows_compose():
    env = {"A": "1", "E": ""}
    assert interpolate("${A:-9} ${B:-9} ${E:-9} ${E-9} $A $$HOME", env) == "1 9 9  1 $HOME"


def load_services(env: dict[str, str]) -> dict[str, dict]:
    doc = yaml.safe_load(interpolate(COMPOSE.read_text(), env))
    return {name: svc for name, svc in doc["services"].items() if not svc.get("profiles")}


def start_order(services: dict[str, dict]) -> list[str]:
    order: list[str] = []

    def visit(n: str) -> None:
        if n in order:
            return
        deps = services[n].get("depends_on", [])
        for d in deps if isinstance(deps, list) else list(deps):
            visit(d)
        order.append(n)

    for n in services:
        visit(n)
    return order


def sh(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, check=check)


class Namespaces:
    """One namespace per service on a bridge that lives in a namespace of its own."""

    def __init__(self, names: list[str]) -> None:
        tag = uuid.uuid4().hex[:6]
        self.bridge_ns = f"wsnugv-br-{tag}"
        self.ns = {n: f"wsnugv-{i}-{tag}" for i, n in enumerate(names)}
        self.ip = {n: f"{SUBNET}.{i + 2}" for i, n in enumerate(names)}
        self.tag = tag
        self.created: list[str] = []

    def up(self) -> None:
        sh("ip", "netns", "add", self.bridge_ns)
        self.created.append(self.bridge_ns)
        b = ["ip", "netns", "exec", self.bridge_ns]
        sh(*b, "ip", "link", "add", "br0", "type", "bridge")
        sh(*b, "ip", "link", "set", "br0", "up")
        hosts = "127.0.0.1 localhost\n" + "".join(
            f"{ip} {name}\n" for name, ip in self.ip.items())
        for i, (name, ns) in enumerate(self.ns.items()):
            sh("ip", "netns", "add", ns)
            self.created.append(ns)
            e = ["ip", "netns", "exec", ns]
            sh(*e, "ip", "link", "set", "lo", "up")
            # Both ends are created inside the bridge namespace and one is moved: the
            # root namespace never holds either.
            sh(*b, "ip", "link", "add", f"v{i}", "type", "veth", "peer", "name", f"p{i}")
            sh(*b, "ip", "link", "set", f"v{i}", "netns", ns)
            sh(*b, "ip", "link", "set", f"p{i}", "master", "br0")
            sh(*b, "ip", "link", "set", f"p{i}", "up")
            sh(*e, "ip", "link", "set", f"v{i}", "name", "eth0")
            sh(*e, "ip", "addr", "add", f"{self.ip[name]}/24", "dev", "eth0")
            sh(*e, "ip", "link", "set", "eth0", "up")
            d = Path("/etc/netns") / ns
            d.mkdir(parents=True, exist_ok=True)
            (d / "hosts").write_text(hosts)

    def down(self) -> None:
        for ns in reversed(self.created):
            sh("ip", "netns", "pids", ns, check=False)
            out = sh("ip", "netns", "pids", ns, check=False).stdout.split()
            for pid in out:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            sh("ip", "netns", "del", ns, check=False)
            shutil.rmtree(Path("/etc/netns") / ns, ignore_errors=True)


def namespaces_available() -> str | None:
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    probe = f"wsnugv-probe-{uuid.uuid4().hex[:6]}"
    r = sh("ip", "netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    sh("ip", "netns", "del", probe, check=False)
    return None


def run_in_namespaces(tmp_path: Path) -> None:
    env = {"DURATION": "34", "SEED": "3"}
    services = load_services(env)
    assert {"netem", "base_station", "sensor_node", "rerun"} <= set(services)
    order = start_order(services)
    assert order.index("netem") < order.index("sensor_node")
    venv_bin = str(Path(sys.executable).parent)
    runs = tmp_path / "runs"
    runs.mkdir()
    nets = Namespaces(order)
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    try:
        nets.up()
        for name in order:
            svc = services[name]
            # depends_on with condition service_completed_successfully: compose waits for
            # that (one-shot) service to exit 0 before it starts this one.
            deps = svc.get("depends_on") or {}
            for dep, spec in (deps.items() if isinstance(deps, dict) else []):
                if (spec or {}).get("condition") == "service_completed_successfully":
                    assert procs[dep].wait(timeout=60) == 0, f"{dep} failed"
            cmd = svc["command"]
            argv = shlex.split(cmd) if isinstance(cmd, str) else list(cmd)
            argv = [a.replace("/runs", str(runs)) for a in argv]
            argv[0] = shutil.which(argv[0], path=venv_bin) or argv[0]
            senv = dict(os.environ)
            senv.update({k: str(v) for k, v in (svc.get("environment") or {}).items()})
            senv["PATH"] = venv_bin + os.pathsep + senv.get("PATH", "")
            senv["HOME"] = browser.quiet_rerun_env(tmp_path / f"home-{name}")["HOME"]
            logs[name] = open(tmp_path / f"{name}.log", "w")
            procs[name] = subprocess.Popen(
                ["ip", "netns", "exec", nets.ns[name], *argv], stdout=logs[name],
                stderr=subprocess.STDOUT, env=senv, cwd=runs)
            time.sleep(0.5)
        # The base station stops by itself after the path end (plus run.t_after_done);
        # the sensor node and the proxy follow when its summary is written (--stop-when),
        # long before DURATION.
        procs["base_station"].wait(timeout=90)
        t_base = time.monotonic()
        for name in ("sensor_node", "netem"):
            procs[name].wait(timeout=STOP_GUARD_S + 5)
        after_base = time.monotonic() - t_base
        assert after_base < STOP_GUARD_S, f"the sensor node and netem ran on {after_base:.1f} s"
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs.values():
            f.close()
        nets.down()
    text = {n: (tmp_path / f"{n}.log").read_text() for n in logs}
    for name in ("keygen", "base_station", "sensor_node", "netem"):
        assert procs[name].returncode == 0, f"{name}:\n{text[name][-3000:]}"
    # The services authenticated every datagram with the key keygen made (mode 0600).
    assert (runs / "auth.key").stat().st_mode & 0o777 == 0o600
    r = subprocess.run([sys.executable, "-m", "wsn_ugv.app.cli", "summarize", str(runs)],
                       capture_output=True, text=True, timeout=60)
    check_run(runs, r.stdout + r.stderr)


def check_run(runs: Path, log: str) -> dict:
    """What either way of running the file must give: the robot completed, the services
    talked (authenticated, over the compose network, not loopback), streamed to the
    viewer, and the summary has its energy section from the datagrams really sent."""
    summary = json.loads((runs / "summary.json").read_text())
    assert summary["completed"] is True, log
    assert summary["packets"]["sc"]["sent"] > 50
    sensor = json.loads((runs / "sensor_summary.json").read_text())
    assert sensor["listen"].startswith("0.0.0.0")
    assert sensor["control_received"] > 20
    assert sensor["auth"]["enabled"] and not summary["auth"]["key_mismatch"]
    assert sensor["rejected"] == {}
    base = json.loads((runs / "base_summary.json").read_text())
    for st in (sensor["rerun"], base["rerun"]):
        assert st["logged"] > 0 and st["errors"] == 0, st
    e = summary["energy"]
    assert e["sensor"]["always_on"]["datagrams_sent"] == sensor["sent"]
    assert e["bytes_sent"]["ca"] > e["bytes_sent"]["sc"] > 0  # control packets are larger
    return summary


# ------------------------------------------------------------------ on a real engine

VIEWER_URL = "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"


def hex_ip(h: str) -> str:
    """An address of /proc/net/route (little-endian hex) as a dotted quad."""
    return ".".join(str(b) for b in bytes.fromhex(h)[::-1])


class Compose:
    """The real docker-compose.yml, as project ``name`` with its folder at ``folder``."""

    def __init__(self, eng: engine.Engine, folder: Path, env: dict[str, str]) -> None:
        cli = engine.compose_cli(eng.env)
        assert cli is not None
        self.cli, self.version = cli
        self.eng = eng
        self.name = f"wsnugv{os.getpid()}"
        self.env = dict(eng.env, **env)
        self.base = [*self.cli, "-p", self.name, "--project-directory", str(folder),
                     "-f", str(COMPOSE)]

    def __call__(self, *args: str, check: bool = True, timeout: float = 300):
        r = subprocess.run([*self.base, *args], capture_output=True, text=True,
                           env=self.env, timeout=timeout)
        if check and r.returncode != 0:
            raise AssertionError(f"compose {' '.join(args)}:\n{r.stdout}\n{r.stderr}"[-4000:])
        return r

    def container(self, service: str) -> str:
        out = self("ps", "-q", service).stdout.split()
        assert out, f"no container for {service}"
        return out[0]

    def state(self, cid: str) -> tuple[str, int]:
        st = self.eng.docker("inspect", "-f", "{{.State.Status}} {{.State.ExitCode}}", cid)
        status, code = st.stdout.split()
        return status, int(code)


def timed(f, *a, **kw) -> tuple[float, object]:
    t0 = time.monotonic()
    r = f(*a, **kw)
    return time.monotonic() - t0, r


def check_no_route_off_the_machine(eng: engine.Engine, cids: dict[str, str]) -> None:
    """The engine's namespace has no default route and no link but its own bridges; every
    container's gateway is one of those bridges."""
    assert "default" not in eng.routes(), eng.routes()
    links = eng.links()
    assert all(n == "lo" or n.startswith(("br-", "veth")) for n in links), links
    own = set(re.findall(r"src (\d+\.\d+\.\d+\.\d+)", eng.routes()))
    for svc, cid in cids.items():
        table = eng.docker("exec", cid, "cat", "/proc/net/route").stdout.splitlines()[1:]
        gws = {hex_ip(f.split()[2]) for f in table if f.split()[1] == "00000000"}
        assert gws <= own, f"{svc}: default gateway {gws} is not one of the engine's {own}"


def run_on_engine(eng: engine.Engine, tmp_path: Path, t_engine: float,
                  live_note=lambda text: None) -> None:
    log = print
    t_base, base = timed(engine.base_image, eng, log)
    t_build, _ = timed(engine.build_image, eng, base, tmp_path / "context", log)
    folder = tmp_path / "project"
    (folder / "runs" / "compose").mkdir(parents=True)
    rid = f"compose-test-{uuid.uuid4().hex[:8]}"
    env = {"SEED": "3", "SCENARIO": "e", "RECORDING_ID": rid}
    c = Compose(eng, folder, env)
    log(f"compose: real engine, {c.version}; engine up in {t_engine:.1f} s, base {base} "
        f"({t_base:.0f} s), image built in {t_build:.0f} s")
    # One recording id for every service that streams to the viewer.
    cfg = yaml.safe_load(c("config").stdout)["services"]
    streams = [n for n, v in cfg.items() if "--rerun connect" in str(v.get("command"))]
    assert set(streams) == {"netem", "base_station", "sensor_node"}, streams
    assert all(f"--rerun-recording-id {rid}" in str(cfg[n]["command"]) for n in streams)
    runs = folder / "runs" / "compose"
    shot = None
    if browser.missing() is not None:
        live_note(f"ran without the viewer open in a browser: {browser.missing()}")
    try:
        t_up, _ = timed(c, "up", "-d", "--no-build")
        t_cli, _ = timed(c, "ps")  # the CLI's own start-up and a query of the engine
        cids = {s: c.container(s) for s in ("netem", "base_station", "sensor_node", "rerun")}
        check_no_route_off_the_machine(eng, cids)
        with (browser.page(browser.wrapper(tmp_path, eng.nsenter), log)
              if browser.missing() is None else _nothing()) as pg:
            if pg is not None:
                pg.goto(VIEWER_URL)
                log("compose: the viewer is open in chromium during the run")
            t0 = time.monotonic()
            while c.state(cids["base_station"])[0] != "exited":
                assert time.monotonic() - t0 < 150, "the base station did not stop by itself"
                time.sleep(1)
            t_run = time.monotonic() - t0
            # The base station is done (path end + run.t_after_done): the sensor node and
            # the proxy stop by themselves when its summary is written (--stop-when), as
            # the demo stops them; a robot left running would hold its last command.
            stops = {}
            t_base = time.monotonic()
            for s in ("sensor_node", "netem"):
                while c.state(cids[s])[0] != "exited":
                    assert time.monotonic() - t_base < 15, f"{s} ran on after the base"
                    time.sleep(0.2)
                stops[s] = time.monotonic() - t_base
            if pg is not None:
                # The layout: the blueprint applies through `connect` to the viewer. (How
                # much of the trajectory has arrived by then depends on the machine: a
                # software-rendered viewer on a loaded machine ingests slowly.)
                a, lay, dt = browser.wait_for_layout(pg, 120, log, trajectory=False)
                shot = runs / "viewer.png"
                copy = browser.save_png(a, shot)
                log(f"compose: viewer screenshot {shot} ({copy}) after {dt:.0f} s: {lay}")
        r = c("run", "--rm", "summarize", timeout=300)
        for s in ("base_station", "sensor_node", "netem"):
            status, code = c.state(cids[s])
            assert code == 0, f"{s} exited {code}:\n" + c("logs", s).stdout[-3000:]
        # The viewer stops on SIGTERM (the init forwards it), not on the SIGKILL the engine
        # sends when the grace period (10 s) is out: exit 137 would be that kill.
        t_stop, _ = timed(c, "stop", "rerun", timeout=120)
        viewer_exit = c.state(cids["rerun"])[1]
        t_down, _ = timed(c, "down", timeout=120)
    finally:
        c("down", "-t", "1", check=False)
    log(f"compose: up {t_up:.1f} s, run {t_run:.1f} s (base start to its exit), "
        f"sensor stopped {stops['sensor_node']:.1f} s after the base, netem "
        f"{stops['netem']:.1f} s, viewer stopped in {t_stop:.1f} s (exit {viewer_exit}), "
        f"down {t_down:.1f} s (of which the CLI's own start-up {t_cli:.1f} s)")
    summary = check_run(runs, r.stdout + r.stderr)
    log(f"compose: dry slots {summary['dry_slots']}, lateness {summary['lateness_ms']}")
    # The sensor node and the proxy follow the base station (--stop-when, polled every
    # slot: well under a second even here, polled through the engine), a gross guard.
    assert max(stops.values()) < STOP_GUARD_S, stops
    assert viewer_exit != 137, f"the viewer ignored SIGTERM (killed after {t_stop:.1f} s)"
    if shot is not None:
        assert not lay.problems(trajectory=False), f"{shot}: {lay.problems(False)}"


class _nothing:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


def test_compose_up_completes_the_path(tmp_path, live_note):
    why = engine.why_not()
    if why is None:
        eng = engine.Engine(tmp_path / "dockerd.log")
        try:
            t = eng.start()
        except (RuntimeError, subprocess.SubprocessError) as e:
            why = f"the engine did not start: {e}"
        else:
            try:
                run_on_engine(eng, tmp_path, t, live_note)
            finally:
                eng.stop()
            return
    print(f"compose: netns fallback ({why})")
    reason = namespaces_available()
    if reason:
        live_note(f"skipped: no Docker engine ({why}) and no network namespaces ({reason})")
        pytest.skip(f"no Docker engine ({why}) and no network namespaces ({reason}); "
                    "enable: make live-deps (as root)")
    live_note(f"ran on the network-namespace fallback, not on a Docker engine: {why}")
    run_in_namespaces(tmp_path)
