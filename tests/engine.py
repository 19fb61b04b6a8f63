"""A private Docker engine for the compose test, with no way off the machine.

``dockerd`` runs in a network namespace of its own (:data:`NETNS`) that has only a loopback
interface: the engine's bridges, and so the containers' default gateways, are in that
namespace, which has no route anywhere else. Nothing the containers send can leave the
machine, whatever the compose file's networks say. (The engine runs with
``--iptables=false --bridge=none``; it never touches the host's network.)

The images are made here, without a registry:

* the base: Debian bookworm (Python 3.11) by ``debootstrap --variant=minbase`` from the
  Debian mirror apt is configured with, ``docker import``-ed as
  ``local/debian:bookworm-py311-<key>`` and kept in the engine's data root (:data:`CACHE`),
  the key being a hash of what built it;
* the project's: the real ``Dockerfile`` with ``--build-arg BASE=<that image>`` and
  ``--network none``, installing wheels built on the host with ``pip wheel`` (the
  third-party ones kept in :data:`CACHE`, keyed by the versions of this venv), tagged
  ``wsn-ugv:build-<key>`` with a key of everything that goes into it (the Dockerfile, the
  base, the wheels, the project's files): a run whose inputs are those of an earlier one
  reuses its image and builds nothing.

The debootstrapped tree is also kept as a tarball in :data:`CACHE` under its key, so an
engine data root that was wiped imports it again instead of bootstrapping.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CACHE = Path(os.environ.get("WSN_UGV_ENGINE_CACHE", "/var/cache/wsn-ugv"))
NETNS = "wsnugv-engine"
EXEC_ROOT = Path("/run/wsn-ugv-docker")
SOCK = EXEC_ROOT / "docker.sock"
SUITE = "bookworm"  # Python 3.11, the version of python:3.11-slim
INCLUDE = "python3,python3-venv"
IMAGE = "wsn-ugv:latest"  # what docker-compose.yml runs


def sh(*args: str, check: bool = True, timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, check=check, timeout=timeout, **kw)


def debian_mirror() -> str | None:
    """The Debian mirror apt uses for bookworm (sources.list or deb822 .sources)."""
    files = [Path("/etc/apt/sources.list"), *sorted(Path("/etc/apt/sources.list.d").glob("*"))]
    for f in files:
        if not f.is_file() or not f.name.endswith((".list", ".sources")):
            continue
        text = f.read_text(errors="replace")
        if f.name.endswith(".sources"):
            for stanza in re.split(r"\n\s*\n", text):
                fields = dict(
                    (k.strip().lower(), v.strip())
                    for k, _, v in (ln.partition(":") for ln in stanza.splitlines())
                    if not k.lstrip().startswith("#") and v
                )
                if SUITE in fields.get("suites", "").split() and "deb" in fields.get("types", ""):
                    return fields.get("uris", "").split()[0]
        else:
            for ln in text.splitlines():
                p = ln.split()
                if len(p) >= 3 and p[0] == "deb" and SUITE in p[2:3]:
                    return p[1] if not p[1].startswith("[") else p[2]
    return None


def why_not() -> str | None:
    """Why no engine can start here (None: one may)."""
    if os.geteuid() != 0:
        return "a Docker engine needs root"
    for tool in ("dockerd", "docker", "debootstrap", "ip", "nsenter"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (.ci/install-live-deps installs it)"
    if compose_cli() is None:
        return "neither 'docker compose' (v2) nor 'docker-compose' (v1) is installed"
    if debian_mirror() is None:
        return "no Debian bookworm mirror in /etc/apt/sources.list(.d) for debootstrap"
    return None


def compose_cli(env: dict[str, str] | None = None) -> tuple[list[str], str] | None:
    """The compose command and its version: ``docker compose`` (v2) if it is there, else
    ``docker-compose`` (v1); ``WSN_UGV_COMPOSE`` may name either."""
    want = os.environ.get("WSN_UGV_COMPOSE")
    cands = [["docker", "compose"], ["docker-compose"]]
    if want:
        cands = [want.split()]
    for c in cands:
        if shutil.which(c[0]) is None:
            continue
        r = subprocess.run([*c, "version"], capture_output=True, text=True, env=env)
        if r.returncode == 0:
            first = (r.stdout.strip().splitlines() or [""])[0]
            return c, first
    return None


class Engine:
    """dockerd in :data:`NETNS`, its data root in :data:`CACHE` (images stay between runs)."""

    def __init__(self, log: Path) -> None:
        self.log_path = log
        self.proc: subprocess.Popen | None = None
        self.env = dict(os.environ, DOCKER_HOST=f"unix://{SOCK}", DOCKER_BUILDKIT="0")
        self.env.pop("DOCKER_CONTEXT", None)
        self._lock = None
        self.netns_made = False

    @property
    def nsenter(self) -> list[str]:
        """The prefix that runs a host command in the engine's network namespace."""
        return ["nsenter", f"--net=/run/netns/{NETNS}"]

    def docker(self, *args: str, check: bool = True, timeout: float = 600, **kw):
        return sh("docker", *args, check=check, timeout=timeout, env=self.env, **kw)

    def answers(self) -> bool:
        r = subprocess.run(
            ["docker", "version", "--format", "{{.Server.Version}}"],
            capture_output=True, text=True, env=self.env, timeout=30,
        )
        return r.returncode == 0

    def start(self, timeout: float = 90.0) -> float:
        """Start the engine (one at a time on this machine); the seconds until it answers."""
        CACHE.mkdir(parents=True, exist_ok=True)
        self._lock = open(CACHE / "engine.lock", "w")
        deadline = time.monotonic() + 600
        while True:  # another test run holds the engine: wait for it
            try:
                fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise RuntimeError("another run has held the engine for 10 min") from None
                time.sleep(2)
        if not Path(f"/run/netns/{NETNS}").exists():
            sh("ip", "netns", "add", NETNS)
            self.netns_made = True
        sh(*self.nsenter, "ip", "link", "set", "lo", "up")
        routes = sh(*self.nsenter, "ip", "-4", "route", "show", "default").stdout.strip()
        if routes:
            raise RuntimeError(f"{NETNS} has a default route: {routes}")
        EXEC_ROOT.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        if self.answers():  # one left by an earlier run that was killed: use it
            return 0.0
        log = open(self.log_path, "w")
        # nsenter --net switches the network namespace only (`ip netns exec` would also
        # remount /sys, hiding the cgroup mounts dockerd needs).
        self.proc = subprocess.Popen(
            [*self.nsenter, "dockerd", "--iptables=false", "--ip-forward=false",
             "--ip-masq=false", "--bridge=none", f"--data-root={CACHE / 'docker'}",
             f"--exec-root={EXEC_ROOT}", f"--pidfile={EXEC_ROOT / 'dockerd.pid'}",
             f"--host=unix://{SOCK}"],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        )
        while not self.answers():
            if self.proc.poll() is not None or time.monotonic() - t0 > timeout:
                tail = self.log_path.read_text()[-1500:]
                self.stop()
                raise RuntimeError(f"dockerd did not start:\n{tail}")
            time.sleep(0.5)
        return time.monotonic() - t0

    def stop(self) -> None:
        """Stop the engine we started (its containers first) and free the lock."""
        if self.proc is not None and self.proc.poll() is None:
            ids = self.docker("ps", "-aq", check=False).stdout.split()
            if ids:
                self.docker("rm", "-f", *ids, check=False)
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        if self.netns_made:
            sh("ip", "netns", "del", NETNS, check=False)
            self.netns_made = False
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def links(self) -> list[str]:
        """The interfaces of the engine's namespace (lo, its bridges and their veths)."""
        out = sh(*self.nsenter, "ip", "-o", "link", "show").stdout
        return [ln.split(":")[1].strip().split("@")[0] for ln in out.splitlines()]

    def routes(self) -> str:
        return sh(*self.nsenter, "ip", "-4", "route", "show").stdout


