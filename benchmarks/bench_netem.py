"""Benchmark the wall-clock netem proxy's own added error on loopback.

For each rate and timer configuration, a proxy subprocess (``python -m netem``) relays a
probe's datagrams (eta=20 ms, phi=10 ms, no loss, so every datagram is measured) and reports
its added error = actual send time - scheduled release (from its --stats JSON).  The probe
also measures the end-to-end error: its one-way delay (kernel receive timestamp - send time)
minus the delay the proxy sampled (from the --trace CSV, joined by sequence number), which
adds the loopback and socket-read latencies the proxy cannot see.

Every run also reports the host probe of the proxy (wsn_io/hostprobe.py): the wake-up
lateness of a timerfd at the proxy's own policy, priority and CPUs, in the same run, its
steal time and stalls, and the ratio added error p99 / host timer p99 (the goal: <= 1.5).

Configurations (same run, same machine):
  asyncio         loop.call_at release timer, no advance (the plain-asyncio baseline)
  timerfd         one absolute timerfd, no advance, no spin, normal priority
  timerfd+auto    timerfd with the learnt timer advance (the default before the spin)
  timerfd+auto+rt the same under SCHED_FIFO 10 and mlockall (needs root)
  spin            the default: SCHED_FIFO 10 and mlockall where permitted, the learnt
                  advance and a 200 us release spin
  spin+cpu1       the same pinned to CPU 1 (the probe sender left on the others)

Beside every run the bench also runs a host probe of its own (``bench_host``: the same
probe, at the policy the configuration asks of the proxy, on all CPUs), so that a proxy of
another version (``--proxy-root DIR --legacy``: the configurations before the release spin,
without the flags it does not know) is measured against the host in the same way.

With two or more rates, the proxy's CPU per relayed datagram (the slope of its CPU time over
the datagrams) and the rate at which it takes one core, per configuration (key
``marginal_cost``).

Usage: .venv/bin/python benchmarks/bench_netem.py [--rates 200,2000,10000] [--duration 5]
       [--json benchmarks/results/netem.json] [--proxy-root DIR --legacy]
"""

import argparse
import csv
import json
import os
import platform
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from netem.shell.probe import open_probe_socket, run_probe  # noqa: E402
from wsn_io.hostprobe import HostProbe, host_ratio  # noqa: E402
from wsn_io.rtclock import summarize_ns  # noqa: E402

_OFF = ["--rt-priority", "off", "--release-spin", "0"]
CONFIGS = {
    "asyncio": ["--timer", "asyncio", "--timer-advance", "0", *_OFF],
    "timerfd": ["--timer", "timerfd", "--timer-advance", "0", *_OFF],
    "timerfd+auto": ["--timer", "timerfd", "--timer-advance", "auto", *_OFF],
    "timerfd+auto+rt": ["--timer", "timerfd", "--timer-advance", "auto", "--rt-priority", "10",
                        "--release-spin", "0"],
    "spin": [],
    "spin+cpu1": ["--cpus", "1"],
}
# The proxy before the release spin and the host probe knew none of the new flags.
LEGACY = {
    "asyncio": ["--timer", "asyncio", "--timer-advance", "0"],
    "timerfd": ["--timer", "timerfd", "--timer-advance", "0"],
    "timerfd+auto": ["--timer", "timerfd", "--timer-advance", "auto"],
    "timerfd+auto+rt": ["--timer", "timerfd", "--timer-advance", "auto", "--rt-priority", "10"],
}


def _fifo_of(args):
    """The SCHED_FIFO priority a configuration asks of the proxy (None: the normal policy)."""
    if "--rt-priority" in args:
        v = args[args.index("--rt-priority") + 1]
        return None if v == "off" else int(v)
    return 10 if not LEGACY_MODE[0] else None


LEGACY_MODE = [False]
PROXY_ROOT = [ROOT]


