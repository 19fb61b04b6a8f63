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
Dask client's connection. Efficiency = speed-up / workers. The workers' CPU time per
run (from /proc) is measured too: runs per CPU second is what a core gives when it is
the sweep's alone, the figure that a loaded host does not move. The host is measured in the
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
from wsn_io.files import write_json_atomic  # noqa: E402
from wsn_ugv.app.batch import run_summary  # noqa: E402
from wsn_ugv.app.execution import Backend, in_order  # noqa: E402
from wsn_ugv.app.soak import grid  # noqa: E402

GRID_RUNS = 2000
AXES = ["loss=0,0.2", "delay_mean=0.04,0.2"]


def batch(seeds: int, first_seed: int = 1) -> list[tuple]:
    """The jobs of the grid, seeds first_seed.. first_seed + seeds - 1."""
    runs = grid.plan(None, "e", [grid.parse_axis(a) for a in AXES], first_seed + seeds - 1)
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


def proc_cpu_s(pids: list[int]) -> float:
    """The CPU time (user + system) the processes have used so far."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


def timed(backend: Backend, jobs: list, cpu) -> tuple[float, float, list]:
    """One batch on a warmed backend: wall time, the CPU time its workers used, and the
    results in job order."""
    c0 = cpu()
    t = time.perf_counter()
    results = in_order(backend.map_unordered(run_summary, jobs), len(jobs))
    return time.perf_counter() - t, cpu() - c0, results


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5, help="seeds per grid point (4 points)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds; each times every configuration once, in turn")
    ap.add_argument("--dask-workers", type=int, default=2)
    ap.add_argument("--json", default="benchmarks/results/scale.json")
    a = ap.parse_args()
    jobs = batch(a.seeds, 1)
    # Warm-up: every grid point on each worker process, on seeds outside the batch.
    warm = batch(2 * a.dask_workers, 1000)
    out: dict = {"cpu_count": os.cpu_count(), "runs_per_batch": len(jobs), "grid": AXES,
                 "scenario": "e", "rounds": a.rounds, "host_before": host_capacity()}
    h = out["host_before"]
    print(f"host: loop {h['loop_alone_s']:.2f} s alone, {h['loop_two_at_once_s']:.2f} s two "
          f"at once: parallel capacity {h['parallel_capacity']:.2f} of 2 "
          f"(load {h['loadavg'][0]:.1f})")
    out["startup"] = s = startup()
    print(f"start-up to a first result: process pool {s['pool_s']:.2f} s, Dask LocalCluster "
          f"{s['local_cluster_s']:.2f} s")
    dask_name = f"dask_loopback_{a.dask_workers}"
    workers = {"local_1": 1, "local_2": 2, dask_name: a.dask_workers}
    times: dict[str, list[float]] = {k: [] for k in workers}
    cpus: dict[str, list[float]] = {k: [] for k in workers}
    same: dict[str, bool] = dict.fromkeys(workers, True)
    capacity: list[float] = []
    with tempfile.TemporaryDirectory() as tmp, Cluster(Path(tmp)) as c:
        for i in range(a.dask_workers):
            c.worker(f"w{i + 1}")
        c.wait_workers(a.dask_workers)
        t = time.perf_counter()
        backends = {"local_1": Backend(jobs=1), "local_2": Backend(jobs=2),
                    dask_name: Backend(c.address)}
        for b in backends.values():
            b.__enter__()
        out["startup"]["dask_connect_and_check_s"] = time.perf_counter() - t
        try:
            for b in backends.values():
                in_order(b.map_unordered(run_summary, warm), len(warm))
            cpu = {
                "local_1": time.process_time,
                "local_2": lambda: proc_cpu_s(list(backends["local_2"]._pool._processes)),
                dask_name: lambda: proc_cpu_s([p.pid for n, p in c.procs.items()
                                               if n != "scheduler"]),
            }
            base_results = None
            # Rounds in turn: a change of the host's load reaches every configuration.
            for _ in range(a.rounds):
                capacity.append(host_capacity(1)["parallel_capacity"])
                for name, b in backends.items():
                    secs, cpu_s, results = timed(b, jobs, cpu[name])
                    times[name].append(secs)
                    cpus[name].append(cpu_s)
                    base_results = base_results or results
                    same[name] = same[name] and results == base_results
        finally:
            for b in backends.values():
                b.close()
    out["host_after"] = host_capacity()
    out["host_capacity_per_round"] = capacity
    cap = statistics.median(capacity)
    base_rate = len(jobs) / statistics.median(times["local_1"])
    out["configs"] = {}
    for name, n in workers.items():
        secs = statistics.median(times[name])
        rate = len(jobs) / secs
        speedup = rate / base_rate
        cpu_per_run = statistics.median(cpus[name]) / len(jobs)
        out["configs"][name] = r = {
            "workers": n,
            "wall_s_per_round": times[name],
            "median_wall_s": secs,
            "runs_per_s": rate,
            "runs_per_s_per_worker": rate / n,
            "speedup": speedup,
            "efficiency": speedup / n,
            "efficiency_vs_host": speedup / min(n, cap),
            "grid_2000_runs_min": GRID_RUNS / rate / 60,
            # What a core gives when it is the run's alone: runs per CPU second.
            "worker_cpu_s_per_run": cpu_per_run,
            "runs_per_cpu_s": 1 / cpu_per_run,
            "grid_2000_runs_cpu_min": GRID_RUNS * cpu_per_run / 60,
            "same_bits_as_local_1": same[name],
        }
        print(f"{name:16s} {n} worker(s): {rate:5.2f} runs/s ({r['runs_per_s_per_worker']:.2f} "
              f"per worker), speed-up {speedup:.2f}, efficiency {r['efficiency']:.2f} "
              f"({r['efficiency_vs_host']:.2f} of what the host gave); a 2,000-run grid "
              f"{r['grid_2000_runs_min']:.1f} min; {r['runs_per_cpu_s']:.2f} runs per CPU "
              f"second ({r['grid_2000_runs_cpu_min']:.1f} CPU min for 2,000); same bits: "
              f"{r['same_bits_as_local_1']}")
    h = out["host_after"]
    print(f"host capacity per round {', '.join(f'{x:.2f}' for x in capacity)}; after: "
          f"{h['parallel_capacity']:.2f} of 2 (load {h['loadavg'][0]:.1f})")
    write_json_atomic(a.json, out)
    print(f"wrote {a.json}")
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
