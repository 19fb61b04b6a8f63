"""wsn_io.hostprobe: the host's timer measured beside a process, in the same run."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from wsn_io.hostprobe import (
    HostProbe,
    _percentile_us,
    apply_realtime,
    host_limited,
    host_ratio,
)

# The project root (tests/wsn_io/ is two levels down), so that the children run this
# checkout even where another one is installed.
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# Gross guard on an actuator's median lateness and wake-up (ms), over 10x beyond the few ms
# the sensor node reaches under stress-ng --cpu 2 without SCHED_FIFO.
GROSS_P50_MS = 50.0


@pytest.mark.wallclock
def test_probe_measures_the_timer_and_sees_a_stall_of_its_process():
    """A SIGSTOP of the probe is what a host stall looks like to it: one late wake-up, its
    window recorded in CLOCK_MONOTONIC, the rest of the run unaffected."""
    probe = HostProbe(period_s=0.002, stall_threshold_ms=5.0)
    probe.start()
    try:
        time.sleep(0.4)
        # One child per CPU, each pinned to its own.
        cpus = sorted(os.sched_getaffinity(0))[:4]
        assert [os.sched_getaffinity(p) for p in probe.pids] == [{c} for c in cpus]
        pid = probe.pids[0]
        os.kill(pid, signal.SIGSTOP)
        # The stop is pending: the child records no wake-up after (but for one it was in
        # the midst of, on its CPU, until the signal's interrupt: microseconds).
        t0 = time.monotonic_ns()
        time.sleep(0.06)
        t1 = time.monotonic_ns()  # nor before the SIGCONT
        os.kill(pid, signal.SIGCONT)
        time.sleep(0.4)
    finally:
        h = probe.stop()
    print(json.dumps(h)[:600])
    tw = h["timer_wake_us"]
    # One wake-up per 2 ms period on each CPU at most (a late child skips the periods it
    # missed): the upper bound holds on any host. How many the host let through is the
    # host's (a fresh-clone run had its children held off 961 ms beside the test's 60 ms
    # stop): the share of periods woken is a figure of the timing report (the actuation
    # section's host); here only a gross guard, a tenth of the periods not held, which a
    # probe that lost a CPU's child or stopped after its first wake-ups fails.
    ncpu = min(len(os.sched_getaffinity(0)), 4)
    period_s = h["probe"]["period_us"] / 1e6
    full = ncpu * h["probe"]["uptime_s"] / period_s
    held = h["stalls"]["total_ms"] / 1e3 / period_s
    print(f"wake-ups {tw['n']}, at most {full:.0f} (held off {h['stalls']['total_ms']:.0f} ms)")
    assert 0.1 * (full - held) <= tw["n"] <= full + ncpu
    per_cpu_n = [c["n"] for c in h["probe"]["per_cpu"].values()]
    assert all(n >= 0.1 * (full - held) / ncpu for n in per_cpu_n), per_cpu_n
    assert 300 * ncpu <= full + ncpu  # the run lasted as long as it should
    assert sorted(h["probe"]["per_cpu"]) == [str(c) for c in sorted(os.sched_getaffinity(0))[:4]]
    assert 0 <= tw["p50"] <= tw["p99"] <= tw["max"]
    assert tw["max"] >= 50_000  # the 60 ms stop
    st = h["stalls"]
    assert st["count"] >= 1 and st["max_ms"] >= 50
    # The window (the child's wake-ups either side) covers the stop, whatever the host
    # did to this process between its clock reads and its signals.
    assert any(a <= t0 + 1_000_000 and b >= t1 for a, b in st["windows_ns"])
    assert probe.stall_windows() == [tuple(w) for w in st["windows_ns"]]
    # The share of the run in stalls: the 60 ms stop's at least, whatever else the host did.
    assert 0 < st["share"] <= 1
    # One child stopped: its CPU has the stall, the others none of that size.
    assert h["probe"]["per_cpu"][str(sorted(os.sched_getaffinity(0))[0])]["stalls"] >= 1
    assert h["steal_percent"] is not None and 0 <= h["steal_percent"] <= 100
    # Its own cost: a few % of a core at 500 wake-ups/s (a figure of the report); a gross
    # guard that it sleeps between its wake-ups (a spinning child costs 100 %).
    assert h["probe"]["cpu_percent"] < 50
    assert h["probe"]["cpus"] == sorted(os.sched_getaffinity(0))
    assert not probe.running


@pytest.mark.wallclock
def test_probe_runs_on_the_callers_cpus_and_one_fifo_level_above():
    """Same CPUs as the caller; under SCHED_FIFO N the probe runs at N+1 (at N it would wait
    behind the caller's own work and report it as the host's)."""
    code = r"""
