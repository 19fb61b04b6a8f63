"""The wall-clock spot checks of ``wsn-ugv soak --wall K``: K grid points again through
the real proxy (the demo, :func:`wsn_ugv.app.demo_run.run_demo`), and whether their J1, J2
and J4 fall inside the virtual runs' range there, beside each run's host noise.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from common.config import dump_toml, load_config, with_overrides
from wsn_ugv.app import demo_run
from wsn_ugv.app.demo_options import DemoOptions
from wsn_ugv.app.soak.grid import Axis, point_overrides

__all__ = ["WALL_FIGURES", "WALL_SEEDS", "run_wall", "wall_host_fields", "wall_points"]

WALL_SEEDS = 2  # seeds per wall-clock point (the issue says 1-3)
WALL_FIGURES = ("J1", "J2", "J4")


def wall_points(n_points: int, k: int) -> list[int]:
    """K grid-point indexes spread across the range (first and last included)."""
    if k <= 0 or n_points == 0:
        return []
    if k == 1:
        return [0]
    k = min(k, n_points)
    return sorted({round(i * (n_points - 1) / (k - 1)) for i in range(k)})


def run_wall(
    config: str | None,
    scenario: str,
    axes: list[Axis],
    result: dict[str, Any],
    k: int,
    seeds: int,
    out: Path,
    port_base: int,
) -> dict[str, Any]:
    """K points again on the wall clock through the real proxy (:mod:`wsn_ugv.app.demo`):
    for each, whether the wall-clock J1, J2 and J4 lie in the virtual runs' range there."""
    cfg = load_config(config)
    pts = result["points"]
    report = []
    for idx in wall_points(len(pts), k):
        p = pts[idx]
        vals = tuple(p["values"][a.key] for a in axes)
        over = point_overrides(cfg, scenario, axes, vals)
        folder = out / "wall" / f"point{idx}"
        folder.mkdir(parents=True, exist_ok=True)
        # The processes read the point's configuration from a file, as a user's would.
        cfg_file = folder / "config.toml"
        cfg_file.write_text(dump_toml(with_overrides(cfg, scenario, over)) + "\n")
        runs = []
        for seed in range(1, min(WALL_SEEDS, seeds) + 1):
            run_dir = folder / f"seed{seed}"
            opts = DemoOptions(
                scenario=scenario, config=str(cfg_file), seed=seed, out=str(run_dir),
                port_base=port_base, rerun=["off"],
            )
            s: dict[str, Any] = {}
            for _attempt in range(2):
                # A process that did not start in time (a loaded machine) gets one retry.
                rc = demo_run.run_demo(opts)
                try:
                    s = json.loads((run_dir / "summary.json").read_text())
                except (OSError, json.JSONDecodeError):
                    s = {}
                if "J1" in s:
                    break
            rng = p["range"]
            inside = {
                key: (
                    s.get(key) is not None
                    and rng.get(key) is not None
                    and rng[key][0] <= s[key] <= rng[key][1]
                )
                for key in WALL_FIGURES
            }
            runs.append(
                {
                    "seed": seed,
                    "exit_code": rc,
                    "completed": s.get("completed"),
                    **{key: s.get(key) for key in WALL_FIGURES},
                    "inside": inside,
                    # How far outside the range, in % of the nearer end (0 inside).
                    "outside_by_percent": {
                        key: _outside(s.get(key), rng.get(key)) for key in WALL_FIGURES
                    },
                    "folder": str(run_dir),
                    "J1_true": s.get("J1_true"),
                    **wall_host_fields(s),
                }
            )
        report.append(
            {
                "values": p["values"],
                "virtual_range": {key: p["range"][key] for key in WALL_FIGURES},
                "runs": runs,
                "inside": all(all(r["inside"].values()) for r in runs),
                # A run whose host noise exceeded its share of the mean delay says so; its
                # distance from the virtual range is not counted as the emulator's error.
                "inside_or_host_limited": all(
                    all(r["inside"].values()) or r.get("host_limited") for r in runs
                ),
            }
        )
    return {
        "seeds_per_point": min(WALL_SEEDS, seeds),
        "points": report,
        "all_inside": all(r["inside"] for r in report),
        "host_limited_runs": sum(bool(r.get("host_limited")) for w in report for r in w["runs"]),
        "all_inside_or_host_limited": all(r["inside_or_host_limited"] for r in report),
    }


def wall_host_fields(s: dict[str, Any]) -> dict[str, Any]:
    """A wall run's emulator error beside its host probes (from the demo's summary.json):
    the proxy's added error and the actuation lateness (p99, us), each host timer's p99
    (us) and steal, the ratios, and ``host_limited`` with its figure."""
    host = s.get("host") or {}

    def p99(h: dict[str, Any] | None) -> float | None:
        return ((h or {}).get("timer_wake_us") or {}).get("p99")

    lat = (s.get("lateness_ms") or {}).get("p99")
    return {
        "netem_added_error_p99_us": (s.get("netem_added_error_us") or {}).get("p99"),
        "lateness_p99_us": None if lat is None else lat * 1e3,
        "host_netem_timer_p99_us": p99(host.get("netem")),
        "host_sensor_timer_p99_us": p99(host.get("sensor")),
        "host_steal_percent": (host.get("netem") or {}).get("steal_percent"),
        "host_stalls": sum(((h or {}).get("stalls") or {}).get("count") or 0
                           for h in host.values()),
        "netem_added_error_over_host_p99": s.get("netem_added_error_over_host_p99"),
        "lateness_over_host_p99": s.get("lateness_over_host_p99"),
        "host_limited": s.get("host_limited"),
        "host_noise_share": s.get("host_noise_share"),
    }


def _outside(v: float | None, rng: list[float] | None) -> float | None:
    if v is None or rng is None:
        return None
    lo, hi = rng
    if v < lo:
        return 100.0 * (v - lo) / abs(lo) if lo else -math.inf
    if v > hi:
        return 100.0 * (v - hi) / abs(hi) if hi else math.inf
    return 0.0
