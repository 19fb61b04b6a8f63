"""`wsn-ugv soak`: the packet-disorder limits of the loop, mapped in virtual time (issue 9).

One or two axes (a dotted configuration key, or the shortcuts ``delay_mean`` and ``loss``)
make a grid; every grid point runs R seeds in virtual time, in parallel. DIR receives
``soak.csv`` (one row per run), ``soak.json`` (per point: mean and 95 % t-interval of
every index, the completion fraction; the ``limit`` of each axis), ``soak.png`` and
``soak.md``. ``--wall K`` runs K points again on the wall clock through the real proxy
(the demo) and says whether their J1, J2 and J4 fall inside the virtual range there.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import shlex
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.config import ConfigError, dump_toml, load_config, resolve_scenario, with_overrides
from common.stats import clean, interval
from wsn_io.files import write_json_atomic
from wsn_ugv.app.execution import Backend, ExecutionError, add_scheduler_argument

SHORTCUTS = ("delay_mean", "loss")
# "No cap" for the delay_mean shortcut: the configuration wants a finite cap > eta, and a
# cap of 1000 s truncates nothing (P[tau > 1000 s] = exp(-1000 / phi) = 0 for any phi here).
NO_CAP_S = 1000.0
DEFAULT_AXIS = "delay_mean=0.04,0.12,0.2,0.28,0.36,0.44,0.52,0.6"  # 0.04 to 0.6 s, 8 steps
DEFAULT_SEEDS = 10
INDEXES = ("J1", "J2", "J3", "J4", "J1_true", "J2_true")
EXTRA = ("max_path_error_m", "late_fraction", "dry_slots", "safe_stops")
COMPLETION_LIMIT = 0.95  # a point passes with at least this completion fraction ...
J1_LIMIT = 2.0  # ... and a J1_true mean at most this times the first point's
WALL_SEEDS = 2  # seeds per wall-clock point (the issue says 1-3)
WALL_INDEXES = ("J1", "J2", "J4")


@dataclass(frozen=True)
class Axis:
    """One axis of the grid: a dotted configuration key or a shortcut, and its values."""

    key: str
    values: tuple[Any, ...]

    @property
    def label(self) -> str:
        """The axis as a plot label."""
        if self.key == "delay_mean":
            return "mean one-way delay eta + phi, both directions (s; no cap)"
        if self.key == "loss":
            return "loss probability, both directions"
        return self.key


def parse_value(text: str) -> Any:
    """One axis value: a TOML scalar (number, true/false, quoted string) or a bare string."""
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_axis(text: str) -> Axis:
    """``KEY=V1,V2,...`` as an :class:`Axis` (the values are checked by :func:`check_axes`)."""
    key, sep, vals = text.partition("=")
    key = key.strip()
    if not sep or not key or not vals.strip():
        raise ConfigError(f"--axis {text!r}: expected KEY=V1,V2,... (e.g. loss=0,0.3,0.6)")
    values = tuple(parse_value(v) for v in vals.split(","))
    if key in SHORTCUTS:
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"--axis {key}: {v!r} is not a number")
        values = tuple(float(v) for v in values)
    return Axis(key, values)


def axis_overrides(cfg: dict[str, Any], scenario: str, key: str, value: Any) -> dict[str, Any]:
    """The dotted configuration keys that one axis value sets.

    ``delay_mean=V``: in both directions phi = V - eta (eta as configured for the scenario;
    the mean of eq. (2) is eta + phi) and no cap; ``loss=V``: the loss of eqs. (3)-(4) in
    both directions; any other key is itself.
    """
    if key == "delay_mean":
        net = resolve_scenario(cfg, scenario).cfg["network"]
        out: dict[str, Any] = {}
        for d in ("sc", "ca"):
            eta = net[d]["eta"]
            if value < eta:
                raise ConfigError(
                    f"--axis delay_mean: {value} is below network.{d}.eta = {eta} "
                    "(the mean one-way delay is eta + phi, phi >= 0)"
                )
            out[f"network.{d}.phi"] = value - eta
            out[f"network.{d}.cap"] = NO_CAP_S
        return out
    if key == "loss":
        return {"network.sc.loss": value, "network.ca.loss": value}
    return {key: value}


def point_overrides(
    cfg: dict[str, Any], scenario: str, axes: list[Axis], values: tuple[Any, ...]
) -> dict[str, Any]:
    """The dotted keys a grid point sets (every axis at its value)."""
    out: dict[str, Any] = {}
    for ax, v in zip(axes, values, strict=True):
        out.update(axis_overrides(cfg, scenario, ax.key, v))
    return out


def check_axes(cfg: dict[str, Any], scenario: str, axes: list[Axis]) -> None:
    """Every axis value makes a valid configuration; else a ConfigError naming key and value."""
    if len(axes) > 2:
        raise ConfigError(f"at most two --axis make a grid (got {len(axes)})")
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--axis {keys[0]} is given twice")
    touched: list[set[str]] = []
    for ax in axes:
        if not ax.values:
            raise ConfigError(f"--axis {ax.key}: no values")
        sets: set[str] = set()
        for v in ax.values:
            over = axis_overrides(cfg, scenario, ax.key, v)
            try:
                with_overrides(cfg, scenario, over)
            except ConfigError as e:
                raise ConfigError(f"--axis {ax.key}={v!r}: {e}") from None
            sets |= set(over)
        touched.append(sets)
    if len(touched) == 2 and touched[0] & touched[1]:
        raise ConfigError(
            f"--axis {keys[0]} and --axis {keys[1]} both set {sorted(touched[0] & touched[1])}"
        )


def grid(axes: list[Axis]) -> list[tuple[Any, ...]]:
    """The grid points, the first axis varying slowest."""
    return list(itertools.product(*(a.values for a in axes)))


# -- the virtual runs ------------------------------------------------------------------
_SYSTEMS: dict[tuple[Any, ...], Any] = {}

#: The columns of soak.csv after the axes, in order (:func:`run_row`).
ROW_FIELDS = (
    "seed", *INDEXES, "completed", "max_path_error_m", "safe_stops", "dry_slots",
    "sc_dropped", "sc_duplicated", "sc_reordered", "ca_dropped", "ca_duplicated",
    "ca_reordered", "late_fraction",
)
FLOAT_FIELDS = frozenset((*INDEXES, "max_path_error_m", "late_fraction"))
BOOL_FIELDS = frozenset(("completed",))


def _one_run(job: tuple[str | None, str, tuple[tuple[str, Any], ...], int]) -> dict[str, Any]:
    """One seed of one grid point in virtual time (where the execution backend runs it);
    the run's summary. The configuration comes as its TOML text (a worker on another
    machine has no file of ours)."""
    from common.system import build_system
    from wsn_ugv.app.execution import kept
    from wsn_ugv.app.sim import VirtualRunner

    config_text, scenario, over, seed = job

    def make() -> Any:
        cfg = with_overrides(load_config(text=config_text, source="--config"), scenario,
                             dict(over))
        return build_system(resolve_scenario(cfg, scenario))

    system = kept(_SYSTEMS, (config_text, scenario, over), make)
    # Rings, not every record: a soak point may be a long run (run.laps).
    return VirtualRunner(system, seed, keep_records=False).run().summary()


def run_row(axes: list[Axis], values: tuple[Any, ...], summary: dict[str, Any]) -> dict[str, Any]:
    """The soak.csv row of one run; fields a branch may not have yet read as 0."""
    row: dict[str, Any] = {a.key: v for a, v in zip(axes, values, strict=True)}
    row["seed"] = summary["seed"]
    for k in INDEXES:
        row[k] = summary.get(k)
    row["completed"] = bool(summary.get("completed"))
    row["max_path_error_m"] = summary.get("max_path_error_m")
    row["safe_stops"] = summary.get("safe_stops", 0)
    row["dry_slots"] = summary.get("dry_slots", 0)
    packets = summary.get("packets", {})
    for d in ("sc", "ca"):
        p = packets.get(d, {})
        for k in ("dropped", "duplicated", "reordered"):
            row[f"{d}_{k}"] = p.get(k, 0)
    row["late_fraction"] = summary.get("late_fraction")
    return row


@dataclass(frozen=True)
class Run:
    """One run of the sweep: its grid point (index and values), seed and backend job."""

    point: int
    values: tuple[Any, ...]
    seed: int
    job: tuple[Any, ...]


def plan(
    config: str | None, scenario: str, axes: list[Axis], seeds: int
) -> list[Run]:
    """Every grid point x seeds 1..R, in grid order (the first axis slowest, then seed)."""
    from common.config import read_config_text

    text = read_config_text(config)
    cfg = load_config(text=text, source=config)
    check_axes(cfg, scenario, axes)
    runs = []
    for p, vals in enumerate(grid(axes)):
        over = tuple(sorted(point_overrides(cfg, scenario, axes, vals).items()))
        for seed in range(1, seeds + 1):
            runs.append(Run(p, vals, seed, (text, scenario, over, seed)))
    return runs


def run_grid(
    config: str | None,
    scenario: str,
    axes: list[Axis],
    seeds: int,
    jobs: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    scheduler: str | None = None,
    skip: frozenset[tuple[str, ...]] = frozenset(),
    on_row: Callable[[dict[str, Any]], None] | None = None,
    backend: Any = None,
) -> list[dict[str, Any]]:
    """The runs of the grid not in ``skip`` (their :func:`run_key`), through the execution
    backend (an open ``backend``, or one made of ``jobs`` and ``scheduler``: local
    processes or the Dask cluster there); ``on_row`` gets each soak.csv row as its run
    finishes. Returns the new rows in grid order."""
    from contextlib import nullcontext

    from wsn_ugv.app.execution import Backend

    todo = [r for r in plan(config, scenario, axes, seeds)
            if run_key(axes, r.values, r.seed) not in skip]
    got: dict[int, dict[str, Any]] = {}
    with nullcontext(backend) if backend is not None else Backend(scheduler, jobs) as backend:
        for done, (i, summary) in enumerate(
            backend.map_unordered(_one_run, [r.job for r in todo]), 1
        ):
            row = run_row(axes, todo[i].values, summary)
            got[i] = row
            if on_row:
                on_row(row)
            if progress:
                progress(done, len(todo))
    return [got[i] for i in sorted(got)]


# -- soak.csv: streamed, resumed ------------------------------------------------------------
def csv_text(v: Any) -> str:
    """A soak.csv cell: None as empty, floats in their shortest exact form (read back to
    the same bits), everything else as str()."""
    return "" if v is None else str(v)


def run_key(axes: list[Axis], values: tuple[Any, ...], seed: int) -> tuple[str, ...]:
    """A run's identity in soak.csv: its axis values and seed, as the file writes them."""
    return (*(csv_text(v) for v in values), str(seed))


