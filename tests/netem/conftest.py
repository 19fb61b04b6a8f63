"""Helpers to run the netem proxy as a subprocess on loopback, and the seeded model's
fates that its trace must hold datagram by datagram."""

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common.link_params import LinkParams
from netem.link import link_from_params
from netem.shell.flags import STREAMS
from netem.shell.service import MAX_AUTO_ADVANCE_NS

ROOT = Path(__file__).resolve().parents[2]

#: Gross guard on a median of the wall clock's part of a delay (a proxy's added error, a
#: probe's measured delay less the drawn one), in ns: more than ten times what the product
#: reaches beside stress-ng --cpu 2 on this 2-core host, also where it gets no SCHED_FIFO
#: (a user without CAP_SYS_NICE; the timer's wake-ups then wait behind the load), so it
#: fails only on a gross fault: a loop that sleeps, a release that waits for something
#: else. The quality itself is the timing report's (wsn-ugv selftest, section proxy).
GROSS_MEDIAN_NS = 25_000_000
#: The share of releases that must have come from the release spin: the spin is in use at
#: all (without SCHED_FIFO under load most wake-ups come too late to spin; the share itself
#: is the timing report's).
MIN_SPUN_SHARE = 0.01
#: How early a datagram may leave: the learnt timer advance, clipped by the service.
EARLY_NS = MAX_AUTO_ADVANCE_NS


def model_fates(n, *, seed, direction="sc", eta=0.0, phi=0.0, loss=0.0):
    """What the seeded link decides for datagrams 0..n-1 of ``direction``: (dropped, delay
    ns with -1 where dropped). Datagram k uses the k-th uniforms of each stream whatever
    came before it (netem.link.Link), so this is the proxy's decision for its k-th arrival
    however the host scheduled the run, and the same on every run."""
    link = link_from_params(LinkParams(eta=eta, phi=phi, loss=loss), direction, seed,
                            STREAMS.get(direction, 0))
    dropped = np.zeros(n, dtype=bool)
    delay = np.full(n, -1, dtype=np.int64)
    for k in range(n):
        link.receive_datagram(b"", 0)
        rec = link.next_event()
        assert rec.seq == k
        dropped[k] = rec.dropped
        if not rec.dropped:
            delay[k] = rec.delay_ns
    return dropped, delay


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