def start_proxy(args):
    p = subprocess.Popen([sys.executable, "-m", "netem", *args], cwd=PROXY_ROOT[0],
                         stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if select.select([p.stderr], [], [], 1.0)[0]:
            line = p.stderr.readline()
            if line.startswith("netem: ready "):
                return p, json.loads(line[len("netem: ready "):])
            if not line and p.poll() is not None:
                break
    p.kill()
    raise RuntimeError(f"proxy did not start: {p.stderr.read()}")


def one_run(rate, config, duration, eta, phi, seed, tmp):
    sock = open_probe_socket()
    stats_path, trace_path = Path(tmp) / "stats.json", Path(tmp) / "trace.csv"
    args = ["--listen", "127.0.0.1:0", "--forward", "{}:{}".format(*sock.getsockname()),
            "--eta", str(eta), "--phi", str(phi), "--loss", "0", "--seed", str(seed),
            "--stats", str(stats_path), "--trace", str(trace_path), "--quiet",
            *(LEGACY if LEGACY_MODE[0] else CONFIGS)[config]]
    cfg = (LEGACY if LEGACY_MODE[0] else CONFIGS)[config]
    cpus = {1} if "--cpus" in cfg else None
    bench_probe = HostProbe(fifo=_fifo_of(cfg))
    if cpus:
        old_aff = os.sched_getaffinity(0)
        os.sched_setaffinity(0, cpus)
    bench_probe.start()
    if cpus:
        os.sched_setaffinity(0, old_aff)
    p, ready = start_proxy(args)
    host, port = ready["links"]["sc"]["in"].rsplit(":", 1)
    n = int(rate * duration)
    res = run_probe(sock, (host, int(port)), n=n, rate_hz=rate, linger_s=1.0)
    sock.close()
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=60)
    bench_host = bench_probe.stop()
    st = json.loads(stats_path.read_text())
    sampled = np.full(n, -1, dtype=np.int64)
    with open(trace_path, newline="") as f:
        for row in csv.DictReader(f):
            if row["delay_ns"]:
                sampled[int(row["seq"])] = int(row["delay_ns"])
    # Link seq = probe seq only if nothing was lost before the proxy read it.
    drops = sum(st.get("kernel_rx_drops", {}).values())
    ok = res.received & (sampled >= 0)
    e2e = (res.recv_ns[ok] - res.send_ns[ok]) - sampled[ok] if drops == 0 else np.array([])
    mon = st.get("stall_monitor", {})
    return {
        "rate_hz": rate,
        "config": config,
        "timer": st["timer"],
        "n_sent": n,
        "n_received": int(res.received.sum()),
        "kernel_rx_drops": drops,
        "added_error_us": st["added_error_us"],
        "added_error_excl_stalls_us": st.get("added_error_excl_stalls_us"),
        "sends_in_stalls": st.get("sends_in_stalls"),
        "advance_us": st["advance_us"],
        "timer_wake_latency_us": st["timer_wake_latency_us"],
        "end_to_end_error_us": summarize_ns(e2e),
        "stalls": mon.get("stalls"),
        "stall_max_ms": mon.get("stall_max_ms"),
        "stall_kinds": mon.get("by_kind"),
        "rt_priority": st.get("rt_priority"),
        "proxy_runqueue_wait_ms": st.get("runqueue_wait_ms"),
        "host_steal_ms": st.get("host_steal_ms"),
        "proxy_cpu_s": st.get("cpu_s"),
        "release_spin_us": st.get("release_spin_us"),
        "spun": st.get("spun"),
        "spin_skipped": st.get("spin_skipped"),
        "read_lag_us": st.get("read_lag_us"),
        "refused": st.get("refused"),
        "max_rate_hz": st.get("max_rate_hz"),
        "datagrams_per_cpu_s": st.get("datagrams_per_cpu_s"),
        "host": st.get("host"),
        "bench_host": bench_host,
        "added_error_over_bench_host_p99": host_ratio(st["added_error_us"]["p99"], bench_host),
        "added_error_excl_host_stalls_us": st.get("added_error_excl_host_stalls_us"),
        "sends_in_host_stalls": st.get("sends_in_host_stalls"),
        "added_error_over_host_p99": st.get("added_error_over_host_p99"),
        "host_limited": st.get("host_limited"),
        "host_noise_share": st.get("host_noise_share"),
        "proxy_uptime_s": st.get("uptime_s"),
    }


def _p99(s):
    return (s or {}).get("p99") or float("nan")


