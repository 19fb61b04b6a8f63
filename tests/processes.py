"""Real processes of the product in a test: their ready lines, a clean environment, teardown."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

from wsn_io.keyfiles import KEY_ENV


def env_without_key() -> dict[str, str]:
    """This environment without the pre-shared key variable (the tests pass --key-file)."""
    return {k: v for k, v in os.environ.items() if k != KEY_ENV}


def ready(proc: subprocess.Popen, name: str, log: list[str]) -> dict:
    """The JSON of ``proc``'s ``<name>: ready {...}`` line; its stderr keeps going to ``log``."""
    assert proc.stderr is not None
    for line in proc.stderr:
        log.append(line)
        if line.startswith(f"{name}: ready "):
            threading.Thread(target=lambda: log.extend(proc.stderr), daemon=True).start()
            return json.loads(line.split(" ready ", 1)[1])
    raise AssertionError(f"{name} never got ready:\n{''.join(log)}")


def kill_all(procs: list[subprocess.Popen]) -> None:
    """Kill (and reap) whichever of ``procs`` is still running."""
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(10)


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def node_argv(module: str, listen: int, peer: int, out: object, key: object,
              *extra: str) -> list[str]:
    """``python -m <module>`` (``base_station`` or ``sensor_node``) on loopback UDP, with its
    key file and --out, the live view off, and ``extra`` flags."""
    return [sys.executable, "-m", module, "--listen", f"127.0.0.1:{listen}",
            "--peer", f"127.0.0.1:{peer}", "--out", str(out), "--key-file", str(key),
            "--rerun", "off", *extra]


def spawn(argv: list[str]) -> subprocess.Popen:
    """Start ``argv`` from the project root, stderr piped (for :func:`ready`), no key variable."""
    return subprocess.Popen(argv, stderr=subprocess.PIPE, text=True, env=env_without_key(),
                            cwd=ROOT)
