"""The statistics of a soak sweep: per grid point the mean and 95 % interval of every
figure, the completion fraction and the range (soak.json), and the limit of each axis
(the last value that completes in >= 95 % of the runs with a J1_true mean <= 2x the
first point's).
"""

from __future__ import annotations

import math
from typing import Any

from common.stats import clean, interval
from wsn_ugv.app.soak.grid import Axis, grid_points
from wsn_ugv.app.summary import TABLE1_FIGURES, figures_for, units

__all__ = ["COMPLETION_LIMIT", "J1_LIMIT", "POINT_FIGURES", "aggregate_sweep", "limit_along",
           "limits", "passes"]

#: The figures soak.json has a mean and interval of, per point: every number soak shows.
POINT_FIGURES = tuple(f.name for f in figures_for("soak") if f.kind != "bool")
COMPLETION_LIMIT = 0.95  # a point passes with at least this completion fraction ...
J1_LIMIT = 2.0  # ... and a J1_true mean at most this times the first point's


def aggregate_sweep(
    axes: list[Axis], rows: list[dict[str, Any]], scenario: str, seeds: int
) -> dict[str, Any]:
    """soak.json: per grid point the mean and 95 % interval of every index, the completion
    fraction and the run-by-run range; the ``limit`` of each axis."""
    points = []
    for vals in grid_points(axes):
        rs = [r for r in rows if all(r[a.key] == v for a, v in zip(axes, vals, strict=True))]
        pt: dict[str, Any] = {
            "values": {a.key: v for a, v in zip(axes, vals, strict=True)},
            "runs": len(rs),
            "completed": sum(r["completed"] for r in rs) / len(rs) if rs else None,
        }
        pt["indexes"] = {k: interval([r.get(k) for r in rs]) for k in POINT_FIGURES}
        pt["range"] = {k: _range([r[k] for r in rs]) for k in TABLE1_FIGURES}
        points.append(pt)
    out = {
        "scenario": scenario,
        "seeds": [1, seeds],
        "axes": [{"key": a.key, "values": list(a.values)} for a in axes],
        "units": units("soak"),
        "criteria": {
            "completion_at_least": COMPLETION_LIMIT,
            "J1_true_mean_at_most_times_first_point": J1_LIMIT,
        },
        "points": points,
    }
    out.update(limits(axes, points))
    return clean(out)


def _range(values: list[Any]) -> list[float] | None:
    xs = [v for v in values if v is not None and math.isfinite(v)]
    return [min(xs), max(xs)] if xs else None


def passes(point: dict[str, Any], j1_first: float | None) -> bool:
    """Completion >= 95 % and a J1_true mean <= 2x the first grid point's."""
    m = point["indexes"]["J1_true"]["mean"]
    c = point["completed"]
    if c is None or c < COMPLETION_LIMIT or m is None or j1_first is None:
        return False
    return m <= J1_LIMIT * j1_first


def limit_along(values: list[Any], ok: list[bool]) -> Any:
    """The last value of the unbroken run of passing points from the first (None if the
    first fails): a value that passes again after a failure is not a limit."""
    last = None
    for v, good in zip(values, ok, strict=True):
        if not good:
            break
        last = v
    return last


def limits(axes: list[Axis], points: list[dict[str, Any]]) -> dict[str, Any]:
    """``limit``: for each axis, the last value at which completion >= 95 % and the J1_true
    mean <= 2x that of the first grid point, along the axis with the other one (if any) at
    its first value; ``limit_detail`` has the pass/fail of every point and, with two axes,
    the limit along each axis at every value of the other."""
    j1_first = points[0]["indexes"]["J1_true"]["mean"] if points else None
    ok = {tuple(p["values"].values()): passes(p, j1_first) for p in points}
    limit: dict[str, Any] = {}
    detail: dict[str, Any] = {"passing": [ok[tuple(p["values"].values())] for p in points]}
    for i, ax in enumerate(axes):
        if len(axes) == 1:
            limit[ax.key] = limit_along(list(ax.values), [ok[(v,)] for v in ax.values])
            continue
        other = axes[1 - i]

        def key(v: Any, w: Any, i: int = i) -> tuple[Any, Any]:
            return (v, w) if i == 0 else (w, v)

        per_other = []
        for w in other.values:
            lim = limit_along(list(ax.values), [ok[key(v, w)] for v in ax.values])
            per_other.append({other.key: w, "limit": lim})
        limit[ax.key] = per_other[0]["limit"]
        detail[f"{ax.key} at each {other.key}"] = per_other
    return {"limit": limit, "limit_detail": detail}