def _key(*parts: str) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:12]


def base_image(engine: Engine, log=print) -> str:
    """The Debian bookworm + Python 3.11 base image, made with debootstrap once."""
    mirror = debian_mirror() or ""
    tag = f"local/debian:{SUITE}-py311-{_key(SUITE, 'minbase', INCLUDE, mirror)}"
    if engine.docker("image", "inspect", tag, check=False).returncode == 0:
        return tag
    key = tag.rsplit("-", 1)[1]
    tarball = CACHE / f"rootfs-{key}.tar"
    t0 = time.monotonic()
    if not tarball.exists():
        rootfs = CACHE / f"rootfs-{key}"
        shutil.rmtree(rootfs, ignore_errors=True)
        sh("debootstrap", "--variant=minbase", f"--include={INCLUDE}", SUITE, str(rootfs),
           mirror, timeout=1800)
        partial = tarball.with_name(tarball.name + ".tmp")
        sh("tar", "-C", str(rootfs), "-cf", str(partial), ".", timeout=600)
        partial.rename(tarball)
        shutil.rmtree(rootfs, ignore_errors=True)
        log(f"compose: debootstrap from {mirror} in {time.monotonic() - t0:.0f} s")
    with tarball.open("rb") as f:
        subprocess.run(["docker", "import", "-", tag], stdin=f, env=engine.env, check=True,
                       capture_output=True)
    log(f"compose: imported {tag} in {time.monotonic() - t0:.0f} s")
    return tag


