"""Scale in the open (issue 19, item 3): virtual-time runs per second against workers.

One soak-like batch (scenario e, a grid of loss x mean delay, seeds 1..S: the kind of
batch ``soak`` hands to the execution backend) on

* 1 local worker: this process, one run after the other (the baseline);
* 2 local workers: the backend's process pool;
* the Dask cluster on loopback: a ``dask scheduler`` and N ``dask worker`` processes
  (one thread each) on 127.0.0.1, reached over TCP as a remote cluster would be.

Each configuration is warmed first (imports, the first system's design) on other seeds,
so that the figure is the steady rate of a long sweep; the start-up costs are measured
apart: the pool's and a Dask ``LocalCluster``'s (why the local backend is a pool), the
Dask client's connection. Efficiency = speed-up / workers. The host is measured in the
same run: the same pure-Python loop on one process and on two at once, whose ratio is
the parallel capacity the other users of this machine left (a shared 2-core host gives
less than 2); ``efficiency_vs_host`` divides by that. Every configuration's results must
equal the baseline's bit for bit (checked). The cost of a 2,000-run grid is extrapolated
from each measured rate. Prints the figures, writes JSON (default
benchmarks/results/scale.json).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.dask_cluster import Cluster  # noqa: E402
from wsn_ugv.app import soak  # noqa: E402
from wsn_ugv.app.execution import Backend, in_order  # noqa: E402
from wsn_ugv.shell.files import write_json_atomic  # noqa: E402

GRID_RUNS = 2000
AXES = ["loss=0,0.2", "delay_mean=0.04,0.2"]


def batch(seeds: int, first_seed: int = 1) -> list[tuple]:
    """The jobs of the grid, seeds first_seed.. first_seed + seeds - 1."""
    runs = soak.plan(None, "e", [soak.parse_axis(a) for a in AXES], first_seed + seeds - 1)
    return [r.job for r in runs if r.seed >= first_seed]


def spin(n: int = 3_000_000) -> float:
    """A fixed pure-Python loop: its wall time (s)."""
    t = time.perf_counter()
    x = 0
    for i in range(n):
        x += i & 7
    return time.perf_counter() - t


def host_capacity(reps: int = 3) -> dict:
    """The loop alone and two at once: how much of two cores the host gives now."""
    alone = statistics.median(spin() for _ in range(reps))
    with ProcessPoolExecutor(2) as ex:
        list(ex.map(spin, [10_000] * 2))  # start the processes
        pairs = [max(ex.map(spin, [3_000_000] * 2)) for _ in range(reps)]
    both = statistics.median(pairs)
    return {"loop_alone_s": alone, "loop_two_at_once_s": both,
            "parallel_capacity": 2 * alone / both, "loadavg": os.getloadavg()}


def _noop(x: int) -> int:
    return x


def startup() -> dict:
    """Time to a first (trivial) result: the local pool against a Dask LocalCluster."""
    from distributed import Client, LocalCluster

    t = time.perf_counter()
    with ProcessPoolExecutor(2) as ex:
        list(ex.map(_noop, range(2)))
        pool = time.perf_counter() - t
    t = time.perf_counter()
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address=None) as lc, Client(lc) as c:
        c.gather(c.map(_noop, range(2)))
        local_cluster = time.perf_counter() - t
    return {"pool_s": pool, "local_cluster_s": local_cluster}


def measure(backend: Backend, jobs: list, warm: list) -> tuple[float, list]:
    """The batch's wall time on a warmed backend, and its results in job order."""
    in_order(backend.map_unordered(soak._one_run, warm), len(warm))
    t = time.perf_counter()
    results = in_order(backend.map_unordered(soak._one_run, jobs), len(jobs))
    return time.perf_counter() - t, results


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8, help="seeds per grid point (4 points)")
    ap.add_argument("--dask-workers", type=int, default=2)
    ap.add_argument("--json", default="benchmarks/results/scale.json")
    a = ap.parse_args()
    jobs = batch(a.seeds, 1)
    # Warm-up: one seed of every grid point per worker process, on seeds outside the batch.
    warm = batch(a.dask_workers, 1000)
    out: dict = {"cpu_count": os.cpu_count(), "runs": len(jobs), "grid": AXES,
                 "scenario": "e", "host_before": host_capacity()}
    h = out["host_before"]
    print(f"host: loop {h['loop_alone_s']:.2f} s alone, {h['loop_two_at_once_s']:.2f} s two "
          f"at once: parallel capacity {h['parallel_capacity']:.2f} of 2 "
          f"(load {h['loadavg'][0]:.1f})")
    out["startup"] = s = startup()
    print(f"start-up to a first result: process pool {s['pool_s']:.2f} s, Dask LocalCluster "
          f"{s['local_cluster_s']:.2f} s")
    configs: dict = {}
    with Backend(jobs=1) as b:
        configs["local_1"] = measure(b, jobs, warm[:len(warm) // a.dask_workers])
    with Backend(jobs=2) as b:
        configs["local_2"] = measure(b, jobs, warm)
    with tempfile.TemporaryDirectory() as tmp, Cluster(Path(tmp)) as c:
        for i in range(a.dask_workers):
            c.worker(f"w{i + 1}")
        c.wait_workers(a.dask_workers)
        t = time.perf_counter()
        b = Backend(c.address).__enter__()
        out["startup"]["dask_connect_and_check_s"] = time.perf_counter() - t
        try:
            configs[f"dask_loopback_{a.dask_workers}"] = measure(b, jobs, warm)
        finally:
            b.close()
    out["host_after"] = host_capacity()
    capacity = statistics.mean([out["host_before"]["parallel_capacity"],
                                out["host_after"]["parallel_capacity"]])
    base_s, base_results = configs["local_1"]
    base_rate = len(jobs) / base_s
    out["configs"] = {}
    for name, (secs, results) in configs.items():
        n = 1 if name == "local_1" else 2 if name == "local_2" else a.dask_workers
        rate = len(jobs) / secs
        speedup = rate / base_rate
        out["configs"][name] = r = {
            "workers": n,
            "wall_s": secs,
            "runs_per_s": rate,
            "runs_per_s_per_worker": rate / n,
            "speedup": speedup,
            "efficiency": speedup / n,
            "efficiency_vs_host": speedup / min(n, capacity),
            "grid_2000_runs_min": GRID_RUNS / rate / 60,
            "same_bits_as_local_1": results == base_results,
        }
        print(f"{name:16s} {n} worker(s): {rate:5.2f} runs/s ({r['runs_per_s_per_worker']:.2f} "
              f"per worker), speed-up {speedup:.2f}, efficiency {r['efficiency']:.2f} "
              f"({r['efficiency_vs_host']:.2f} of what the host gave); a 2,000-run grid "
              f"{r['grid_2000_runs_min']:.1f} min; same bits: {r['same_bits_as_local_1']}")
    h = out["host_after"]
    print(f"host after: parallel capacity {h['parallel_capacity']:.2f} of 2 "
          f"(load {h['loadavg'][0]:.1f})")
    write_json_atomic(a.json, out)
    print(f"wrote {a.json}")
    return 0 if all(r["same_bits_as_local_1"] for r in out["configs"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