def csv_header(axes: list[Axis]) -> list[str]:
    """The columns of soak.csv: the axes, then :data:`ROW_FIELDS`."""
    return [a.key for a in axes] + list(ROW_FIELDS)


def csv_line(row: dict[str, Any], header: list[str]) -> str:
    """One row as a CSV line, with its line end."""
    import csv
    import io

    buf = io.StringIO()
    csv.writer(buf).writerow([csv_text(row[k]) for k in header])
    return buf.getvalue()


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """soak.csv: one row per run, all at once and atomically (the finished sweep)."""
    from wsn_io.files import write_bytes_atomic

    header = list(rows[0])
    text = csv_line({k: k for k in header}, header) + "".join(csv_line(r, header) for r in rows)
    write_bytes_atomic(path, text.encode())


class RowStream:
    """soak.csv as the runs finish: each row one write, flushed to the OS at once, so a
    process killed at any moment leaves whole rows (a host crash may leave a torn last
    line: :func:`read_resume` drops it)."""

    def __init__(self, path: Path, header: list[str], append: bool) -> None:
        self.header = header
        self._f = open(path, "a" if append else "w", newline="")  # noqa: SIM115
        if not append:
            self.write({k: k for k in header})

    def write(self, row: dict[str, Any]) -> None:
        """Append one row."""
        self._f.write(csv_line(row, self.header))
        self._f.flush()

    def close(self) -> None:
        """Flush to the disk and close."""
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()