import json, os, sys, time
from wsn_io.hostprobe import HostProbe, apply_realtime
cpus = {sorted(os.sched_getaffinity(0))[-1]}
got = apply_realtime("t", 5 if os.geteuid() == 0 else None, cpus, lock=False)
p = HostProbe()
p.start()
time.sleep(0.2)
child = p.pids[0]
out = {"got": got, "cpus": sorted(os.sched_getaffinity(child)),
       "policy": os.sched_getscheduler(child), "prio": os.sched_getparam(child).sched_priority}
h = p.stop()
out["probe"] = h["probe"]
print(json.dumps(out))
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    last = sorted(os.sched_getaffinity(0))[-1]
    assert out["got"]["cpus"] == [last] and out["cpus"] == [last]
    assert out["probe"]["cpus"] == [last] and list(out["probe"]["per_cpu"]) == [str(last)]
    if os.geteuid() == 0:
        assert out["got"]["rt_priority"] == 5
        assert out["policy"] == os.SCHED_FIFO and out["prio"] == 6
        assert out["probe"]["policy"] == "fifo" and out["probe"]["priority"] == 6
        assert out["probe"]["caller_priority"] == 5
    else:
        assert out["policy"] == os.SCHED_OTHER


def test_apply_realtime_says_so_when_not_permitted(capsys, monkeypatch):
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    got = apply_realtime("netem", 10, None, lock=False)
    assert got["rt_priority"] is None
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "netem: note: no SCHED_FIFO 10" in err


def test_percentiles_of_the_histogram_match_numpy():
    rng = np.random.default_rng(3)
    ns = np.concatenate([rng.integers(0, 3_000_000, 2000), [25_000_000, 40_000_000]])
    us = ns // 1000
    hist, big = {}, []
    for v, u in zip(ns, us, strict=True):
        if u < 20_000:
            hist[str(u)] = hist.get(str(u), 0) + 1
        else:
            big.append(int(v))
    for q in (0.5, 0.99):
        want = np.quantile(us, q, method="lower")
        assert _percentile_us(hist, big, ns.size, q) == pytest.approx(want + 0.5, abs=1.0)
    assert _percentile_us(hist, big, ns.size, 1.0) == 40_000.0
    assert _percentile_us({}, [], 0, 0.5) is None


def test_ratio_and_host_limited():
    host = {"timer_wake_us": {"p99": 200.0}}
    assert host_ratio(300.0, host) == pytest.approx(1.5)
    assert host_ratio(None, host) is None and host_ratio(1.0, {"error": "x"}) is None
    # 200 us against a 30 ms mean delay: 0.67 %, not limited; against 2 ms: 10 %, limited.
    assert host_limited(host, 0.030) == {"host_limited": False,
                                         "host_noise_share": pytest.approx(200e-6 / 0.030),
                                         "host_noise_limit": 0.05}
    assert host_limited(host, 0.002)["host_limited"] is True
    assert host_limited({}, 0.03)["host_limited"] is None


