"""Real-time timing of the emulator: actuation lateness over whole demo runs.

Runs `wsn-ugv demo` (scenario e) with the live view off (the baseline) and with Rerun
saving (the default), over UDP and over Zenoh, and reports per run the actuation
lateness p50/p99/max and the proxy's (or relay's) added error beside the host probe of
each (wsn_io/hostprobe.py: the wake-up lateness of a timer at the process's own
policy and CPUs, in the same run) and their ratios, the host stalls over 5 ms (reported
separately: the VM's host sometimes stalls a process for 5-110 ms), steal, host_limited,
and the RTT; and the sensor's lateness split into its timer's wake-up (the host's share)
and the slot's own work before the actuation (the transport's read: the product's share).
Prints, and writes JSON (default benchmarks/results/demo.json). Each run takes about 25 s.

``--root DIR`` runs the demo of another source tree (e.g. a worktree of an older commit,
imported ahead of the installed package), for a before/after on the same machine;
``--cases udp/off,zenoh/off`` a subset; ``--seeds 6,7`` more runs of each.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from wsn_io.files import write_json_atomic

CASES = [("udp", "off"), ("udp", "save"), ("zenoh", "off"), ("zenoh", "save")]


def run_case(transport: str, rerun: str, seed: int, port_base: int,
             root: Path | None = None) -> dict:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        argv = [sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--scenario", "e", "--seed",
                str(seed), "--out", str(out), "--port-base", str(port_base), "--transport",
                transport, "--rerun", rerun]
        env = None if root is None else dict(os.environ, PYTHONPATH=str(root))
        p = subprocess.run(argv, capture_output=True, text=True, timeout=200, env=env,
                           cwd=root)
        s = json.loads((out / "summary.json").read_text())
        sensor = json.loads((out / "sensor_summary.json").read_text())
    wake, lat = sensor.get("wake_lateness_ms") or {}, sensor.get("lateness_ms") or {}
    return {"transport": transport, "rerun": rerun, "rc": p.returncode, "seed": seed,
            "root": str(root or ""),
            # The timer's wake-up (the host's) and, by difference of the medians, the slot's
            # own work before the actuation (the product's).
            "sensor_wake_ms": wake,
            "sensor_own_work_p50_us": (1e3 * (lat["p50"] - wake["p50"])
                                       if lat.get("p50") is not None
                                       and wake.get("p50") is not None else None),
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
    ap.add_argument("--seeds", default=None, help="comma-separated, instead of --seed")
    ap.add_argument("--cases", default=",".join(f"{t}/{r}" for t, r in CASES),
                    help="comma-separated TRANSPORT/RERUN, default all four")
    ap.add_argument("--root", default=None, help="run the demo of this source tree")
    ap.add_argument("--json", default="benchmarks/results/demo.json")
    a = ap.parse_args()
    cases = [tuple(c.split("/")) for c in a.cases.split(",")]
    if any(len(c) != 2 or c not in CASES for c in cases):
        ap.error(f"--cases: each one of {', '.join(f'{t}/{r}' for t, r in CASES)}")
    try:
        seeds = [int(x) for x in a.seeds.split(",")] if a.seeds else [a.seed]
    except ValueError:
        ap.error(f"--seeds: comma-separated integers, got {a.seeds!r}")
    root = Path(a.root).resolve() if a.root else None
    if root is not None and not (root / "sensor_node" / "shell.py").is_file():
        ap.error(f"--root: {root} is not a source tree of this project")
    results = []
    for i, ((tr, rr), seed) in enumerate((c, sd) for sd in seeds for c in cases):
        r = run_case(tr, rr, seed, 47600 + 10 * (i % 40), root)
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
              f" rtt p50 {r['rtt_ms']['p50']:.1f} ms; sensor wake-up p50 "
              f"{(r['sensor_wake_ms'].get('p50') or 0) * 1e3:.1f} us, own work before the "
              f"actuation p50 {r['sensor_own_work_p50_us'] or 0:.1f} us", flush=True)
    for tr, rr in cases:
        rows = [r for r in results if (r["transport"], r["rerun"]) == (tr, rr)]
        if len(rows) > 1:
            own = [r["sensor_own_work_p50_us"] for r in rows if r["sensor_own_work_p50_us"]]
            ratio = [r["lateness_over_host_p99"] for r in rows if r["lateness_over_host_p99"]]
            print(f"{tr}/{rr} over {len(rows)} runs: own work p50 median "
                  f"{statistics.median(own) if own else float('nan'):.1f} us, lateness p99 / "
                  f"host p99 median {statistics.median(ratio) if ratio else float('nan'):.2f}")
    write_json_atomic(a.json, results)
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