class ResumeError(ConfigError):
    """A soak.csv that --resume cannot continue; the message says where and why."""


def _parse_cell(name: str, text: str, where: str) -> Any:
    if text == "":
        return None
    if name in BOOL_FIELDS:
        if text not in ("True", "False"):
            raise ResumeError(f"{where}, column {name}: {text!r} is not True or False")
        return text == "True"
    try:
        return float(text) if name in FLOAT_FIELDS else int(text)
    except ValueError:
        raise ResumeError(f"{where}, column {name}: {text!r} is not a number") from None


def read_resume(
    path: Path, axes: list[Axis], seeds: int
) -> tuple[dict[tuple[str, ...], dict[str, Any]], int, list[str]]:
    """The rows of an interrupted soak.csv, checked against this sweep's grid: every row
    has the columns of :func:`csv_header`, axis values on the grid, a seed in 1..R,
    numbers where numbers belong, and is the only row of its run. Returns the rows by
    :func:`run_key`, the byte length of the file's whole lines (a torn last line, with
    no line end, is not kept: its run runs again) and notes for the user. A violation
    is a :class:`ResumeError` naming the line."""
    import csv

    data = path.read_bytes()
    notes = []
    keep = len(data)
    if data and not data.endswith(b"\n"):
        keep = data.rfind(b"\n") + 1
        notes.append(f"{path}: dropped a torn last line ({len(data) - keep} bytes without a "
                     "line end); its run runs again")
    lines = data[:keep].decode().splitlines(keepends=True)
    header = csv_header(axes)
    if not lines:
        return {}, 0, notes
    got = next(csv.reader([lines[0]]))
    if got != header:
        raise ResumeError(f"{path}: its columns are {','.join(got)}; this sweep writes "
                          f"{','.join(header)}")
    on_grid = [{csv_text(v): v for v in a.values} for a in axes]
    rows: dict[tuple[str, ...], dict[str, Any]] = {}
    first_line: dict[tuple[str, ...], int] = {}
    for n, fields in enumerate(csv.reader(lines[1:]), start=2):
        where = f"{path} line {n}"
        if len(fields) != len(header):
            raise ResumeError(f"{where}: {len(fields)} fields, expected {len(header)}")
        row: dict[str, Any] = {}
        for a, text, vals in zip(axes, fields, on_grid, strict=False):
            if text not in vals:
                raise ResumeError(f"{where}: {a.key}={text} is not on this sweep's axis "
                                  f"({','.join(vals)})")
            row[a.key] = vals[text]
        for name, text in zip(header[len(axes):], fields[len(axes):], strict=True):
            row[name] = _parse_cell(name, text, where)
        if row["seed"] is None or not 1 <= row["seed"] <= seeds:
            raise ResumeError(f"{where}: seed {fields[len(axes)]!r} is not in 1..{seeds}")
        key = tuple(fields[: len(axes) + 1])
        if key in rows:
            raise ResumeError(f"{where} repeats the run of line {first_line[key]} ("
                              + ", ".join(f"{k}={v}" for k, v in zip(header, key,
                                                                     strict=False)) + ")")
        rows[key] = row
        first_line[key] = n
    return rows, keep, notes


