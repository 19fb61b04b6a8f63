"""docker-compose.yml, run as far as a machine without a Docker engine allows.

The test reads docker-compose.yml, interpolates it as docker compose would
(``${VAR}``, ``${VAR:-default}``, ``$$``), and runs each service's command, with
its environment, as a separate host: one Linux network namespace per service,
veth pairs on a bridge (itself in a namespace of its own, so the host's network is
never touched), and a hosts file per namespace (``ip netns exec`` bind-mounts
``/etc/netns/<ns>/hosts`` over ``/etc/hosts``, see ip-netns(8)) so that service
names resolve. The image's ``/runs`` volume becomes a temporary folder. The robot
must complete the path. Where namespaces cannot be created the test is skipped.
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

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[3]
COMPOSE = ROOT / "docker-compose.yml"
SUBNET = "10.231.77"  # addresses exist only inside the namespaces this test creates

pytestmark = pytest.mark.wallclock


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


def test_compose_services_complete_the_path_in_namespaces(tmp_path):
    reason = namespaces_available()
    if reason:
        pytest.skip(reason)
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
            senv["HOME"] = str(tmp_path / f"home-{name}")  # the viewer's own config dir
            logs[name] = open(tmp_path / f"{name}.log", "w")
            procs[name] = subprocess.Popen(
                ["ip", "netns", "exec", nets.ns[name], *argv], stdout=logs[name],
                stderr=subprocess.STDOUT, env=senv, cwd=runs)
            time.sleep(0.5)
        # The base station stops by itself after the path end (plus run.t_after_done).
        procs["base_station"].wait(timeout=90)
        procs["sensor_node"].send_signal(signal.SIGTERM)
        procs["sensor_node"].wait(timeout=20)
        procs["netem"].send_signal(signal.SIGTERM)
        procs["netem"].wait(timeout=20)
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
    summary = json.loads((runs / "summary.json").read_text())
    assert summary["completed"] is True, r.stdout + r.stderr
    assert summary["packets"]["sc"]["sent"] > 50
    # The services really talked across the bridge, not over loopback.
    sensor = json.loads((runs / "sensor_summary.json").read_text())
    assert sensor["listen"].startswith("0.0.0.0")
    assert sensor["control_received"] > 20
    assert sensor["auth"]["enabled"] and not summary["auth"]["key_mismatch"]
    assert sensor["rejected"] == {}
    # Both streamed to the Rerun web viewer service without an error.
    base = json.loads((runs / "base_summary.json").read_text())
    for st in (sensor["rerun"], base["rerun"]):
        assert st["logged"] > 0 and st["errors"] == 0, st
