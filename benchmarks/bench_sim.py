"""Virtual-time speed: one run per scenario (start-up excluded) and `table1 --runs 20`.

Prints the figures and writes them as JSON (default benchmarks/results/sim.json).
The baseline, measured in the same run, is scenario b (the plain time-triggered
loop with no filter and no network), so the cost of the TVDRKF, the planning and
the network models shows as a ratio that does not depend on the machine's speed.

``--against REV``: the same runs of this checkout and of revision REV (a temporary git
worktree, imported ahead of the installed package), interleaved seed by seed in two
long-lived worker processes so that host noise hits both alike; then ``table1 --runs 20``
of each, alternately. Both are driven through what every revision has: the virtual
runner (``VirtualRunner(system, seed).run()``) and ``python -m wsn_ugv table1``. Prints
the medians and p99s per run and the ratio REV / this; JSON (default
benchmarks/results/sim_against_REV.json).

Every run also splits this checkout's run time into the numerics (the station's planner and
the plant's motion: what a compiled kernel could take over) and the rest (wire codec, MACs,
link models, events, the runner), and with ``--against`` prints the Amdahl bound: the
speed-up against REV if the numerics cost nothing (key ``breakdown``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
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


#: The numerical work of a run: the station's planner (filter, Pure Pursuit, controller and the
#: horizon of (20)) and the plant's motion. What a compiled kernel could take over; the rest
#: of a run (wire codec, MACs, link models, events, the runner) stays Python.
NUMERICS = (
    ("base_station.planning", "Planner",
     ("plan", "correct", "direct", "filter_gap", "first_period", "advance", "track")),
    ("sensor_node.plant", "UGVPlant", ("step",)),
)


def time_breakdown(name: str, seeds: int) -> dict:
    """One run's time split into the numerics (:data:`NUMERICS`, outermost calls only) and the
    rest, per seed, medians; and so the Amdahl bound of a faster numerical kernel: with the
    numerics free, a run still takes the rest."""
    import importlib

    acc = [0.0]
    depth = [0]
    pc = time.perf_counter
    saved = []

    def timed(f):
        def w(*a, **k):
            if depth[0]:
                return f(*a, **k)
            depth[0] = 1
            t = pc()
            try:
                return f(*a, **k)
            finally:
                acc[0] += pc() - t
                depth[0] = 0
        return w

    for mod, cls_name, methods in NUMERICS:
        cls = getattr(importlib.import_module(mod), cls_name)
        for m in methods:
            saved.append((cls, m, getattr(cls, m)))
            setattr(cls, m, timed(getattr(cls, m)))
    try:
        system = build_system(resolve_scenario(load_config(), name))
        VirtualRunner(system, 0).run()
        total, numeric = [], []
        for seed in range(1, seeds + 1):
            r = VirtualRunner(system, seed)
            acc[0] = 0.0
            t = pc()
            r.run()
            total.append(pc() - t)
            numeric.append(acc[0])
    finally:
        for cls, m, f in saved:
            setattr(cls, m, f)
    rest = [a - b for a, b in zip(total, numeric, strict=True)]
    return {
        "run_median_ms": 1e3 * statistics.median(total),
        "numerics_median_ms": 1e3 * statistics.median(numeric),
        "rest_median_ms": 1e3 * statistics.median(rest),
        "numerics_share": sum(numeric) / sum(total),
        "runs": seeds,
    }


def _print_breakdown(name: str, b: dict, base_ms: float | None = None, rev: str = "") -> None:
    line = (
        f"scenario {name:5s}: of {b['run_median_ms']:.1f} ms, {b['numerics_median_ms']:.1f} ms "
        f"in the planner and the plant ({b['numerics_share']:.0%}), {b['rest_median_ms']:.1f} ms "
        "in the rest (wire codec, MACs, link models, events, runner)"
    )
    if base_ms is not None:
        line += f"; with the numerics free, at most {base_ms / b['rest_median_ms']:.1f}x {rev}"
    print(line, flush=True)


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


REPO = Path(__file__).resolve().parents[1]

# A worker: one revision's tree first on sys.path; reads "scenario seed" lines, answers
# with the run's wall time and its indexes (so that the two revisions can be compared).
_WORKER = """
import json, sys, time
from common.config import load_config, resolve_scenario
from common.system import build_system
from wsn_ugv.app.sim import VirtualRunner
import wsn_ugv.app.sim as sim
systems = {}
print(json.dumps({"sim": sim.__file__}), flush=True)
for line in sys.stdin:
    name, seed = line.split()
    system = systems.get(name)
    if system is None:
        system = systems[name] = build_system(resolve_scenario(load_config(), name))
        VirtualRunner(system, 0).run()  # warm the gain cache and imports
    r = VirtualRunner(system, int(seed))
    t = time.perf_counter()
    res = r.run()
    dt = time.perf_counter() - t
    print(json.dumps({"s": dt, "J1": res.costs.J1, "J4": res.costs.J4}), flush=True)