def sweep_identity(
    config: str | None, scenario: str, axes: list[Axis], seeds: int
) -> dict[str, Any]:
    """What makes a soak.csv's rows this sweep's (soak.sweep.json beside it): the
    scenario, the axes, the seeds, the merged configuration's digest and the build that
    computes the runs (:func:`wsn_ugv.app.execution.fingerprint`)."""
    from wsn_ugv.app.execution import digest, fingerprint

    return {
        "scenario": scenario,
        "axes": [{"key": a.key, "values": [csv_text(v) for v in a.values]} for a in axes],
        "seeds": seeds,
        "columns": csv_header(axes),
        "config_sha256": digest(load_config(config)),
        "build_sha256": digest(fingerprint()),
    }


IDENTITY_WHAT = {
    "scenario": "the scenario",
    "axes": "the axes",
    "seeds": "the seeds per point",
    "columns": "the columns",
    "config_sha256": "the configuration (--config, merged over the defaults)",
    "build_sha256": "the build of wsn-ugv or its numerical environment",
}


def check_identity(side: Path, want: dict[str, Any]) -> None:
    """A ResumeError unless soak.sweep.json says the rows are this sweep's."""
    try:
        have = json.loads(side.read_text())
    except FileNotFoundError:
        raise ResumeError(f"{side} is missing: nothing says which sweep made the soak.csv "
                          "beside it; choose another --out") from None
    except json.JSONDecodeError as e:
        raise ResumeError(f"{side}: not valid JSON ({e})") from None
    diff = [k for k in IDENTITY_WHAT if have.get(k) != want[k]]
    if diff:
        detail = "; ".join(
            f"{IDENTITY_WHAT[k]}: there {_brief(have.get(k))}, here {_brief(want[k])}"
            for k in diff)
        raise ResumeError(f"{side.parent / 'soak.csv'} was made by another sweep ({detail}); "
                          "its rows would be mixed with this one's: choose another --out")