def wheelhouse(log=print) -> Path:
    """Wheels of the project's third-party dependencies at this venv's versions (cached)."""
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    freeze = sh(sys.executable, "-m", "pip", "freeze", "--exclude-editable").stdout
    pins = "\n".join(ln for ln in freeze.splitlines() if "==" in ln)
    out = CACHE / f"wheelhouse-{_key(*deps, pins)}"
    if (out / ".complete").exists():
        return out
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / "constraints.txt").write_text(pins + "\n")
    t0 = time.monotonic()
    sh(sys.executable, "-m", "pip", "wheel", "-q", "-w", str(tmp), "-c",
       str(tmp / "constraints.txt"), *deps, timeout=1800)
    (tmp / ".complete").touch()
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    log(f"compose: {len(list(out.glob('*.whl')))} wheels in {time.monotonic() - t0:.0f} s")
    return out


# What the Dockerfile copies from the project (its COPY lines), and what it builds on.
IMAGE_INPUTS = ("Dockerfile", ".dockerignore", "pyproject.toml", "README.md", "common",
                "sensor_node", "base_station", "netem", "wsn_io", "wsn_ugv")


def image_key(base: str, wheels: list[Path]) -> str:
    """A key of everything the project's image is built from: the base image, the
    third-party wheels (by name: a wheel's name pins its version and build), and the bytes
    of the files the Dockerfile copies (caches and bytecode left out)."""
    h = hashlib.sha256()
    h.update(base.encode() + b"\0")
    for w in sorted(p.name for p in wheels):
        h.update(w.encode() + b"\0")
    for name in IMAGE_INPUTS:
        top = ROOT / name
        files = [top] if top.is_file() else sorted(
            f for f in top.rglob("*") if f.is_file() and "__pycache__" not in f.parts
            and not f.name.endswith((".pyc", ".rrd")) and ".egg-info" not in str(f))
        for f in files:
            h.update(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def build_image(engine: Engine, base: str, ctx: Path, log=print) -> float:
    """The project's image from the real Dockerfile on ``base``, offline, tagged
    :data:`IMAGE`: the one an earlier run built from the same inputs (:func:`image_key`) if
    the engine has it, else built now; the seconds it took."""
    t0 = time.monotonic()
    wheels = sorted(wheelhouse(log).glob("*.whl"))
    keyed = f"wsn-ugv:build-{image_key(base, wheels)}"
    if engine.docker("image", "inspect", keyed, check=False).returncode == 0:
        engine.docker("tag", keyed, IMAGE)
        log(f"compose: reused {keyed} (same Dockerfile, base, wheels and sources)")
        return time.monotonic() - t0
    ignore = shutil.ignore_patterns(".git", ".venv", "runs", "__pycache__", "*.rrd", "build",
                                    "*.egg-info", "wheelhouse", ".pytest_cache", ".ruff_cache")
    shutil.copytree(ROOT, ctx, ignore=ignore)
    wh = ctx / "wheelhouse"
    (wh / "project").mkdir(parents=True)
    for w in wheels:
        os.link(w, wh / w.name) if w.stat().st_dev == wh.stat().st_dev else shutil.copy(w, wh)
    t1 = time.monotonic()
    # This venv's setuptools (the Makefile's editable install uses it too): an isolated
    # build would first install a build environment (a minute on a loaded machine).
    sh(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
       str(wh / "project"), str(ctx), timeout=900)
    shutil.rmtree(ctx / "build", ignore_errors=True)
    log(f"compose: project wheel in {time.monotonic() - t1:.0f} s")
    r = engine.docker("build", "--network", "none", "--build-arg", f"BASE={base}", "-t",
                      IMAGE, "-t", keyed, str(ctx), check=False, timeout=1800)
    (ctx.parent / "docker-build.log").write_text(r.stdout + r.stderr)
    if r.returncode != 0:
        raise RuntimeError(f"docker build failed:\n{(r.stdout + r.stderr)[-3000:]}")
    log(f"compose: docker build of {keyed}: {r.stdout.count('Using cache')} steps from the "
        "cache")
    # The images of earlier sources: only their top layers are their own (the wheels' layer
    # is shared), but they would pile up run after run.
    tags = engine.docker("images", "wsn-ugv", "--format", "{{.Tag}}", check=False).stdout
    old = [f"wsn-ugv:{x}" for x in tags.split() if x.startswith("build-")
           and f"wsn-ugv:{x}" != keyed]
    if old:
        engine.docker("rmi", *old, check=False)
    return time.monotonic() - t0
