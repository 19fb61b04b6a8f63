"""Real-time timing of the emulator: actuation lateness over whole demo runs.

Runs `wsn-ugv demo` (scenario e) with the live view off (the baseline) and with Rerun
saving (the default), over UDP and over Zenoh, and reports per run the actuation
lateness p50/p99/max and the proxy's (or relay's) added error beside the host probe of
each (wsn_io/hostprobe.py: the wake-up lateness of a timer at the process's own
policy and CPUs, in the same run) and their ratios, the host stalls over 5 ms (reported
separately: the VM's host sometimes stalls a process for 5-110 ms), steal, host_limited,
and the RTT. Prints, and writes JSON
(default benchmarks/results/demo.json). Each run takes about 25 s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from wsn_io.files import write_json_atomic

CASES = [("udp", "off"), ("udp", "save"), ("zenoh", "off"), ("zenoh", "save")]


def run_case(transport: str, rerun: str, seed: int, port_base: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        argv = [sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--scenario", "e", "--seed",
                str(seed), "--out", str(out), "--port-base", str(port_base), "--transport",
                transport, "--rerun", rerun]
        p = subprocess.run(argv, capture_output=True, text=True, timeout=200)
        s = json.loads((out / "summary.json").read_text())
    return {"transport": transport, "rerun": rerun, "rc": p.returncode,
            "completed": s.get("completed"), "lateness_ms": s.get("lateness_ms"),
            "stalls": s.get("stalls"), "rtt_ms": s.get("rtt_ms"),
            "netem_added_error_us": s.get("netem_added_error_us"), "host": s.get("host"),
            "lateness_over_host_p99": s.get("lateness_over_host_p99"),
            "netem_added_error_over_host_p99": s.get("netem_added_error_over_host_p99"),
            "host_limited": s.get("host_limited"), "host_noise_share": s.get("host_noise_share"),
            "J1": s.get("J1"), "J4": s.get("J4")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=6)
    ap.add_argument("--json", default="benchmarks/results/demo.json")
    a = ap.parse_args()
    results = []
    for i, (tr, rr) in enumerate(CASES):
        r = run_case(tr, rr, a.seed, 47600 + 10 * i)
        results.append(r)
        lat, st = r["lateness_ms"], r["stalls"]["sensor"] or {}
        host = r["host"] or {}

        def hp(name: str, host: dict = host) -> float:
            return ((host.get(name) or {}).get("timer_wake_us") or {}).get("p99") or float("nan")

        err = r["netem_added_error_us"] or {}
        print(f"{tr:5s} rerun {rr:4s}: completed {r['completed']}, lateness p50 "
              f"{lat['p50']:.4f} p99 {lat['p99']:.4f} max {lat['max']:.3f} ms (host p99 "
              f"{hp('sensor') / 1e3:.3f} ms, ratio {r['lateness_over_host_p99'] or 0:.2f}); "
              f"netem added error p99 {(err.get('p99') or 0) / 1e3:.3f} ms (host p99 "
              f"{hp('netem') / 1e3:.3f} ms, ratio {r['netem_added_error_over_host_p99'] or 0:.2f});"
              f" host stalls > 5 ms: {st.get('stalls')} (max {st.get('stall_max_ms', 0):.1f} ms);"
              f" host_limited {r['host_limited']} ({r['host_noise_share'] or 0:.1%});"
              f" rtt p50 {r['rtt_ms']['p50']:.1f} ms")
    write_json_atomic(a.json, results)
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
