"""The grid of ``wsn-ugv soak``: its axes (a dotted configuration key or a shortcut, and
its values), the runs it makes (every point x seeds 1..R, in grid order), and each run's
row of soak.csv (:data:`ROW_FIELDS`: the seed, every figure of
:func:`wsn_ugv.app.summary.figures_for` ``("soak")``), through :mod:`wsn_ugv.app.batch`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from common.config import ConfigError, load_config, resolve_scenario, with_overrides
from wsn_ugv.app import batch
from wsn_ugv.app.batch import parse_value
from wsn_ugv.app.summary import figures_for

__all__ = [
    "BOOL_FIELDS", "DEFAULT_AXIS", "FLOAT_FIELDS", "NO_CAP_S", "ROW_FIELDS", "SHORTCUTS",
    "Axis", "Run", "axis_overrides", "check_axes", "csv_header", "csv_text", "grid_points",
    "parse_axis", "plan", "point_overrides", "run_key", "run_row", "run_sweep",
]

SHORTCUTS = ("delay_mean", "loss")
# "No cap" for the delay_mean shortcut: the configuration wants a finite cap > eta, and a
# cap of 1000 s truncates nothing (P[tau > 1000 s] = exp(-1000 / phi) = 0 for any phi here).
NO_CAP_S = 1000.0
DEFAULT_AXIS = "delay_mean=0.04,0.12,0.2,0.28,0.36,0.44,0.52,0.6"  # 0.04 to 0.6 s, 8 steps
#: The columns of soak.csv after the axes, in order (:func:`run_row`): the seed, then every
#: figure of the summary that soak shows.
ROW_FIELDS = ("seed", *(f.name for f in figures_for("soak")))
#: How :func:`wsn_ugv.app.soak.resume.read_resume` reads a column back (else an integer).
FLOAT_FIELDS = frozenset(f.name for f in figures_for("soak") if f.kind == "float")
BOOL_FIELDS = frozenset(f.name for f in figures_for("soak") if f.kind == "bool")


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


def grid_points(axes: list[Axis]) -> list[tuple[Any, ...]]:
    """The grid points, the first axis varying slowest."""
    return list(itertools.product(*(a.values for a in axes)))


def run_row(axes: list[Axis], values: tuple[Any, ...], summary: dict[str, Any]) -> dict[str, Any]:
    """The soak.csv row of one run: the axes, the seed and every soak figure, from the run's
    summary (a figure the summary does not carry, as the per-direction packet counts, from
    its counters there)."""
    row: dict[str, Any] = {a.key: v for a, v in zip(axes, values, strict=True)}
    row["seed"] = summary["seed"]
    for f in figures_for("soak"):
        v = summary.get(f.name) if "summary" in f.outputs else f.compute(summary)
        row[f.name] = bool(v) if f.kind == "bool" else v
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
    for p, vals in enumerate(grid_points(axes)):
        over = tuple(sorted(point_overrides(cfg, scenario, axes, vals).items()))
        for seed in range(1, seeds + 1):
            runs.append(Run(p, vals, seed, (text, scenario, over, seed)))
    return runs


def run_sweep(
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
            backend.map_unordered(batch.run_summary, [r.job for r in todo]), 1
        ):
            row = run_row(axes, todo[i].values, summary)
            got[i] = row
            if on_row:
                on_row(row)
            if progress:
                progress(done, len(todo))
    return [got[i] for i in sorted(got)]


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