"""


class _Worker:
    """A long-lived interpreter importing one revision's tree."""

    def __init__(self, tree: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(tree))
        self.p = subprocess.Popen(
            [sys.executable, "-c", _WORKER], cwd=tree, env=env, text=True,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        )
        hello = json.loads(self._line())
        if not Path(hello["sim"]).resolve().is_relative_to(tree.resolve()):
            raise RuntimeError(f"worker for {tree} imported {hello['sim']}")

    def _line(self) -> str:
        assert self.p.stdout is not None
        line = self.p.stdout.readline()
        if not line:
            raise RuntimeError("benchmark worker died")
        return line

    def run(self, name: str, seed: int) -> dict:
        assert self.p.stdin is not None
        self.p.stdin.write(f"{name} {seed}\n")
        self.p.stdin.flush()
        return json.loads(self._line())

    def close(self) -> None:
        assert self.p.stdin is not None
        self.p.stdin.close()
        self.p.wait(timeout=60)


def _stats(ts: list[float]) -> dict:
    return {
        "median_ms": 1e3 * statistics.median(ts),
        "p99_ms": 1e3 * float(np.percentile(ts, 99)),
        "runs": len(ts),
    }


def _table1_s(tree: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree))
    t = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "wsn_ugv", "table1", "--runs", "20", "--quiet"],
        cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL,
    )
    return time.perf_counter() - t


