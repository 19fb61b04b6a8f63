"""`wsn-ugv soak --find-limit KEY`: the disorder limit along one axis, searched (issue 18).

From the first point (``--from``, default the scenario's own value) the search expands,
each step twice the last (``--step`` first), until a point fails soak's criterion
(:func:`wsn_ugv.app.soak.passes`: completion < 95 % or a J1_true mean > 2x the first
point's), then bisects between the last passing and the first failing value until they
are ``--tol`` apart. Every point runs the same seeds 1..R. The limit is the first failing
value found, with its bracketing interval [last pass, first fail]; if every value up to
``--upper`` passes, the interval is open ([upper, none]). Bisection assumes one crossing:
where the criterion passes again past a failure, the limit found is one of the crossings.

DIR receives ``find_limit.json`` and ``find_limit.md``. The runs are soak's
(:func:`wsn_ugv.app.soak.run_find_limit`); this module is the search and its report.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from common.config import ConfigError, resolve_scenario
from common.stats import interval

#: Defaults per shortcut: first step, upper end.
DEFAULTS: dict[str, tuple[float, float]] = {"delay_mean": (0.2, 20.0), "loss": (0.1, 0.95)}
MAX_POINTS = 40


class _Invalid(Exception):
    """A value the configuration refuses (e.g. a loss of 1): the axis ends before it."""


def start_value(cfg: dict[str, Any], scenario: str, key: str) -> Any:  # noqa: ANN401
    """The scenario's own value of ``key``: for ``delay_mean`` the sensor->controller mean
    delay eta + phi, for ``loss`` network.sc.loss, else the dotted key's value."""
    eff = resolve_scenario(cfg, scenario).cfg
    if key == "delay_mean":
        return float(eff["network"]["sc"]["eta"] + eff["network"]["sc"]["phi"])
    if key == "loss":
        return float(eff["network"]["sc"]["loss"])
    node: Any = eff
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"--find-limit {key}: unknown configuration key")
        node = node[part]
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise ConfigError(f"--find-limit {key}: not a number ({node!r})")
    return node


def search(
    point: Callable[[Any], dict[str, Any]],
    passes: Callable[[dict[str, Any], float | None], bool],
    start: float,
    step: float,
    upper: float | None,
    tol: float,
    integer: bool = False,
    max_points: int = MAX_POINTS,
) -> dict[str, Any]:
    """Expand then bisect along one axis. ``point(v)`` gives a point with ``completed``
    and ``indexes.J1_true.mean`` (soak.json's shape), or raises ConfigError when ``v`` is
    not a valid value (the search then bisects for the end of the valid range);
    ``passes(point, first point's J1_true mean)`` is the criterion (soak's
    :func:`wsn_ugv.app.soak.passes`). Returns the limit, its bracket, whether it was
    found, and every point evaluated in order."""
    if not step > 0 or not tol > 0:
        raise ConfigError(f"--step and --tol must be > 0 (got {step}, {tol})")
    if upper is not None and not upper > start:
        raise ConfigError(f"--upper {upper} must be above the first point {start}")
    if integer:
        step, tol = max(1, round(step)), max(1, round(tol))
    seen: list[dict[str, Any]] = []
    cache: dict[Any, bool] = {}
    j1_first: list[float | None] = []

    def norm(v: float) -> Any:  # noqa: ANN401
        # 0.6, not 0.6000000000000001, in the reports and as the key's value.
        return int(round(v)) if integer else float(f"{v:.12g}")

    def ok(v: Any) -> bool:  # noqa: ANN401
        if v in cache:
            return cache[v]
        if len(seen) >= max_points:
            raise ConfigError(f"--find-limit: no bracket within {max_points} points")
        try:
            p = point(v)
        except ConfigError as e:
            raise _Invalid(str(e)) from None
        if not j1_first:
            j1_first.append(p["indexes"]["J1_true"]["mean"])
        good = passes(p, j1_first[0])
        p = dict(p, value=v, passes=good)
        seen.append(p)
        cache[v] = good
        return good

    try:
        first = ok(start)
    except _Invalid as e:
        raise ConfigError(f"--find-limit: the first point {start!r} is not valid: {e}") from None
    if not first:
        return {"found": True, "limit": start, "bracket": [None, start], "points": seen,
                "note": "the first point fails"}
    lo, hi = start, None
    hi_invalid = False  # the upper end of the bracket is a value the configuration refuses
    d = step
    while hi is None:
        v = lo + d
        if upper is not None and v >= upper:
            v = upper
        v = norm(v)
        try:
            good = ok(v)
        except _Invalid:
            hi, hi_invalid = v, True
            break
        if good:
            lo = v
            if upper is not None and v >= upper:
                return {"found": False, "limit": None, "bracket": [lo, None], "points": seen,
                        "note": f"every value up to --upper {upper} passes"}
            d *= 2
        else:
            hi = v
    # Bisect; past the end of the valid range, also for that end.
    while hi - lo > tol:
        mid = norm((lo + hi) / 2) if not integer else (lo + hi) // 2
        if mid in (lo, hi):
            break
        try:
            good = ok(mid)
        except _Invalid:
            hi, hi_invalid = mid, True
            continue
        if good:
            lo = mid
        else:
            hi, hi_invalid = mid, False
    if hi_invalid:
        return {"found": False, "limit": None, "bracket": [lo, None], "points": seen,
                "note": f"every valid value up to {lo} passes ({hi} is not a valid value)"}
    return {"found": True, "limit": hi, "bracket": [lo, hi], "points": seen}


