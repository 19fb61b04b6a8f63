"""`wsn-ugv soak`: the packet-disorder limits of the loop, mapped in virtual time (issue 9).

One or two axes (a dotted configuration key, or the shortcuts ``delay_mean`` and ``loss``)
make a grid; every grid point runs R seeds in virtual time, in parallel. DIR receives
``soak.csv`` (one row per run), ``soak.json`` (per point: mean and 95 % t-interval of
every index, the completion fraction; the ``limit`` of each axis), ``soak.png`` and
``soak.md``. ``--wall K`` runs K points again on the wall clock through the real proxy
(the demo) and says whether their J1, J2 and J4 fall inside the virtual range there.

This module is the command (its flags and its run); each job is its own module:
:mod:`~wsn_ugv.app.soak.grid` (the axes, the runs, the rows),
:mod:`~wsn_ugv.app.soak.resume` (soak.csv streamed and resumed),
:mod:`~wsn_ugv.app.soak.limits` (soak.json's statistics and the limits),
:mod:`~wsn_ugv.app.soak.reports` (soak.png, soak.md), :mod:`~wsn_ugv.app.soak.wall` (the
wall-clock spot checks) and :mod:`~wsn_ugv.app.soak.search` (``--find-limit``).
"""

from __future__ import annotations

import argparse
import itertools
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from common.config import ConfigError, load_config, resolve_scenario
from common.plugins import PluginError
from common.stats import clean
from wsn_io.args import add_config_argument, config_flags
from wsn_io.files import write_json_atomic
from wsn_ugv.app.execution import Backend, ExecutionError, add_scheduler_argument
from wsn_ugv.app.soak.grid import (
    DEFAULT_AXIS,
    Axis,
    check_axes,
    csv_header,
    grid_points,
    parse_axis,
    plan,
    run_key,
    run_sweep,
)
from wsn_ugv.app.soak.limits import aggregate_sweep
from wsn_ugv.app.soak.reports import plot, render_md
from wsn_ugv.app.soak.resume import (
    ResumeError,
    RowStream,
    check_identity,
    read_resume,
    sweep_identity,
    write_csv,
)
from wsn_ugv.app.soak.search import run_find_limit_command
from wsn_ugv.app.soak.wall import WALL_SEEDS, run_wall

__all__ = ["DEFAULT_SEEDS", "add_arguments", "run"]