def _brief(v: Any) -> str:
    if isinstance(v, str) and len(v) == 64:
        return v[:12]
    if isinstance(v, list) and v and isinstance(v[0], dict):
        return " ".join(f"{a.get('key')}={','.join(a.get('values', []))}" for a in v)
    return json.dumps(v)


def run_jobs(
    config: str | None,
    scenario: str,
    jobs: list[tuple[dict[str, Any], int]],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    backend: Any = None,  # noqa: ANN401 - an open wsn_ugv.app.execution.Backend
    scheduler: str | None = None,
) -> list[dict[str, Any]]:
    """The run summaries of ``(overrides, seed)`` jobs of one scenario in virtual time, in
    job order: the one evaluation path of ``soak --find-limit`` and ``tune``, through the
    execution backend (an open ``backend``, kept across a caller's batches so its workers
    keep the systems they built; or one made of ``workers`` and ``scheduler``)."""
    from contextlib import nullcontext

    from common.config import read_config_text
    from wsn_ugv.app.execution import Backend, in_order

    text = read_config_text(config)
    work = [(text, scenario, tuple(sorted(over.items())), seed) for over, seed in jobs]
    if not work:
        return []

    with nullcontext(backend) if backend is not None else Backend(scheduler, workers) as b:
        return in_order(b.map_unordered(_one_run, work), len(work), progress)


