"""netem.shell.zenoh_relay: the netem models between Zenoh keys, measured from the outside."""

import argparse
import asyncio
import csv
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import scipy.stats

from netem.delay import ShiftedExponentialDelay
from netem.shell import cli, zenoh_relay
from netem.shell.trace import TRACE_HEADER
from tests.ports import mesh_ports
from wsn_io.transport import ZenohSettings, ZenohTransport

from .conftest import EARLY_NS, GROSS_MEDIAN_NS, MIN_SPUN_SHARE, ROOT, model_fates

ETA, PHI, SEED = 0.02, 0.01, 1
LOSS = {"sc": 0.1, "ca": 0.3}
N, RATE_HZ = 400, 200.0
#: Gross guard on the median of what a receiver sees beyond the drawn delay (two Zenoh hops
#: through this test process's sessions, at the normal policy, and the relay's error): more
#: than ten times what it reaches beside stress-ng --cpu 2, with or without SCHED_FIFO for
#: the relay (the selftest's relay section measures it).
GROSS_HOPS_S = 0.05




async def wait_for(cond, timeout=10.0, every=0.005):
    t_end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t_end:
            raise TimeoutError("condition not met")
        await asyncio.sleep(every)


class RelayProc:
    def __init__(self, args, timeout=30.0):
        argv = [sys.executable, "-m", "netem.shell.zenoh_relay", *map(str, args)]
        self.p = subprocess.Popen(argv, cwd=ROOT, stderr=subprocess.PIPE,
                                  stdout=subprocess.DEVNULL, text=True)
        deadline = time.monotonic() + timeout
        head = []
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or self.p.poll() is not None:
                self.kill()
                raise RuntimeError(f"relay did not start: {head} {self.p.stderr.read()}")
            if select.select([self.p.stderr], [], [], left)[0]:
                line = self.p.stderr.readline()
                head.append(line)
                if line.startswith("netem: ready "):
                    self.ready = json.loads(line[len("netem: ready "):])
                    break

    def stop(self, timeout=15.0):
        self.p.send_signal(signal.SIGTERM)
        try:
            _, self.stderr_tail = self.p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        return self.p.returncode

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.communicate()


def _read_trace(path):
    with open(path, newline="") as f:
        header = f.readline().rstrip("\n")
        rows = list(csv.DictReader(f, fieldnames=header.split(",")))
    return header, rows


