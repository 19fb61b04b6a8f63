"""Virtual-time speed: one run per scenario (start-up excluded) and `table1 --runs 20`.

Prints the figures and writes them as JSON (default benchmarks/results/sim.json).
The baseline, measured in the same run, is scenario b (the plain time-triggered
loop with no filter and no network), so the cost of the TVDRKF, the planning and
the network models shows as a ratio that does not depend on the machine's speed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common.config import load_config, resolve_scenario
from common.system import build_system
from wsn_io.files import write_json_atomic
from wsn_ugv.app.sim import VirtualRunner


def time_scenario(name: str, seeds: int) -> dict:
    cfg = load_config()
    system = build_system(resolve_scenario(cfg, name))
    VirtualRunner(system, 0).run()  # warm the gain cache and imports
    ts = []
    for seed in range(1, seeds + 1):
        r = VirtualRunner(system, seed)
        t = time.perf_counter()
        r.run()
        ts.append(time.perf_counter() - t)
    return {
        "median_ms": 1e3 * statistics.median(ts),
        "p99_ms": 1e3 * float(np.percentile(ts, 99)),
        "runs": seeds,
    }


def time_codec(n: int = 20000) -> dict:
    """encode+decode of a 40-row control packet, against plain msgpack as the baseline."""
    import msgpack

    from common.wire import ControlPacket, decode, encode

    u = np.random.default_rng(1).normal(size=(40, 2))
    pkt = ControlPacket.from_array("ugv1", 7, 1000, 10**18, u, 2)
    raw = {
        "v": 1,
        "t": "ctrl",
        "id": "ugv1",
        "seq": 7,
        "k": 1000,
        "ts": 10**18,
        "p": {"u": u.tolist(), "N": 2},
    }

    def per_call(fn) -> list[float]:
        out = []
        for _ in range(n // 100):
            t = time.perf_counter()
            for _ in range(100):
                fn()
            out.append((time.perf_counter() - t) / 100)
        return out

    ours = per_call(lambda: decode(encode(pkt), ControlPacket))
    base = per_call(lambda: msgpack.unpackb(msgpack.packb(raw)))
    return {
        "wire_us": {
            "median": 1e6 * statistics.median(ours),
            "p99": 1e6 * float(np.percentile(ours, 99)),
        },
        "plain_msgpack_us": {
            "median": 1e6 * statistics.median(base),
            "p99": 1e6 * float(np.percentile(base, 99)),
        },
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--json", default="benchmarks/results/sim.json")
    ap.add_argument("--no-table1", action="store_true")
    a = ap.parse_args()
    out: dict = {"scenarios": {}, "cpu_count": os.cpu_count()}
    for name in ("b", "a", "c", "c_net", "d", "e"):
        out["scenarios"][name] = r = time_scenario(name, a.seeds)
        print(
            f"scenario {name:5s}: one run median {r['median_ms']:6.1f} ms, "
            f"p99 {r['p99_ms']:6.1f} ms"
        )
    base = out["scenarios"]["b"]["median_ms"]
    for r in out["scenarios"].values():
        r["vs_b"] = r["median_ms"] / base
    print(
        "relative to scenario b (baseline): "
        + ", ".join(f"{n} {r['vs_b']:.2f}x" for n, r in out["scenarios"].items())
    )
    out["codec"] = c = time_codec()
    print(
        f"wire codec, 40-row control packet encode+decode: median {c['wire_us']['median']:.1f}"
        f" us, p99 {c['wire_us']['p99']:.1f} us (plain msgpack without validation: "
        f"{c['plain_msgpack_us']['median']:.1f} us)"
    )
    if not a.no_table1:
        exe = Path(sys.executable).with_name("wsn-ugv")
        t = time.perf_counter()
        subprocess.run(
            [str(exe), "table1", "--runs", "20", "--quiet"], check=True, stdout=subprocess.DEVNULL
        )
        out["table1_runs20_s"] = time.perf_counter() - t
        print(f"table1 --runs 20: {out['table1_runs20_s']:.1f} s (wall, incl. start-up)")
    write_json_atomic(a.json, out)
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