# -- the statistics -------------------------------------------------------------------------
def aggregate(
    axes: list[Axis], rows: list[dict[str, Any]], scenario: str, seeds: int
) -> dict[str, Any]:
    """soak.json: per grid point the mean and 95 % interval of every index, the completion
    fraction and the run-by-run range; the ``limit`` of each axis."""
    points = []
    for vals in grid(axes):
        rs = [r for r in rows if all(r[a.key] == v for a, v in zip(axes, vals, strict=True))]
        pt: dict[str, Any] = {
            "values": {a.key: v for a, v in zip(axes, vals, strict=True)},
            "runs": len(rs),
            "completed": sum(r["completed"] for r in rs) / len(rs) if rs else None,
        }
        pt["indexes"] = {k: interval([r[k] for r in rs]) for k in INDEXES + EXTRA}
        pt["range"] = {k: _range([r[k] for r in rs]) for k in INDEXES}
        points.append(pt)
    out = {
        "scenario": scenario,
        "seeds": [1, seeds],
        "axes": [{"key": a.key, "values": list(a.values)} for a in axes],
        "units": {"J1": "mm", "J2": "mm", "J3": "s", "J4": "%", "max_path_error_m": "m"},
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


# -- the reports ---------------------------------------------------------------------------
def plot(result: dict[str, Any], rows: list[dict[str, Any]], path: Path) -> None:
    """soak.png: J1_true (mean, 95 % band, every run) and the completion against one axis;
    with two axes a heat map of the J1_true mean, each cell with its completion."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    axes = [Axis(a["key"], tuple(a["values"])) for a in result["axes"]]
    pts = result["points"]
    title = f"wsn-ugv soak: scenario {result['scenario']}, {result['seeds'][1]} seeds per point"
    if len(axes) == 1:
        ax0 = axes[0]
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in ax0.values)
        x = np.array(ax0.values, dtype=float) if numeric else np.arange(len(ax0.values))
        m = np.array([_nan(p["indexes"]["J1_true"]["mean"]) for p in pts])
        lo = np.array([_nan(p["indexes"]["J1_true"]["lo"]) for p in pts])
        hi = np.array([_nan(p["indexes"]["J1_true"]["hi"]) for p in pts])
        comp = np.array([_nan(p["completed"]) * 100 for p in pts])
        fig, ax = plt.subplots(figsize=(8, 5.6), dpi=120)
        xs = [x[list(ax0.values).index(r[ax0.key])] for r in rows]
        ys = [_nan(r["J1_true"]) for r in rows]
        # On a log scale a t-interval reaching below every run (or below 0) says nothing:
        # the band stops at the lowest run of its point.
        low_run = np.array([np.nanmin([y for xx, y in zip(xs, ys, strict=True) if xx == xv]
                                      + [np.nan]) for xv in x])
        ax.fill_between(x, np.fmax(lo, low_run), hi, color="tab:blue", alpha=0.2,
                        label="95 % interval of the mean (to the lowest run at most)")
        cs = ["tab:blue" if r["completed"] else "tab:red" for r in rows]
        ax.scatter(xs, ys, s=10, c=cs, alpha=0.5, zorder=2,
                   label="one run (red: not completed)")
        ax.plot(x, m, "o-", color="tab:blue", zorder=3, label="J1_true mean")
        # A few runs that drive off dominate the mean; the median shows the typical run.
        med = [np.nanmedian([y for xx, y in zip(xs, ys, strict=True) if xx == xv] + [np.nan])
               for xv in x]
        ax.plot(x, med, "^:", color="tab:purple", ms=4, zorder=3, label="J1_true median")
        _plot_wall(ax, result.get("wall"), ax0, x)
        base = m[0]
        if np.isfinite(base):
            ax.axhline(J1_LIMIT * base, color="tab:blue", ls=":", lw=1,
                       label=f"{J1_LIMIT:g} x the first point")
        lim = result["limit"].get(ax0.key)
        if lim is not None and numeric:
            ax.axvline(float(lim), color="k", ls="--", lw=1, label=f"limit {lim:g}")
        if ax0.key == "delay_mean":
            # The mean round trip (1) is about twice the one-way mean: it reaches NT here.
            nt = 0.2
            ax.axvline(nt / 2, color="0.5", ls="-.", lw=1, label="mean round trip = NT")
        ax.set_yscale("log")
        if np.isfinite(base):
            # The 2x line below the top, clear of the completion curve at 100 %.
            bottom, top = ax.get_ylim()
            ax.set_ylim(bottom, max(top, 1.6 * J1_LIMIT * base))
        ax.set_xlabel(ax0.label)
        ax.set_ylabel("J1_true (mm, log scale)")
        if not numeric:
            ax.set_xticks(x, [str(v) for v in ax0.values])
        elif len(x) <= 12:
            ax.set_xticks(x, [f"{v:g}" for v in ax0.values])
        ax2 = ax.twinx()
        ax2.plot(x, comp, "s--", color="tab:green", label="completed (%)")
        ax2.set_ylim(-5, 105)
        ax2.set_ylabel("completed (%)", color="tab:green")
        ax2.tick_params(axis="y", colors="tab:green")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        fig.legend(h1 + h2, l1 + l2, loc="lower center", ncol=3, fontsize=8, frameon=False)
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="major", alpha=0.3)
    else:
        a0, a1 = axes
        grid_m = np.full((len(a1.values), len(a0.values)), np.nan)
        grid_c = np.full_like(grid_m, np.nan)
        for p in pts:
            i = list(a0.values).index(p["values"][a0.key])
            j = list(a1.values).index(p["values"][a1.key])
            grid_m[j, i] = _nan(p["indexes"]["J1_true"]["mean"])
            grid_c[j, i] = _nan(p["completed"])
        passing = dict(zip(
            [tuple(p["values"].values()) for p in pts], result["limit_detail"]["passing"],
            strict=True,
        ))
        fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
        im = ax.imshow(np.log10(grid_m), origin="lower", cmap="viridis", aspect="auto")
        cb = fig.colorbar(im, ax=ax)
        cb.set_label("log10 J1_true mean (mm)")
        for j in range(grid_m.shape[0]):
            for i in range(grid_m.shape[1]):
                if not np.isfinite(grid_m[j, i]):
                    continue
                # Dark text on the bright end of viridis, white on the dark end.
                light = im.norm(np.log10(grid_m[j, i])) > 0.6
                ok = passing[(a0.values[i], a1.values[j])]
                ax.text(i, j, f"{grid_m[j, i]:.0f}\n{grid_c[j, i] * 100:.0f} %"
                        + ("\npasses" if ok else ""),
                        ha="center", va="center", fontsize=7,
                        color="k" if light else "w", fontweight="bold" if ok else "normal")
                if ok:
                    ax.add_patch(plt.Rectangle((i - 0.5, j - 0.5), 1, 1, fill=False,
                                               ec="w", lw=2))
        ax.set_xticks(range(len(a0.values)), [f"{v:g}" if _num(v) else str(v)
                                              for v in a0.values])
        ax.set_yticks(range(len(a1.values)), [f"{v:g}" if _num(v) else str(v)
                                              for v in a1.values])
        ax.set_xlabel(a0.label)
        ax.set_ylabel(a1.label)
        ax.set_title(title + "\ncell: J1_true mean (mm), completed; framed: passes "
                     f"(>= {COMPLETION_LIMIT * 100:.0f} % completed, J1_true <= "
                     f"{J1_LIMIT:g}x the first point)", fontsize=9)
    fig.tight_layout(rect=(0, 0.1 if len(axes) == 1 else 0, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _nan(v: Any) -> float:
    return math.nan if v is None else float(v)


def render_md(result: dict[str, Any]) -> str:
    """soak.md: the grid as a table, the limits and the wall-clock check."""
    keys = [a["key"] for a in result["axes"]]
    lines = [
        f"# wsn-ugv soak: scenario {result['scenario']}",
        "",
        f"Seeds 1-{result['seeds'][1]} per point, virtual time"
        + (f", {result['time_s']:.0f} s" if result.get("time_s") else "")
        + ". Means with 95 % t-intervals; J1, J2 in mm (J1_true, J2_true on the true pose), "
        "J3 in s, J4 in %, the path error in m.",
        "",
    ]
    head = keys + ["completed", "J1_true", "J1", "J2_true", "J3", "J4", "max path err",
                   "late RTT"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))

    def cell(iv: dict[str, Any], nd: int) -> str:
        if iv["mean"] is None:
            return "n/a"
        return f"{iv['mean']:.{nd}f} [{iv['lo']:.{nd}f}, {iv['hi']:.{nd}f}]"

    for p in result["points"]:
        ix = p["indexes"]
        c = p["completed"]
        row = [str(p["values"][k]) for k in keys] + [
            "n/a" if c is None else f"{c * 100:.0f} %",
            cell(ix["J1_true"], 0),
            cell(ix["J1"], 0),
            cell(ix["J2_true"], 1),
            cell(ix["J3"], 1),
            cell(ix["J4"], 1),
            cell(ix["max_path_error_m"], 3),
            cell(ix["late_fraction"], 2),
        ]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "## Limit", ""]
    lines.append(
        f"The last value of each axis (the other at its first value) up to which every point "
        f"completes in >= {COMPLETION_LIMIT * 100:.0f} % of the runs with a J1_true mean <= "
        f"{J1_LIMIT:g}x that of the first point:"
    )
    lines.append("")
    for k, v in result["limit"].items():
        lines.append(f"- `{k}`: {'none (the first point fails)' if v is None else v}")
    wall = result.get("wall")
    if wall:
        lines += ["", "## Wall clock", "",
                  "The same points through the real proxy (`wsn-ugv demo`); inside = within "
                  "the range of the virtual runs at that point.", ""]
        lines.append("| point | seed | completed | J1 | J2 | J4 | inside | netem err p99 us | "
                     "host p99 us | ratio | host_limited |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for w in wall["points"]:
            name = ", ".join(f"{k}={v}" for k, v in w["values"].items())
            for r in w["runs"]:
                vals = [_fmt(r.get(k)) for k in WALL_INDEXES]
                off = r.get("outside_by_percent", {})
                ins = ", ".join(
                    f"{k} yes" if r["inside"].get(k)
                    else f"{k} NO" + (f" ({off[k]:+.1f} %)" if off.get(k) is not None else "")
                    for k in WALL_INDEXES
                )
                ratio = r.get("netem_added_error_over_host_p99")
                share = r.get("host_noise_share")
                limited = ("n/a" if r.get("host_limited") is None else
                           f"{'yes' if r['host_limited'] else 'no'} ({share:.1%} of the mean "
                           "delay)")
                lines.append(f"| {name} | {r['seed']} | {r.get('completed')} | "
                             + " | ".join(vals) + f" | {ins} | "
                             f"{_fmt(r.get('netem_added_error_p99_us'))} | "
                             f"{_fmt(r.get('host_netem_timer_p99_us'))} | "
                             f"{'n/a' if ratio is None else f'{ratio:.2f}'} | {limited} |")
        lines.append("")
        lines.append(f"All inside: {'yes' if wall['all_inside'] else 'no'}.")
        if wall.get("host_limited_runs"):
            lines.append(f"Host-limited runs (host timer p99 above its share of the mean "
                         f"delay): {wall['host_limited_runs']}; all inside or host-limited: "
                         f"{'yes' if wall['all_inside_or_host_limited'] else 'no'}.")
    return "\n".join(lines) + "\n"


def _plot_wall(ax: Any, wall: dict[str, Any] | None, ax0: Axis, x: Any) -> None:
    """The wall-clock runs' J1_true on the one-axis plot: filled diamonds, hollow when the
    run was host-limited (its host noise, not the emulator, may have moved it)."""
    if not wall:
        return
    vals = list(ax0.values)
    for limited in (False, True):
        pts = [(x[vals.index(w["values"][ax0.key])], r["J1_true"]) for w in wall["points"]
               for r in w["runs"] if r.get("J1_true") is not None
               and w["values"].get(ax0.key) in vals and bool(r.get("host_limited")) == limited]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(xs, ys, marker="D", s=36, zorder=4, edgecolors="tab:green",
                       facecolors="none" if limited else "tab:green",
                       label="wall clock, host-limited" if limited else "wall clock")


def _fmt(v: Any) -> str:
    return "n/a" if v is None else f"{v:.1f}"


# -- the wall clock ----------------------------------------------------------------------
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
    from wsn_ugv.app import demo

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
            opts = demo.DemoOptions(
                scenario=scenario, config=str(cfg_file), seed=seed, out=str(run_dir),
                port_base=port_base, rerun=["off"],
            )
            s: dict[str, Any] = {}
            for _attempt in range(2):
                # A process that did not start in time (a loaded machine) gets one retry.
                rc = demo.run_demo(opts)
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
                for key in WALL_INDEXES
            }
            runs.append(
                {
                    "seed": seed,
                    "exit_code": rc,
                    "completed": s.get("completed"),
                    **{key: s.get(key) for key in WALL_INDEXES},
                    "inside": inside,
                    # How far outside the range, in % of the nearer end (0 inside).
                    "outside_by_percent": {
                        key: _outside(s.get(key), rng.get(key)) for key in WALL_INDEXES
                    },
                    "folder": str(run_dir),
                    "J1_true": s.get("J1_true"),
                    **wall_host_fields(s),
                }
            )
        report.append(
            {
                "values": p["values"],
                "virtual_range": {key: p["range"][key] for key in WALL_INDEXES},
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


# -- the command ---------------------------------------------------------------------------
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
    p.add_argument("--config", default=None, help="TOML file merged over the defaults")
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
        "--seeds", str(args.seeds), *(["--config", args.config] if args.config else []),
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
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(side, ident)
    n = len(grid(axes)) * args.seeds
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
        run_grid(args.config, args.scenario, axes, args.seeds, None, None, None,
                 frozenset(kept), on_row, backend)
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
    result = aggregate(axes, rows, args.scenario, args.seeds)
    result["time_s"] = time.monotonic() - t0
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
    keys = INDEXES + ("max_path_error_m", "late_fraction")
    done = [0]
    backend = Backend(scheduler, workers).__enter__()

    def point(v: Any) -> dict[str, Any]:  # noqa: ANN401
        over = axis_overrides(cfg, scenario, key, v)
        with_overrides(cfg, scenario, over)  # a ConfigError for an invalid value
        runs = run_jobs(config, scenario, [(over, s) for s in range(1, seeds + 1)],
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