def against(rev: str, seeds: int, scenarios: list[str], table1_repeats: int, out_json: str) -> int:
    """This checkout against ``rev``, interleaved (see the module docstring)."""
    sha = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", rev], check=True, text=True,
        capture_output=True,
    ).stdout.strip()
    head = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], check=True, text=True,
        capture_output=True,
    ).stdout.strip()
    dirty = bool(subprocess.run(
        ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
        check=True, text=True, capture_output=True,
    ).stdout.strip())
    tmp = Path(tempfile.mkdtemp(prefix=f"bench-{sha}-"))
    base_tree = tmp / "tree"
    subprocess.run(
        ["git", "-C", str(REPO), "worktree", "add", "--detach", "--quiet", str(base_tree), sha],
        check=True,
    )
    out: dict = {
        "against": sha, "head": head + ("+dirty" if dirty else ""), "seeds": seeds,
        "cpu_count": os.cpu_count(), "scenarios": {},
    }
    workers: dict[str, _Worker] = {}
    try:
        workers = {"base": _Worker(base_tree), "head": _Worker(REPO)}
        for name in scenarios:
            ts: dict[str, list[float]] = {"base": [], "head": []}
            same = True
            for seed in range(1, seeds + 1):
                # Alternate which goes first, so neither always runs on a warmer cache.
                order = ("base", "head") if seed % 2 else ("head", "base")
                res = {w: workers[w].run(name, seed) for w in order}
                for w in order:
                    ts[w].append(res[w]["s"])
                same &= all(
                    _close(res["base"][k], res["head"][k]) for k in ("J1", "J4")
                )
            row = {w: _stats(v) for w, v in ts.items()}
            row["speedup_median"] = row["base"]["median_ms"] / row["head"]["median_ms"]
            row["speedup_p99"] = row["base"]["p99_ms"] / row["head"]["p99_ms"]
            row["same_indexes"] = same
            out["scenarios"][name] = row
            print(
                f"scenario {name:5s}: {sha} median {row['base']['median_ms']:6.1f} ms p99 "
                f"{row['base']['p99_ms']:6.1f} ms | {head} median {row['head']['median_ms']:6.1f}"
                f" ms p99 {row['head']['p99_ms']:6.1f} ms | {row['speedup_median']:.2f}x "
                f"(p99 {row['speedup_p99']:.2f}x){'' if same else ', INDEXES DIFFER'}",
                flush=True,
            )
        for w in workers.values():
            w.close()
        workers = {}
        for name in scenarios:
            row = out["scenarios"][name]
            row["breakdown"] = b = time_breakdown(name, seeds)
            b["bound_speedup_numerics_free"] = row["base"]["median_ms"] / b["rest_median_ms"]
            _print_breakdown(name, b, row["base"]["median_ms"], f"against {sha}")
        if table1_repeats > 0:
            tt: dict[str, list[float]] = {"base": [], "head": []}
            for i in range(table1_repeats):
                order = ("base", "head") if i % 2 == 0 else ("head", "base")
                for w in order:
                    tt[w].append(_table1_s(base_tree if w == "base" else REPO))
            t1 = {w: {"median_s": statistics.median(v), "all_s": v} for w, v in tt.items()}
            t1["speedup"] = t1["base"]["median_s"] / t1["head"]["median_s"]
            out["table1_runs20"] = t1
            print(
                f"table1 --runs 20 (wall, incl. start-up, median of {table1_repeats}): {sha} "
                f"{t1['base']['median_s']:.2f} s | {head} {t1['head']['median_s']:.2f} s | "
                f"{t1['speedup']:.2f}x",
                flush=True,
            )
    finally:
        for w in workers.values():
            w.p.kill()
        subprocess.run(
            ["git", "-C", str(REPO), "worktree", "remove", "--force", str(base_tree)], check=False
        )
        subprocess.run(["rm", "-rf", str(tmp)], check=False)
    out_json = out_json or f"benchmarks/results/sim_against_{sha}.json"
    write_json_atomic(out_json, out)
    print(f"wrote {out_json}")
    return 0


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return abs(a - b) <= 1e-9 * max(abs(a), abs(b), 1e-12)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--json", default=None, help="default benchmarks/results/sim.json, or "
                    "sim_against_REV.json with --against")
    ap.add_argument("--no-table1", action="store_true")
    ap.add_argument("--against", metavar="REV", default=None,
                    help="also run revision REV (a temporary worktree), interleaved")
    ap.add_argument("--scenarios", default="b,a,c,c_net,d,e", help="with --against")
    ap.add_argument("--table1-repeats", type=int, default=3,
                    help="with --against: table1 --runs 20 of each revision, alternately")
    a = ap.parse_args()
    if a.against:
        return against(
            a.against, a.seeds, a.scenarios.split(","),
            0 if a.no_table1 else a.table1_repeats, a.json,
        )
    a.json = a.json or "benchmarks/results/sim.json"
    out: dict = {"scenarios": {}, "cpu_count": os.cpu_count()}
    for name in ("b", "a", "c", "c_net", "d", "e"):
        out["scenarios"][name] = r = time_scenario(name, a.seeds)
        print(
            f"scenario {name:5s}: one run median {r['median_ms']:6.1f} ms, "
            f"p99 {r['p99_ms']:6.1f} ms"
        )
    for name in ("b", "e"):
        out["scenarios"][name]["breakdown"] = b = time_breakdown(name, a.seeds)
        _print_breakdown(name, b)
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
