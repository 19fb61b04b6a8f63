"""Helpers to run the netem proxy as a subprocess on loopback."""

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


class ProxyProc:
    def __init__(self, args, timeout=30.0):
        self.args = [sys.executable, "-m", "netem", *map(str, args)]
        self.p = subprocess.Popen(
            self.args, cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
        )
        self.stderr_head = []
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or self.p.poll() is not None:
                err = self.p.stderr.read() if self.p.poll() is not None else ""
                self.kill()
                raise RuntimeError(f"proxy did not start: {self.stderr_head} {err}")
            if select.select([self.p.stderr], [], [], left)[0]:
                line = self.p.stderr.readline()
                self.stderr_head.append(line)
                if line.startswith("netem: ready "):
                    self.ready = json.loads(line[len("netem: ready "):])
                    break

    def addr(self, direction="sc", key="in"):
        host, port = self.ready["links"][direction][key].rsplit(":", 1)
        return host, int(port)

    @property
    def control(self):
        host, port = self.ready["control"].rsplit(":", 1)
        return host, int(port)

    def stop(self, sig=signal.SIGTERM, timeout=15.0):
        self.p.send_signal(sig)
        try:
            _, err = self.p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        self.stderr_tail = err
        return self.p.returncode

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.communicate()


@pytest.fixture
def netem_proxy():
    procs = []

    def start(*args):
        pp = ProxyProc(args)
        procs.append(pp)
        return pp

    yield start
    for pp in procs:
        pp.kill()


def run_ctl(*args, timeout=30):
    return subprocess.run(
        [sys.executable, "-m", "netem.shell.ctl", *map(str, args)],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout,
        env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"},
    )