def fmt(s):
    if not s or not s.get("n"):
        return "        -"
    return f"{s['p50']:7.1f} {s['p99']:8.1f} {s['max']:8.1f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rates", default="200,2000,10000",
                    help="datagrams per second, comma-separated")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds per run (default 5)")
    ap.add_argument("--configs", default=",".join(CONFIGS),
                    help=f"comma-separated subset of {','.join(CONFIGS)}")
    ap.add_argument("--eta", type=float, default=0.02)
    ap.add_argument("--phi", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "netem.json"))
    ap.add_argument("--proxy-root", default=str(ROOT),
                    help="run the proxy of this source tree (e.g. a worktree of an older commit)")
    ap.add_argument("--legacy", action="store_true",
                    help="the configurations of the proxy before the release spin")
    a = ap.parse_args()
    PROXY_ROOT[0] = Path(a.proxy_root)
    LEGACY_MODE[0] = a.legacy
    if a.legacy and a.configs == ",".join(CONFIGS):
        a.configs = ",".join(LEGACY)
    rates = [float(r) for r in a.rates.split(",")]
    configs = a.configs.split(",")
    for c in configs:
        if c not in (LEGACY if a.legacy else CONFIGS):
            ap.error(f"unknown config {c!r}")
    results = []
    print(f"{'rate/s':>7} {'config':>15} | proxy added error us: {'p50':>5} {'p99':>8} "
          f"{'max':>8} | end-to-end us: {'p50':>5} {'p99':>8} {'max':>8} | stalls cpu% runq-ms"
          f" | bench host us: {'p50':>5} {'p99':>8} {'max':>8} steal% | ratio"
          f" | proxy's host p99 ratio")
    with tempfile.TemporaryDirectory() as tmp:
        for rate in rates:
            # Interleave configurations so slow drifts of the host hit all of them alike.
            for config in configs:
                r = one_run(rate, config, a.duration, a.eta, a.phi, a.seed, tmp)
                results.append(r)
                cpu = 100 * r["proxy_cpu_s"] / r["proxy_uptime_s"] if r["proxy_uptime_s"] else 0
                print(f"{rate:7.0f} {config:>15} | {'':22}{fmt(r['added_error_us'])} | "
                      f"{'':15}{fmt(r['end_to_end_error_us'])} | {r['stalls']:6d} {cpu:4.0f} "
                      f"{r['proxy_runqueue_wait_ms'] or 0:7.1f} | {'':15}"
                      f"{fmt(r['bench_host'].get('timer_wake_us'))} "
                      f"{r['bench_host'].get('steal_percent') or 0:5.1f} | "
                      f"{r['added_error_over_bench_host_p99'] or float('nan'):5.2f} | "
                      f"{_p99((r['host'] or {}).get('timer_wake_us')):8.1f} "
                      f"{r['added_error_over_host_p99'] or float('nan'):5.2f}",
                      flush=True)
    cost = marginal_cost(results)
    for config, c in cost.items():
        print(f"{config:>15}: {c['cpu_us_per_datagram']:.1f} us of proxy CPU per relayed datagram"
              f" (the slope over {c['rates']} rates): one core saturates at "
              f"{c['saturation_rate_hz']:.0f} datagrams/s here", flush=True)
    out = {
        "benchmark": "netem proxy added error (actual - scheduled send), loopback",
        "units": "us",
        "model": {"eta": a.eta, "phi": a.phi, "loss": 0.0, "seed": a.seed},
        "duration_s_per_run": a.duration,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version()},
        "time_unix": time.time(),
        "proxy_root": str(PROXY_ROOT[0]),
        "legacy": LEGACY_MODE[0],
        "results": results,
        "marginal_cost": cost,
    }
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {a.json}")
    return 0


def marginal_cost(results: list[dict]) -> dict[str, dict]:
    """Per configuration with two or more rates: the proxy's CPU per relayed datagram, the
    least-squares slope of its CPU time over the datagrams it received (the fixed cost of
    its timers, probe and start-up falls in the intercept), and so the rate that takes one
    core. With a release spin the slope includes the spin, which is bounded to a share of
    the time rather than per datagram: the ``timerfd`` configuration is the one without."""
    out: dict[str, dict] = {}
    for config in dict.fromkeys(r["config"] for r in results):
        rows = [r for r in results if r["config"] == config and r["proxy_cpu_s"] is not None]
        if len({r["rate_hz"] for r in rows}) < 2:
            continue
        n = np.array([r["n_received"] for r in rows], dtype=float)
        cpu = np.array([r["proxy_cpu_s"] for r in rows], dtype=float)
        slope, intercept = np.polyfit(n, cpu, 1)
        out[config] = {
            "cpu_us_per_datagram": 1e6 * slope,
            "fixed_cpu_s": intercept,
            "saturation_rate_hz": 1.0 / slope if slope > 0 else None,
            "rates": len(rows),
        }
    return out


if __name__ == "__main__":
    sys.exit(main())
