"""Benchmark the cost of RerunSink.log on the caller's thread (wsn_io/viz/sink.py).

The control loop hands the sink the node's SlotPlayed event every fast slot; it must only
enqueue. This measures
each call (perf_counter_ns around it) with the sink in ``save`` mode (a real .rrd written by
the background thread at the same time) against mode ``off`` (the baseline: a call that
returns at once), in the same run:

  burst   --calls back-to-back calls (default 10000), the worst case for the queue;
  paced   --paced-calls calls at --paced-hz (default 3000 at 1 kHz, ten times the real
          slot rate of 10 Hz, sleeping between calls like the control loop), so the
          background thread logs concurrently and any GIL hand-over shows up in the tail.

Also reported: the sink's own stats (enqueued, logged, dropped, max_enqueue_ns), the time
close() takes to drain and finalise, and the size of the .rrd.

Usage: .venv/bin/python benchmarks/bench_viz.py [--calls 10000] [--paced-calls 3000]
       [--paced-hz 1000] [--json benchmarks/results/viz.json]
"""

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common.events import SlotPlayed  # noqa: E402
from wsn_io import viz  # noqa: E402
from wsn_io.rtclock import summarize_ns  # noqa: E402


def slot_event(i, t0):
    """The event a sensor node emits for slot i (played 25 us late)."""
    th = 0.01 * i
    t = t0 + i * 100_000_000
    return SlotPlayed(i, t, t + 25_000, (6.0, 5.9), 0, i % 20, False, (0.8, 0.79),
                      0.1 * math.sin(0.01 * i), (0.001 * i, 0.0005 * i, th), False, 40 - i % 20)


def run(mode, calls, paced_hz, tmp, tag):
    values = ["save", str(Path(tmp) / f"{tag}.rrd")] if mode == "save" else None
    spec = viz.parse_rerun(values)
    t_open = time.perf_counter()
    sink = viz.RerunSink(spec, "sensor", viz.new_recording_id(), n=2)
    open_s = time.perf_counter() - t_open
    t0 = time.monotonic_ns()
    events = [slot_event(i, t0) for i in range(calls)]  # built outside the timed region
    costs = [0] * calls
    log = sink.log
    clock = time.perf_counter_ns
    period = 1e9 / paced_hz if paced_hz else 0.0
    start = clock()
    for i in range(calls):
        if period:
            wait = start + i * period - clock()
            if wait > 0:
                time.sleep(wait * 1e-9)
        a = clock()
        log(events[i])
        costs[i] = clock() - a
    t_close = time.perf_counter()
    sink.close(timeout=60.0)
    close_s = time.perf_counter() - t_close
    stats = {k: v for k, v in sink.stats.items() if k != "last_error"}
    out = {
        "mode": mode,
        "calls": calls,
        "paced_hz": paced_hz or None,
        "log_slot_us": summarize_ns(costs),
        "sink_stats": stats,
        "open_s": open_s,
        "close_s": close_s,
    }
    if mode == "save":
        out["rrd_bytes"] = Path(values[1]).stat().st_size
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=10_000, help="burst calls (default 10000)")
    ap.add_argument(
        "--paced-calls",
        type=int,
        default=3000,
        help="paced calls (default 3000; 0 skips the paced runs)",
    )
    ap.add_argument("--paced-hz", type=float, default=1000.0, help="paced call rate (1000)")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "viz.json"))
    a = ap.parse_args()

    results = []
    with tempfile.TemporaryDirectory() as tmp:
        run("save", 200, 0, tmp, "warmup")  # imports rerun, JITs nothing, warms caches
        plan = [("off", a.calls, 0), ("save", a.calls, 0)]
        if a.paced_calls:
            plan += [("off", a.paced_calls, a.paced_hz), ("save", a.paced_calls, a.paced_hz)]
        for i, (mode, calls, hz) in enumerate(plan):
            r = run(mode, calls, hz, tmp, f"run{i}")
            results.append(r)
            s = r["log_slot_us"]
            kind = f"paced {hz:g} Hz" if hz else "burst"
            print(
                f"{mode:5s} {kind:14s} n={s['n']:6d}  median {s['p50']:6.2f} us  "
                f"p99 {s['p99']:6.2f} us  max {s['max']:8.1f} us  "
                f"logged {r['sink_stats']['logged']}/{r['sink_stats']['enqueued']}  "
                f"dropped {r['sink_stats']['dropped_queue_full']}  close {r['close_s']:.3f} s"
            )
    out = {
        "benchmark": "RerunSink.log_slot cost on the caller's thread, save vs off",
        "units": "us per call (log_slot_us); s (open_s, close_s)",
        "rerun_sdk": __import__("rerun").__version__,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "time_unix": time.time(),
        "results": results,
    }
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