def _relay_received(control: str) -> dict[str, int]:
    """How many datagrams each direction of the relay has received, from its control port."""
    host, port = control.rsplit(":", 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
        c.settimeout(5)
        c.sendto(b'{"cmd": "stats"}', (host, int(port)))
        links = json.loads(c.recv(65535))["stats"]["links"]
    return {d: link["received"] for d, link in links.items()}


def _exchange(ports, robot, control):
    """Sensor and base (raw=True) in this process: N datagrams each way at RATE_HZ; the
    sessions close once the relay has all 2 N (a session closed sooner drops what its zenoh
    has not sent yet: a fresh-clone run beside the suite's demos lost the last 8 of one
    direction 0.4 s after they were published)."""

    async def main():
        loop = asyncio.get_running_loop()
        zs = ZenohSettings(ports=ports)
        base = ZenohTransport(robot, "base", zs, raw=True)
        sensor = ZenohTransport(robot, "sensor", zs, raw=True)
        got = {"sc": [], "ca": []}
        try:
            base.start(loop, lambda d, t: got["sc"].append((d, t)))
            sensor.start(loop, lambda d, t: got["ca"].append((d, t)))
            # Both raw publishers matched by the relay, and the relay meshed with both ends.
            await wait_for(lambda: sensor.matched() and base.matched()
                           and len(sensor.peers()) == 2 and len(base.peers()) == 2)
            await asyncio.sleep(0.2)  # the relay's own publishers learn the subscribers
            period = int(1e9 / RATE_HZ)
            nxt = time.monotonic_ns()
            for i in range(N):
                nxt += period
                await asyncio.sleep(max(0.0, (nxt - time.monotonic_ns()) / 1e9))
                for tr in (sensor, base):
                    t = time.monotonic_ns()
                    assert tr.send(i.to_bytes(4, "little") + t.to_bytes(8, "little") + b"p" * 60)
            await asyncio.sleep(0.4)  # the tail of the delay distribution
            # Asked rarely: a stats request costs the relay's loop time while it releases.
            n_asked = [0]

            def relay_has_all() -> bool:
                n_asked[0] += 1
                return _relay_received(control) == {"sc": N, "ca": N}

            await wait_for(relay_has_all, 10.0, 0.2)
            if n_asked[0] > 1:  # the last ones came in late: their delays run from then
                await asyncio.sleep(0.4)
        finally:
            sensor.close()
            base.close()
        return got

    got = asyncio.run(main())
    out = {}
    for d, items in got.items():
        seq = np.array([int.from_bytes(x[:4], "little") for x, _ in items])
        sent = np.array([int.from_bytes(x[4:12], "little") for x, _ in items])
        arr = np.array([t for _, t in items])
        out[d] = (seq, (arr - sent) / 1e9)
    return out


def _relay_run(tmp_path, attempt):
    ports = mesh_ports()
    trace, stats = tmp_path / f"trace{attempt}.csv", tmp_path / f"stats{attempt}.json"
    robot = f"relay{attempt}"
    rp = RelayProc([
        "--robot", robot, "--zenoh-listen", f"tcp/127.0.0.1:{ports['relay']}",
        "--eta", ETA, "--phi", PHI, "--sc-loss", LOSS["sc"], "--ca-loss", LOSS["ca"],
        "--seed", SEED, "--trace", trace, "--stats", stats, "--control", "127.0.0.1:0",
    ])
    try:
        ready = rp.ready
        assert ready["transport"] == "zenoh" and ready["robot"] == robot
        assert ready["links"]["sc"]["in"] == f"wsn/ugv/{robot}/raw/measurement"
        assert ready["links"]["sc"]["out"] == f"wsn/ugv/{robot}/measurement"
        assert ready["links"]["ca"]["in"] == f"wsn/ugv/{robot}/raw/control"
        assert ready["links"]["ca"]["out"] == f"wsn/ugv/{robot}/control"
        assert ready["links"]["ca"]["stream"] == 1 and ready["links"]["sc"]["stream"] == 0
        assert ready["zenoh"]["listen"] == [f"tcp/127.0.0.1:{ports['relay']}"]
        res = _exchange(ports, robot, ready["control"])
        # The UDP control endpoint works as with the UDP proxy (netem-ctl).
        host, port = ready["control"].rsplit(":", 1)
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        c.settimeout(5)
        c.sendto(b'{"cmd": "config"}', (host, int(port)))
        reply = json.loads(c.recv(65535))
        c.close()
        assert reply["ok"] and reply["config"]["ca"]["loss"] == LOSS["ca"]
        assert rp.stop() == 0, rp.stderr_tail
    finally:
        rp.kill()
    assert "netem: sc: received" in rp.stderr_tail
    return res, json.loads(stats.read_text()), trace


@pytest.mark.wallclock
def test_relay_delay_loss_trace_stats(tmp_path):
    """400 datagrams each way at 200/s through eta=20 ms, phi=10 ms, p_sc=0.1, p_ca=0.3.

    Each sample's fate is the seeded model's, to the ns; every sample is counted once,
    traced once and, unless the model dropped it, reaches its receiver; the relay exits
    cleanly on SIGTERM. The emulated delay is what the relay holds a sample (t_out_ns -
    t_in_ns of the trace: the drawn delay plus its own error); the two Zenoh hops come on
    top. How close to eq. (2) the host lets the relay come (its added error beside the
    host's timer, the share released from the spin, the KS of the held delays) is the
    timing report's (wsn-ugv selftest: wsn_ugv/app/selftest/relay.py); here the wall clock
    is guarded against gross failure only."""
    dist = scipy.stats.expon(loc=ETA, scale=PHI)
    res, st, trace = _relay_run(tmp_path, 0)
    header, rows = _read_trace(trace)
    assert header == TRACE_HEADER == ("direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate,"
                                      "queue_ns,drop_reason")
    assert st["transport"] == "zenoh" and st["pending_at_exit"] == 0
    assert "error" not in st["host"] and st["host"]["timer_wake_us"]["n"] > 0
    e = st["added_error_us"]
    assert e["n"] == sum(st["links"][d]["delivered"] for d in ("sc", "ca"))
    added_all = []
    for d in ("sc", "ca"):
        seq, delays = res[d]
        want_drop, want_delay = model_fates(N, seed=SEED, direction=d, eta=ETA, phi=PHI,
                                            loss=LOSS[d])
        mine = {int(r["seq"]): r for r in rows if r["direction"] == d}
        # One row per datagram, each datagram once (the link's seq is the arrival order,
        # which TCP keeps equal to the sender's index).
        assert sorted(mine) == list(range(N))
        dropped = [k for k in range(N) if mine[k]["dropped"] == "1"]
        delivered = [k for k in range(N) if mine[k]["dropped"] == "0"]
        # Every loss is the model's k-th decision, every delay its k-th draw, to the ns.
        assert dropped == np.flatnonzero(want_drop).tolist()
        assert [int(mine[k]["delay_ns"]) for k in delivered] == want_delay[~want_drop].tolist()
        assert all(mine[k]["t_out_ns"] for k in delivered)
        lo, hi = scipy.stats.binom.interval(0.99, N, LOSS[d])
        assert lo <= len(dropped) <= hi, (d, len(dropped), lo, hi)
        # The draws are eq. (2)'s (seeded: the same data on every run).
        drawn = want_delay[~want_drop] / 1e9
        assert scipy.stats.kstest(drawn, dist.cdf).pvalue >= 0.01
        # The receiver got exactly the datagrams not dropped, each once.
        assert sorted(seq.tolist()) == delivered
        ls = st["links"][d]
        assert ls["received"] == N and ls["dropped"] == len(dropped)
        assert ls["delivered"] == len(delivered) and ls["pending"] == 0
        assert st["zenoh"]["ports"][d]["received"] == N
        assert st["zenoh"]["ports"][d]["sent"] == len(delivered)
        # Never released before its time less the clipped advance (the relay's own clock).
        t_in = np.array([int(mine[k]["t_in_ns"]) for k in delivered])
        t_out = np.array([int(mine[k]["t_out_ns"]) for k in delivered])
        added = t_out - t_in - want_delay[~want_drop]
        assert added.min() >= -EARLY_NS
        added_all.append(added)
        # What the receiver saw beyond the drawn delay: the hops and the relay's error,
        # against gross failure only (a relay or receiver loop that sleeps).
        extra = delays - np.array([int(mine[int(k)]["delay_ns"]) for k in seq]) / 1e9
        print(f"{d}: receiver delay - drawn delay, ms: p50 {np.median(extra) * 1e3:.3f} "
              f"p99 {np.percentile(extra, 99) * 1e3:.3f}")
        assert np.median(extra) < GROSS_HOPS_S
    # The statistics' added error is the trace's, sample for sample.
    added = np.concatenate(added_all)
    assert np.percentile(added, 50) == pytest.approx(e["p50"] * 1e3, abs=1.0)
    assert max(st["advance_us"].values()) * 1e3 <= EARLY_NS
    print("added error us", e, "host", st["host"]["timer_wake_us"], "spun", st["spun"])
    # Gross guards: centred by the learnt advance; the release spin used at all.
    assert abs(e["p50"]) * 1e3 < GROSS_MEDIAN_NS
    assert st["release_spin_us"] > 0 and st["spun"] >= MIN_SPUN_SHARE * e["n"], (st["spun"], e["n"])


@pytest.mark.wallclock
def test_relay_in_process_api():
    """ZenohRelay start(loop)/stats()/close() in one process, with a fixed 5 ms delay."""
    ports = mesh_ports()
    before = set(threading.enumerate())

    async def main():
        loop = asyncio.get_running_loop()
        d = ShiftedExponentialDelay(0.005, 0.0)
        relay = zenoh_relay.ZenohRelay(
            "inproc", ZenohSettings(ports=ports), {"sc": (d, 0.0), "ca": (d, 0.0)}, 3,
            stall_monitor=False,
        )
        zs = ZenohSettings(ports=ports)
        base = ZenohTransport("inproc", "base", zs, raw=True)
        sensor = ZenohTransport("inproc", "sensor", zs, raw=True)
        got = {"sc": [], "ca": []}
        try:
            relay.start(loop)
            base.start(loop, lambda x, t: got["sc"].append((x, t)))
            sensor.start(loop, lambda x, t: got["ca"].append((x, t)))
            await wait_for(lambda: sensor.matched() and base.matched()
                           and len(sensor.peers()) == 2)
            await asyncio.sleep(0.2)
            t_sent = []
            for i in range(20):
                t_sent.append(time.monotonic_ns())
                sensor.send(b"m%d" % i)
                base.send(b"c%d" % i)
                await asyncio.sleep(0.002)
            await wait_for(lambda: len(got["sc"]) == 20 and len(got["ca"]) == 20)
            assert [x for x, _ in got["sc"]] == [b"m%d" % i for i in range(20)]
            # Each held the 5 ms of eq. (2), less the relay's learnt advance (it sends early by
            # its own send cost: a fresh-clone run saw 4.97 ms with nothing wrong).
            st = relay.stats()
            lead_ns = 1e3 * max(st["advance_us"].values())
            for (_, t), s in zip(got["sc"], t_sent, strict=True):
                assert t - s >= 5_000_000 - lead_ns
            assert st["links"]["sc"]["delivered"] == 20 and st["links"]["ca"]["delivered"] == 20
        finally:
            sensor.close()
            base.close()
            relay.close()
            relay.close()

    asyncio.run(main())
    assert [(t.name, t.daemon) for t in threading.enumerate() if t not in before] == []


def test_relay_cli_errors(capsys):
    with pytest.raises(SystemExit) as e:
        zenoh_relay.main(["--robot", "a/b"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        zenoh_relay.main(["--sc-loss", "1.5"])
    assert e.value.code == 2
    # Mounted beside the UDP proxy's flags (wsn-ugv netem --transport zenoh): no clashes, and
    # the UDP-only flags are refused.
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    args = p.parse_args(["--listen", ":9000", "--robot", "r1"])
    with pytest.raises(SystemExit) as e:
        zenoh_relay.run(args)
    assert e.value.code == 2
    assert "--listen" in capsys.readouterr().err
    args = p.parse_args(["--robot", "r1", "--sc-eta", "0.01", "--zenoh-listen",
                         "tcp/127.0.0.1:1"])
    assert args.sc_eta == 0.01 and args.zenoh_listen == ["tcp/127.0.0.1:1"]
    with pytest.raises(SystemExit) as e:
        zenoh_relay.main(["--zenoh-mode", "client", "--zenoh-listen", "tcp/127.0.0.1:1"])
    assert e.value.code == 2


@pytest.mark.wallclock
def test_relay_endpoint_in_use_fails_cleanly(capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    before = (os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0))
    try:
        rc = zenoh_relay.main(["--zenoh-listen", f"tcp/127.0.0.1:{s.getsockname()[1]}",
                               "--duration", "0.1", "--quiet", "--cpus", "0"])
    finally:
        s.close()
    assert rc == 1
    assert "netem: error:" in capsys.readouterr().err
    # Run in-process, the relay leaves the caller's policy and CPUs as they were (it sets
    # SCHED_FIFO and its CPUs before the session opens, so its threads inherit them).
    assert (os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)) == before