DEFAULT_SEEDS = 10


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``wsn-ugv soak``."""
    p.add_argument("--scenario", default="e", help="scenario (default e)")
    p.add_argument(
        "--axis",
        action="append",
        default=None,
        metavar="KEY=V1,V2,...",
        help="a dotted configuration key (e.g. network.ca.loss=0,0.3,0.6) or delay_mean=... "
        "(phi = V - eta both ways, no cap) or loss=... (both ways); two make a grid "
        f"(default {DEFAULT_AXIS})",
    )
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS,
                   help=f"seeds 1..R per grid point (default {DEFAULT_SEEDS})")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: cores)")
    add_config_argument(p)
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default runs/soak-<time>-<scenario>)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write soak.json here")
    p.add_argument("--wall", type=int, default=0, metavar="K",
                   help=f"run K grid points again on the wall clock ({WALL_SEEDS} seeds each)")
    p.add_argument("--port-base", type=int, default=47100, metavar="N",
                   help="ports N..N+4 on 127.0.0.1 for --wall (default 47100)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep whose soak.csv is in --out: run only the rows "
                   "not there yet (the grid, seeds and configuration must be the same)")
    p.add_argument("--overwrite", action="store_true",
                   help="start the sweep anew in --out, replacing its soak.csv (without this "
                   "or --resume, an existing soak.csv is an error: its rows may be hours of "
                   "runs)")
    add_scheduler_argument(p)
    g = p.add_argument_group("--find-limit (search one axis instead of a grid)")
    g.add_argument("--find-limit", default=None, metavar="KEY",
                   help="expand then bisect along KEY (delay_mean, loss or a dotted key) for "
                   "the first value that fails the criterion; find_limit.json and .md")
    g.add_argument("--from", dest="start", default=None, metavar="V",
                   help="the first point (default: the scenario's own value)")
    g.add_argument("--step", type=float, default=None,
                   help="the first expansion step, doubled each time (delay_mean 0.2, loss 0.1)")
    g.add_argument("--upper", type=float, default=None,
                   help="the largest value tried (delay_mean 20, loss 0.95; else none)")
    g.add_argument("--tol", type=float, default=None,
                   help="bisect until the bracket is this narrow (default step / 8)")


def run(args: argparse.Namespace) -> int:
    """``wsn-ugv soak``: the grid in virtual time, its reports, and the wall-clock check."""

    if args.find_limit is not None:
        return run_find_limit_command(args)
    try:
        axes = [parse_axis(a) for a in (args.axis or [DEFAULT_AXIS])]
        if args.seeds < 1:
            raise ConfigError("--seeds must be >= 1")
        if args.scheduler is not None and args.jobs is not None:
            raise ConfigError("--jobs is for local runs: with --scheduler the cluster's "
                              "workers run them")
        cfg = load_config(args.config)
        resolve_scenario(cfg, args.scenario)
        check_axes(cfg, args.scenario, axes)
    except ConfigError as e:
        print(f"soak: error: {e}", file=sys.stderr)
        return 2
    out = (
        Path(args.out)
        if args.out
        else Path("runs") / f"soak-{time.strftime('%Y%m%d-%H%M%S')}-{args.scenario}"
    )
    csv_path, side = out / "soak.csv", out / "soak.sweep.json"
    resume_cmd = shlex.join([
        "wsn-ugv", "soak", "--scenario", args.scenario,
        *itertools.chain.from_iterable(("--axis", a) for a in (args.axis or [DEFAULT_AXIS])),
        "--seeds", str(args.seeds), *config_flags(args.config),
        "--out", str(out), *(["--scheduler", args.scheduler] if args.scheduler else []),
        "--resume"])
    try:
        ident = sweep_identity(args.config, args.scenario, axes, args.seeds)
        kept: dict[tuple[str, ...], dict[str, Any]] = {}
        if args.resume and args.overwrite:
            raise ResumeError("--resume continues a sweep and --overwrite replaces it: "
                              "give one")
        if csv_path.exists() and args.overwrite:
            csv_path.unlink()
            side.unlink(missing_ok=True)
        if csv_path.exists():
            if not args.resume:
                raise ResumeError(f"{csv_path} exists: --resume continues that sweep (or "
                                  "rewrites the reports of a finished one), --overwrite "
                                  "starts it anew; or choose another --out")
            check_identity(side, ident)
            kept, whole, notes = read_resume(csv_path, axes, args.seeds)
            for note in notes:
                print(f"soak: {note}", file=sys.stderr)
            with open(csv_path, "r+b") as f:
                f.truncate(whole)
        append = bool(kept) or (csv_path.exists() and csv_path.stat().st_size > 0)
    except ConfigError as e:
        print(f"soak: error: {e}", file=sys.stderr)
        return 2
    try:
        # Connected (and the workers checked) before anything is written.
        backend = Backend(args.scheduler, args.jobs).__enter__()
    except ExecutionError as e:
        print(f"soak: error: {e}", file=sys.stderr)
        return 1
    try:
        return _sweep(args, axes, out, ident, kept, append, resume_cmd, backend)
    finally:
        backend.close()


def _sweep(
    args: argparse.Namespace,
    axes: list[Axis],
    out: Path,
    ident: dict[str, Any],
    kept: dict[tuple[str, ...], dict[str, Any]],
    append: bool,
    resume_cmd: str,
    backend: Any,
) -> int:
    """The runs not in ``kept``, streamed to soak.csv; then the finished sweep's reports."""
    from tqdm import tqdm

    csv_path, side = out / "soak.csv", out / "soak.sweep.json"
    made = [p for p in (out, side, csv_path) if not p.exists()]  # what this call creates
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(side, ident)
    n = len(grid_points(axes)) * args.seeds
    if kept:
        print(f"soak: resuming {csv_path}: {len(kept)} of {n} runs there, "
              f"{n - len(kept)} to run", file=sys.stderr)
    bar = tqdm(total=n, initial=len(kept), desc="soak", unit="run", file=sys.stderr,
               disable=args.quiet)
    t0 = time.monotonic()
    stream = RowStream(csv_path, csv_header(axes), append=append)
    new: list[dict[str, Any]] = []

    def on_row(row: dict[str, Any]) -> None:
        stream.write(row)
        new.append(row)
        bar.update(1)

    try:
        run_sweep(args.config, args.scenario, axes, args.seeds, None, None, None,
                 frozenset(kept), on_row, backend)
    except (ConfigError, PluginError) as e:
        # A point's plug-in that cannot be built: nothing ran, so nothing of this call is
        # left behind to refuse the corrected command ("exists: --resume ...").
        bar.close()
        stream.close()
        if not new:
            for p in reversed(made):
                if p.is_dir():
                    if not any(p.iterdir()):
                        p.rmdir()
                else:
                    p.unlink(missing_ok=True)
        print(f"soak: configuration error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExecutionError) as e:
        bar.close()
        why = "interrupted" if isinstance(e, KeyboardInterrupt) else f"error: {e}"
        print(f"soak: {why}\nsoak: {len(kept) + len(new)} of {n} runs are in {csv_path}; "
              f"this continues the sweep:\n  {resume_cmd}", file=sys.stderr)
        return 130 if isinstance(e, KeyboardInterrupt) else 1
    finally:
        stream.close()
    bar.close()
    by_key = dict(kept)
    for r in new:
        by_key[run_key(axes, tuple(r[a.key] for a in axes), r["seed"])] = r
    rows = [by_key[run_key(axes, r.values, r.seed)]
            for r in plan(args.config, args.scenario, axes, args.seeds)]
    # The finished file in grid order: the same bytes however the runs were spread.
    write_csv(csv_path, rows)
    result = aggregate_sweep(axes, rows, args.scenario, args.seeds)
    result["time_s"] = time.monotonic() - t0
    result["provenance"] = ident["provenance"]
    result["command"] = "wsn-ugv soak " + " ".join(
        [f"--scenario {args.scenario}", *(f"--axis {a}" for a in (args.axis or [DEFAULT_AXIS])),
         f"--seeds {args.seeds}"]
    )
    if args.wall > 0:
        result["wall"] = clean(
            run_wall(args.config, args.scenario, axes, result, args.wall, args.seeds, out,
                     args.port_base)
        )
    write_json_atomic(out / "soak.json", result)
    if args.json:
        write_json_atomic(args.json, result)
    plot(result, rows, out / "soak.png")
    (out / "soak.md").write_text(render_md(result))
    print(render_md(result))
    print(f"soak: {n} runs in {result['time_s']:.0f} s; outputs in {out}", file=sys.stderr)
    return 0