@pytest.mark.wallclock
@pytest.mark.parametrize("proc", ["sensor_node", "base_station"])
def test_the_processes_report_their_host_beside_their_own_timing(tmp_path, proc):
    """The sensor node alone for 3 s (its peer absent: UDP does not care) and the base
    station alone: each summary has the host probe of the same run, on the process's CPUs
    and one SCHED_FIFO level above it where permitted, and the actuator's lateness split
    into the timer's wake-up and the slot's work. How the lateness compares with the host
    (p99 against the probe's p99 and p99.9) is the timing report's actuation section; here
    only gross guards on the typical slot.

    Why FIFO 20 when root: the sensor's lateness must be its own and the host's, not that
    of another wall-clock process of the suite at the default FIFO 10."""
    out = tmp_path / "run"
    rt = ["--rt-priority", "20"] if proc == "sensor_node" and os.geteuid() == 0 else []
    r = subprocess.run(
        [sys.executable, "-m", proc, "--insecure", "--duration", "3", "--out", str(out),
         "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:9", *rt],
        cwd=ROOT, capture_output=True, text=True, timeout=90,
    )
    assert r.returncode == 0, r.stderr
    name = "sensor" if proc == "sensor_node" else "base"
    s = json.loads((out / f"{name}_summary.json").read_text())
    host = s["host"]
    assert "error" not in host, host
    # 3 s on every CPU at 500 wake-ups/s: a tenth of that at least (a gross guard).
    assert host["timer_wake_us"]["n"] >= 300
    assert sorted(host["probe"]["per_cpu"]) == [str(c) for c in sorted(os.sched_getaffinity(0))]
    rt = s["realtime"]["rt_priority"]
    if proc == "sensor_node" and os.geteuid() == 0:
        # SCHED_FIFO and mlockall where permitted; the probe one level up.
        assert rt == 20 and s["realtime"]["mlockall"] is True
        assert host["probe"]["policy"] == "fifo" and host["probe"]["priority"] == 21
    if proc == "base_station":
        assert rt is None and host["probe"]["policy"] == "other"
        return
    lat_p99_us = s["lateness_ms"]["p99"] * 1e3
    hp99 = host["timer_wake_us"]["p99"]
    hp999 = host["timer_wake_us"]["p99_9"]
    wake = s["wake_lateness_ms"]
    print(f"lateness p50 {s['lateness_ms']['p50'] * 1e3:.1f} us p99 {lat_p99_us:.1f} us, "
          f"wake-up p50 {wake['p50'] * 1e3:.1f} us p99 {wake['p99'] * 1e3:.1f} us; host p99 "
          f"{hp99:.1f} us, p99.9 {hp999:.1f} us, steal {host['steal_percent']}")
    assert hp99 <= hp999 <= host["timer_wake_us"]["max"]
    assert s["lateness_over_host_p99"] == pytest.approx(lat_p99_us / hp99)
    # The wake-up is part of the lateness (the slot's work follows it), slot by slot.
    assert wake["n"] == s["lateness_ms"]["n"] == s["slots"] > 0
    assert 0 <= wake["p50"] <= s["lateness_ms"]["max"]
    # Gross guards on the typical slot (a few ms at most under stress-ng --cpu 2 without
    # SCHED_FIFO): a shell that sleeps 100 ms past its deadlines fails them.
    assert wake["p50"] <= GROSS_P50_MS and s["lateness_ms"]["p50"] <= GROSS_P50_MS, s
    assert "host timer p99" in r.stderr


def test_the_rt_priority_default_comes_from_the_environment(monkeypatch, capsys):
    """WSN_UGV_RT_PRIORITY replaces a process's default (a demo's children inherit it);
    a flag still wins, and a bad value is the flag's own error."""
    import argparse

    from wsn_io.lifecycle import RT_PRIORITY_ENV, add_realtime_arguments

    def parse(*argv):
        p = argparse.ArgumentParser(prog="x")
        add_realtime_arguments(p, 10)
        return p.parse_args(list(argv)).rt_priority

    assert parse() == 10
    monkeypatch.setenv(RT_PRIORITY_ENV, "off")
    assert parse() is None and parse("--rt-priority", "20") == 20
    monkeypatch.setenv(RT_PRIORITY_ENV, "30")
    assert parse() == 30
    monkeypatch.setenv(RT_PRIORITY_ENV, "100")
    with pytest.raises(SystemExit):
        parse()
    assert "WSN_UGV_RT_PRIORITY: '100': SCHED_FIFO priorities are 1..99" in capsys.readouterr().err