def point_stats(runs: list[dict[str, Any]], keys: tuple[str, ...]) -> dict[str, Any]:
    """One point as soak.json has it: runs, completion, mean and interval per index."""
    return {
        "runs": len(runs),
        "completed": sum(1 for r in runs if r.get("completed")) / len(runs) if runs else None,
        "indexes": {k: interval([_num(r.get(k)) for r in runs]) for k in keys},
    }


def _num(v: Any) -> float:  # noqa: ANN401
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def render_md(res: dict[str, Any]) -> str:
    """find_limit.md: the limit, its bracket, and every point in the order evaluated."""
    lo, hi = res["bracket"]
    if res["found"]:
        head = (f"**Limit of `{res['key']}`: {hi}** (bracket [{lo}, {hi}]: the last passing "
                "and the first failing value)")
    else:
        head = f"**No limit of `{res['key']}` found**: every value up to {lo} passes"
    lines = [
        f"# wsn-ugv soak --find-limit {res['key']}: scenario {res['scenario']}",
        "",
        head + ".",
        "",
        f"Criterion: completion >= {soak_pct(res)} % and a J1_true mean <= "
        f"{res['criteria']['J1_true_mean_at_most_times_first_point']:g}x the first point's "
        f"(the first point {res['start']}); seeds {res['seeds'][0]}-{res['seeds'][1]} per "
        f"point; expand from step {res['step']}, bisect to {res['tol']}."
        + (f" {res['note']}." if res.get("note") else ""),
        "",
        "| # | value | completed | J1_true | J3 | J4 | passes |",
        "|---|---|---|---|---|---|---|",
    ]

    def cell(iv: dict[str, Any], nd: int) -> str:
        if iv.get("mean") is None:
            return "n/a"
        return f"{iv['mean']:.{nd}f} [{iv['lo']:.{nd}f}, {iv['hi']:.{nd}f}]"

    for i, p in enumerate(res["points"]):
        ix = p["indexes"]
        c = p["completed"]
        lines.append(f"| {i + 1} | {p['value']} | {'n/a' if c is None else f'{c * 100:.0f} %'} "
                     f"| {cell(ix['J1_true'], 0)} | {cell(ix['J3'], 1)} | {cell(ix['J4'], 1)} "
                     f"| {'yes' if p['passes'] else 'no'} |")
    return "\n".join(lines) + "\n"


def soak_pct(res: dict[str, Any]) -> str:
    """The completion criterion in percent."""
    return f"{res['criteria']['completion_at_least'] * 100:.0f}"
