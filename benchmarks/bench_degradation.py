"""Degradation past NT: scenario e under long delays and heavy loss, before and after.

"Before" is the paper's loop (every mechanism of docs/design.md, "Degradation past NT",
switched off in the configuration: bit for bit the station and node before them);
"after" is the shipped configuration. Per network setting and configuration, over R
seeds in virtual time: the J1_true mean and its ratio to the same configuration's mean on
the default network, the completion, the largest distance of the true robot from the
path, J4. The delay settings use the same delays both ways; ``delay_mean=V`` is eta as
configured (0.015 s), phi = V - eta, no cap, as `wsn-ugv soak` defines it. With
``--ablation`` every mechanism is also switched off alone. Prints markdown tables, and
writes JSON (default benchmarks/results/degradation.json).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from common.config import load_config, resolve_scenario, with_overrides
from common.system import build_system
from wsn_io.files import write_json_atomic
from wsn_ugv.app.sim import VirtualRunner


def _both(eta: float, phi: float, cap: float) -> dict[str, Any]:
    return {f"network.{d}.{k}": v for d in ("sc", "ca")
            for k, v in (("eta", eta), ("phi", phi), ("cap", cap))}


def delay_mean(v: float) -> dict[str, Any]:
    return _both(0.015, v - 0.015, 100.0)


TARGETS: dict[str, dict[str, Any]] = {
    "default": {},
    "eta 0.05 phi 0.1 cap 0.6": _both(0.05, 0.1, 0.6),
    "eta 0.05 phi 0.25 cap 3.0": _both(0.05, 0.25, 3.0),
    "delay_mean 0.5": delay_mean(0.5),
    "loss sc 0.5 ca 0.9": {"network.sc.loss": 0.5, "network.ca.loss": 0.9},
}
SWEEP = {f"delay_mean {v}": delay_mean(v) for v in (0.04, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6)}

# Each mechanism, as the configuration value that switches it off.
OFF: dict[str, dict[str, Any]] = {
    "plan start at arrival": {"packet.plan_start": "never"},
    "controller tracking": {"controller.track_band": 1e9},
    "wind-up bound": {"controller.windup_bound": 1e9},
    "late measurements re-run": {"filter.history": 0},
    "braking plan tail": {"packet.brake": 0},
    "sensor refresh": {"trigger.refresh_age": 0},
    "turn when behind": {"pure_pursuit.turn_when_behind": False},
}
PAPER = {k: v for off in OFF.values() for k, v in off.items()}

_SYSTEMS: dict[tuple, Any] = {}


def _system(over: tuple):
    if over not in _SYSTEMS:
        cfg = with_overrides(load_config(), "e", dict(over))
        _SYSTEMS[over] = build_system(resolve_scenario(cfg, "e"))
    return _SYSTEMS[over]


def _one(job: tuple[tuple, int]) -> dict[str, Any]:
    over, seed = job
    system = _system(over)
    r = VirtualRunner(system, seed).run()
    return {
        "J1_true": r.costs_true.J1,
        "J1": r.costs.J1,
        "J4": r.costs.J4,
        "completed": r.completed,
        "max_path_error_m": r.max_path_error_m,
        "stopped": bool(np.abs(r.records.slots[-1].w).max() < 0.2),
    }


def run(settings: dict[str, dict], configs: dict[str, dict], seeds: int, jobs: int) -> dict:
    work = [(c, s, tuple(sorted({**cover, **sover}.items())), seed)
            for c, cover in configs.items() for s, sover in settings.items()
            for seed in range(1, seeds + 1)]
    with ProcessPoolExecutor(jobs) as ex:
        res = list(ex.map(_one, [(o, sd) for _, _, o, sd in work], chunksize=4))
    out: dict[str, dict[str, Any]] = {c: {} for c in configs}
    for (c, s, _, _), r in zip(work, res, strict=True):
        out[c].setdefault(s, []).append(r)
    table: dict[str, dict[str, Any]] = {}
    for c, per in out.items():
        base = float(np.mean([r["J1_true"] for r in per["default"]])) if "default" in per else None
        table[c] = {}
        for s, rs in per.items():
            j = float(np.mean([r["J1_true"] for r in rs]))
            table[c][s] = {
                "J1_true": j,
                "ratio": None if base is None else j / base,
                "J1": float(np.mean([r["J1"] for r in rs])),
                "J4": float(np.mean([r["J4"] for r in rs])),
                "completed": sum(r["completed"] for r in rs) / len(rs),
                "stopped_or_completed": sum(r["completed"] or r["stopped"] for r in rs) / len(rs),
                "max_path_error_m": max(r["max_path_error_m"] for r in rs),
            }
    return table


def markdown(table: dict, settings: list[str], configs: list[str]) -> str:
    head = "| setting | " + " | ".join(
        f"{c}: J1_true mm (ratio) | done | max err m" for c in configs) + " |"
    lines = [head, "|---|" + "---|---|---|" * len(configs)]
    for s in settings:
        cells = []
        for c in configs:
            t = table[c][s]
            ratio = "" if t["ratio"] is None else f" ({t['ratio']:.2f}x)"
            cells.append(f"{t['J1_true']:.0f}{ratio} | {100 * t['completed']:.0f} % | "
                         f"{t['max_path_error_m']:.3f}")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ablation_markdown(table: dict, settings: list[str], configs: list[str]) -> str:
    lines = ["| configuration | " + " | ".join(settings) + " |",
             "|---|" + "---|" * len(settings)]
    for c in configs:
        cells = []
        for s in settings:
            t = table[c][s]
            ratio = f"{t['J1_true']:.0f}" if t["ratio"] is None else f"{t['ratio']:.2f}x"
            cells.append(f"{ratio}, {100 * t['completed']:.0f} %, {t['max_path_error_m']:.2f} m")
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--ablation", action="store_true", help="also switch each mechanism off")
    ap.add_argument("--json", default="benchmarks/results/degradation.json")
    args = ap.parse_args()
    t0 = time.monotonic()
    settings = {**TARGETS, **SWEEP}
    configs = {"before": PAPER, "after": {}}
    result: dict[str, Any] = {"seeds": args.seeds, "scenario": "e"}
    result["main"] = run(settings, configs, args.seeds, args.jobs)
    print(markdown(result["main"], list(settings), list(configs)))
    if args.ablation:
        abl = {f"without {n}": off for n, off in OFF.items()}
        result["ablation"] = run(TARGETS, abl, args.seeds, args.jobs)
        result["ablation"]["after"] = {s: result["main"]["after"][s] for s in TARGETS}
        print()
        print(ablation_markdown(result["ablation"], list(TARGETS), ["after", *abl]))
    result["seconds"] = time.monotonic() - t0
    write_json_atomic(args.json, result)
    print(f"[{result['seconds']:.0f} s] -> {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
