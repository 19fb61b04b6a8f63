"""``wsn-ugv soak --find-limit KEY``: the search along one axis (expand, then bisect;
:mod:`wsn_ugv.app.find_limit`) run on the virtual runs of :mod:`wsn_ugv.app.batch`, and
its outputs find_limit.json and find_limit.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from common.config import ConfigError, load_config, resolve_scenario, with_overrides
from common.stats import clean
from wsn_io.files import write_json_atomic
from wsn_ugv.app import batch
from wsn_ugv.app.batch import parse_value
from wsn_ugv.app.execution import ExecutionError
from wsn_ugv.app.soak.grid import axis_overrides
from wsn_ugv.app.soak.limits import COMPLETION_LIMIT, J1_LIMIT, POINT_FIGURES, passes
from wsn_ugv.app.summary import by_name

__all__ = ["run_find_limit", "run_find_limit_command"]


def run_find_limit(
    config: str | None,
    cfg: dict[str, Any],
    scenario: str,
    key: str,
    seeds: int,
    start: Any | None,  # noqa: ANN401
    step: float | None,
    upper: float | None,
    tol: float | None,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """The search on the virtual runs (seeds 1..R per point, soak's run_jobs on one
    execution backend for the whole search: local processes or the Dask cluster at
    ``scheduler``); find_limit.json's content."""
    from wsn_ugv.app import find_limit as fl
    from wsn_ugv.app.execution import Backend

    x0 = fl.start_value(cfg, scenario, key) if start is None else start
    integer = isinstance(x0, int) and not isinstance(x0, bool)
    d_step, d_upper = fl.DEFAULTS.get(key, (None, None))
    step = step if step is not None else d_step
    if step is None:
        raise ConfigError(f"--find-limit {key}: give --step (no default for this key)")
    upper = upper if upper is not None else d_upper
    tol = tol if tol is not None else step / 8
    # The figures of a run's summary that soak shows (the packet counts live in "packets").
    keys = tuple(k for k in POINT_FIGURES if "summary" in by_name(k).outputs)
    done = [0]
    backend = Backend(scheduler, workers).__enter__()

    def point(v: Any) -> dict[str, Any]:  # noqa: ANN401
        over = axis_overrides(cfg, scenario, key, v)
        with_overrides(cfg, scenario, over)  # a ConfigError for an invalid value
        runs = batch.run_jobs(config, scenario, [(over, s) for s in range(1, seeds + 1)],
                        backend=backend)
        done[0] += 1
        if progress:
            progress(done[0])
        return fl.point_stats(runs, keys)

    try:
        res = fl.search(point, passes, x0, step, upper, tol, integer)
    finally:
        backend.close()
    res.update({
        "scenario": scenario,
        "key": key,
        "seeds": [1, seeds],
        "start": x0,
        "step": step,
        "upper": upper,
        "tol": tol,
        "criteria": {
            "completion_at_least": COMPLETION_LIMIT,
            "J1_true_mean_at_most_times_first_point": J1_LIMIT,
        },
    })
    return clean(res)


def run_find_limit_command(args: argparse.Namespace) -> int:
    """``wsn-ugv soak --find-limit KEY``: the search, find_limit.json and find_limit.md."""
    from tqdm import tqdm

    from wsn_ugv.app import find_limit as fl

    try:
        if args.axis:
            raise ConfigError("--find-limit searches one axis: give it no --axis")
        if args.wall:
            raise ConfigError("--find-limit has no --wall check")
        if args.seeds < 1:
            raise ConfigError("--seeds must be >= 1")
        cfg = load_config(args.config)
        resolve_scenario(cfg, args.scenario)
        start = None if args.start is None else parse_value(args.start)
        if start is not None and (isinstance(start, bool) or not isinstance(start, int | float)):
            raise ConfigError(f"--from {args.start!r} is not a number")
        for name in ("step", "upper", "tol"):
            v = getattr(args, name)
            if v is not None and not math.isfinite(v):
                raise ConfigError(f"--{name} must be finite")
        key = args.find_limit
        fl.start_value(cfg, args.scenario, key)  # an unknown or non-numeric key, early
        out = (Path(args.out) if args.out else Path("runs") /
               f"limit-{time.strftime('%Y%m%d-%H%M%S')}-{args.scenario}-{key}")
        bar = tqdm(desc="find-limit", unit="point", file=sys.stderr, disable=args.quiet)
        t0 = time.monotonic()
        res = run_find_limit(args.config, cfg, args.scenario, key, args.seeds, start,
                             args.step, args.upper, args.tol, args.jobs,
                             lambda n: bar.update(n - bar.n), args.scheduler)
        bar.close()
    except ConfigError as e:
        print(f"soak: error: {e}", file=sys.stderr)
        return 2
    except ExecutionError as e:
        print(f"soak: error: {e}", file=sys.stderr)
        return 1
    res["time_s"] = time.monotonic() - t0
    res["command"] = (f"wsn-ugv soak --scenario {args.scenario} --find-limit {key} "
                      f"--seeds {args.seeds}")
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "find_limit.json", res)
    if args.json:
        write_json_atomic(args.json, res)
    md = fl.render_md(res)
    (out / "find_limit.md").write_text(md)
    print(md)
    print(f"soak: {len(res['points'])} points in {res['time_s']:.0f} s; outputs in {out}",
          file=sys.stderr)
    return 0
