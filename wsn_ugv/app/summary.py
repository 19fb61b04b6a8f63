"""The figures of a run's summary, each defined once: name, unit, how it is computed, format.

Every command that shows a run's figures takes them from :data:`FIGURES`: ``simulate``
(its JSON and its printed lines), ``demo`` and ``summarize`` (``summary.json``), ``soak``
(a soak.csv column per figure, its mean and 95 % interval per point in soak.json),
``table1`` (the figures of Table 1), ``report`` (Table 1 and the mean of every figure per
scenario) and ``tune`` (the figures its objectives and bounds may name). A figure comes
from one of two sources:

* ``"run"``: from the run's :class:`RunData` (the odometry, the truth trace and the send
  times that the cores' events carry, in virtual time or from the processes' summaries on
  the wall clock), through :func:`summarize_run`; J1-J4 are eqs. (40)-(43);
* ``"counts"``: from the counters the runner keeps (:data:`COUNTS`): the actuator's dry
  slots and round trips, the watchdog's stops, the links' packet counts.

To add a figure, add one :class:`Figure` to :data:`FIGURES` (a ``"run"`` figure reads the
:class:`RunFacts` of the run, a ``"counts"`` figure the counters): it then appears in every
output its :attr:`Figure.outputs` names (all but Table 1 by default).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from common.costs import Costs, cost_indexes
from common.system import System

__all__ = [
    "ALL_OUTPUTS",
    "COUNTS",
    "DEFAULT_OUTPUTS",
    "FIGURES",
    "TABLE1_FIGURES",
    "Figure",
    "RunData",
    "RunFacts",
    "RunStats",
    "by_name",
    "disturbance_error_ratio",
    "figure_values",
    "figures_for",
    "printed_line",
    "summarize_run",
    "units",
]

#: Where a figure can appear: the run summary (simulate's JSON, the demo's summary.json),
#: the printed lines of simulate and the demo, soak.csv (and soak.json), Table 1 and the
#: report's per-scenario means.
Output = Literal["summary", "printed", "soak", "table1", "report"]
ALL_OUTPUTS: frozenset[str] = frozenset(("summary", "printed", "soak", "table1", "report"))
#: A new figure goes everywhere but Table 1, which is the paper's.
DEFAULT_OUTPUTS: frozenset[str] = ALL_OUTPUTS - {"table1"}

#: The counters a runner hands to :func:`figure_values` (missing ones count as absent):
#: ``dry_slots`` (int), ``round_trips`` and ``late_round_trips`` (int, the actuator's),
#: ``safe_stops`` (int) and ``safe_stop_s`` (s, the watchdog's over every boot), and
#: ``packets`` (per direction ``sc``/``ca`` a dict with ``dropped``, ``duplicated``,
#: ``reordered``, ...).
COUNTS = ("dry_slots", "round_trips", "late_round_trips", "safe_stops", "safe_stop_s",
          "packets")


@dataclass
class RunData:
    """What one run leaves behind, as plain data, whichever shell ran it.

    The virtual runner builds it from the cores' events; the wall-clock demo builds it
    from the processes' summaries. :func:`summarize_run` turns it into the figures, so
    both modes compute them with the same code. Times are seconds on the sensor node's
    timeline (slot 0 at t = 0).
    """

    odometry: dict[int, tuple[float, float, float]]  # base station's final pose per sample k
    done_k: int | None  # sample at which the base station reached the path end
    d_hat: dict[int, float]  # final disturbance estimate per fast slot
    slot: np.ndarray  # fast-slot indices of the truth trace
    true_pose: np.ndarray  # (S, 3) true pose at each slot start
    true_d: np.ndarray  # (S,) true disturbance at each slot
    final_xy: tuple[float, float]  # true position when the run ended
    t_start: float | None  # first command applied
    sc_sends: np.ndarray  # measurement send times
    ca_sends: np.ndarray  # control send times
    t_end: float


@dataclass(frozen=True)
class RunFacts:
    """What a ``"run"`` figure is computed from: the run's data and what every figure
    shares (the cost indexes on both poses, the path-end time, the path error)."""

    system: System
    data: RunData
    costs: Costs  # (40)-(43) on the base station's odometry pose, as the paper
    costs_true: Costs  # the same on the robot's true pose
    t_done: float | None  # s, when the base station declared the path end
    path_error_m: np.ndarray  # (S,) the true robot's distance from the path at each slot


def _completed(f: RunFacts) -> bool:
    """Reached the path end, and the true robot within ``run.end_tolerance`` of it."""
    if f.t_done is None:
        return False
    err = float(np.hypot(*(np.asarray(f.data.final_xy) - f.system.path.end)))
    return err <= f.system.cfg["run"]["end_tolerance"]


def _ratio(f: RunFacts) -> float | None:
    if not (f.system.scenario.filter and f.system.scenario.disturbance):
        return None
    return disturbance_error_ratio(f.data, f.system, t_skip=2.0)


def _max_error(f: RunFacts) -> float | None:
    return float(np.max(f.path_error_m)) if len(f.path_error_m) else None


def _packet(d: str, key: str) -> Callable[[Mapping[str, Any]], Any]:
    def get(c: Mapping[str, Any]) -> Any:  # noqa: ANN401 - a count, or None
        return ((c.get("packets") or {}).get(d) or {}).get(key, 0)

    return get


def _late_fraction(c: Mapping[str, Any]) -> float | None:
    rt = c.get("round_trips")
    return c.get("late_round_trips", 0) / rt if rt else None


@dataclass(frozen=True)
class Figure:
    """One figure of a run's summary.

    Attributes
    ----------
    name
        Its key in every output (JSON key, CSV column).
    unit
        Its unit (``"mm"``, ``"s"``, ``"%"``, ``"m"``), or None for a count, a flag or a
        ratio.
    doc
        What it is, in one line.
    source
        ``"run"``: ``compute`` takes the :class:`RunFacts`; ``"counts"``: it takes the
        runner's counters (:data:`COUNTS`).
    compute
        The value from its source (None when the run does not define it).
    kind
        ``"float"``, ``"int"`` or ``"bool"``: how soak.csv reads it back.
    digits
        Decimals in the tables (Table 1, the report) and in the printed lines.
    outputs
        Where it appears (:data:`ALL_OUTPUTS`).
    """

    name: str
    unit: str | None
    doc: str
    source: Literal["run", "counts"]
    compute: Callable[[Any], Any]
    kind: Literal["float", "int", "bool"] = "float"
    digits: int = 3
    outputs: frozenset[str] = DEFAULT_OUTPUTS

    def format(self, value: Any) -> str:  # noqa: ANN401 - the figure's value
        """The value as text: ``n/a`` for None, ``yes``/``no`` for a flag, else its digits
        and unit.

        Parameters
        ----------
        value : Any
            The figure's value (None when not defined for the run).

        Returns
        -------
        str
            The text.
        """
        if value is None:
            return "n/a"
        if self.kind == "bool":
            return "yes" if value else "no"
        text = f"{value:.{self.digits}f}" if self.kind == "float" else str(value)
        return f"{text} {self.unit}" if self.unit else text


def _fig(name: str, unit: str | None, doc: str, compute: Callable[[Any], Any], *,
         source: Literal["run", "counts"] = "run", kind: Literal["float", "int", "bool"] = "float",
         digits: int = 3, outputs: frozenset[str] | set[str] = DEFAULT_OUTPUTS) -> Figure:
    return Figure(name, unit, doc, source, compute, kind, digits, frozenset(outputs))


_J = {"summary", "soak", "table1", "report"}  # printed on their own lines, with the paper's
_SUMMARY = {"summary"}  # kept in the JSON only: what the other figures are counted over

#: Every figure of a run's summary, in the order of the JSON and of soak.csv.
FIGURES: tuple[Figure, ...] = (
    _fig("J1", "mm", "(40) mean distance to the path, odometry pose", lambda f: f.costs.J1,
         digits=1, outputs=_J),
    _fig("J2", "mm", "(41) mean path error of the end points, odometry pose",
         lambda f: f.costs.J2, digits=2, outputs=_J),
    _fig("J3", "s", "(42) time to complete the path", lambda f: f.costs.J3, digits=1,
         outputs=_J),
    _fig("J4", "%", "(43) network usage, of the time-triggered traffic",
         lambda f: f.costs.J4, digits=1, outputs=_J),
    _fig("J1_true", "mm", "J1 on the robot's true pose", lambda f: f.costs_true.J1,
         digits=1, outputs=_J),
    _fig("J2_true", "mm", "J2 on the robot's true pose", lambda f: f.costs_true.J2,
         digits=2, outputs=_J),
    _fig("l", "m", "the path's length (the denominator of J1)", lambda f: f.costs.l,
         outputs=_SUMMARY),
    _fig("NoT", None, "datagrams sent in the cost window (J4's numerator)",
         lambda f: f.costs.NoT, kind="int", outputs=_SUMMARY),
    _fig("NoT_TTC", None, "datagrams a time-triggered loop sends (J4's denominator)",
         lambda f: f.costs.NoT_TTC, kind="int", outputs=_SUMMARY),
    _fig("completed", None, "reached the path end, the true robot within run.end_tolerance",
         _completed, kind="bool", outputs={"summary", "soak", "report"}),
    _fig("reached_end", None, "the base station declared the path end",
         lambda f: f.t_done is not None, kind="bool", outputs=_SUMMARY),
    _fig("t_done", "s", "when the base station declared the path end", lambda f: f.t_done,
         outputs=_SUMMARY),
    _fig("t_start", "s", "the first command applied (the start-up wait)",
         lambda f: f.data.t_start, outputs=_SUMMARY),
    _fig("disturbance_rms_error_ratio", None,
         "RMS(d-hat - d) / RMS(d) after 2 s (TVDRKF with a disturbance)", _ratio,
         outputs={"summary", "report"}),
    _fig("max_path_error_m", "m", "the true robot's largest distance from the path",
         _max_error),
    _fig("safe_stops", None, "times the actuator's watchdog took over (every boot)",
         lambda c: c.get("safe_stops", 0), source="counts", kind="int"),
    _fig("dry_slots", None, "fast slots the actuator had no command for",
         lambda c: c.get("dry_slots", 0), source="counts", kind="int"),
    *(_fig(f"{d}_{k}", None, f"{d} datagrams {k}", _packet(d, k), source="counts",
           kind="int", outputs={"soak"})
      for d in ("sc", "ca") for k in ("dropped", "duplicated", "reordered")),
    _fig("late_fraction", None, "share of round trips that came too late for their slot",
         _late_fraction, source="counts"),
    _fig("safe_stop_s", "s", "time under the watchdog (every boot)",
         lambda c: c.get("safe_stop_s", 0.0), source="counts", outputs={"summary", "report"}),
    _fig("path_error_p95", "m", "95th percentile of the true robot's distance from the path",
         lambda f: float(np.percentile(f.path_error_m, 95)) if len(f.path_error_m) else None),
)

_BY_NAME = {f.name: f for f in FIGURES}
assert len(_BY_NAME) == len(FIGURES), "two figures of one name"

#: Table 1's figures (the paper's J1-J4 and ours on the true pose), in its row order.
TABLE1_FIGURES: tuple[str, ...] = tuple(f.name for f in FIGURES if "table1" in f.outputs)


def by_name(name: str) -> Figure:
    """The figure called ``name``; a KeyError naming the known ones otherwise.

    Parameters
    ----------
    name : str
        A figure's name.

    Returns
    -------
    Figure
        Its definition.
    """
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"{name!r} is not a summary figure (known: "
                       f"{', '.join(_BY_NAME)})") from None


def figures_for(output: str) -> tuple[Figure, ...]:
    """The figures that appear in ``output`` (one of :data:`ALL_OUTPUTS`), in order.

    Parameters
    ----------
    output : str
        An output (``summary``, ``soak``, ``table1`` ...).

    Returns
    -------
    tuple of Figure
        Its figures.
    """
    if output not in ALL_OUTPUTS:
        raise ValueError(f"unknown output {output!r} (known: {', '.join(sorted(ALL_OUTPUTS))})")
    return tuple(f for f in FIGURES if output in f.outputs)


def units(output: str = "summary") -> dict[str, str]:
    """Each figure of ``output`` that has a unit: name -> unit (the JSON's ``units``).

    Parameters
    ----------
    output : str
        An output (``summary``, ``soak``, ``table1`` ...).

    Returns
    -------
    dict of str to str
        Figure name -> unit.
    """
    return {f.name: f.unit for f in figures_for(output) if f.unit}


@dataclass(frozen=True)
class RunStats:
    """The ``"run"`` figures of a run (:func:`summarize_run`) and the costs behind them."""

    costs: Costs
    costs_true: Costs
    values: dict[str, Any]  # every "run" figure by name

    @property
    def completed(self) -> bool:
        """Reached the path end within run.end_tolerance."""
        return bool(self.values["completed"])

    @property
    def reached(self) -> bool:
        """The base station declared the path end."""
        return bool(self.values["reached_end"])

    @property
    def t_done(self) -> float | None:
        """When the base station declared the path end, s."""
        return self.values["t_done"]

    @property
    def disturbance_rms_error_ratio(self) -> float | None:
        """RMS(d-hat - d) / RMS(d) after 2 s, or None."""
        return self.values["disturbance_rms_error_ratio"]

    @property
    def max_path_error_m(self) -> float | None:
        """The true robot's largest distance from the path, m."""
        return self.values["max_path_error_m"]


def summarize_run(system: System, data: RunData) -> RunStats:
    """Every ``"run"`` figure of :data:`FIGURES`, for any shell.

    Parameters
    ----------
    system
        The scenario's system (its path, periods and configuration).
    data
        What the run left behind.

    Returns
    -------
    The figures, with J1-J4 (40)-(43) on the odometry and on the true pose.
    """
    cfg = system.cfg
    period = cfg["run"]["cost_period"]
    Tk = system.T * system.N
    t_done = None if data.done_k is None else data.done_k * Tk
    odo_k = sorted(data.odometry)
    if odo_k:
        odo_t = np.array([k * Tk for k in odo_k])
        odo_p = np.array([data.odometry[k] for k in odo_k])
    else:
        odo_t, odo_p = np.zeros(1), np.array([system.pose0])
    true_t = data.slot * system.T
    send_t = np.concatenate([data.sc_sends, data.ca_sends])
    args = (t_done, period, send_t, system.T, data.t_end, data.t_start)
    costs = cost_indexes(system.path, odo_t, odo_p, *args)
    costs_true = cost_indexes(system.path, true_t, data.true_pose, *args)
    err = (system.path.distance(data.true_pose[:, :2]) if len(data.true_pose)
           else np.zeros(0))
    facts = RunFacts(system, data, costs, costs_true, t_done, np.asarray(err, dtype=float))
    values = {f.name: f.compute(facts) for f in FIGURES if f.source == "run"}
    return RunStats(costs, costs_true, values)


def figure_values(
    stats: RunStats, counts: Mapping[str, Any], output: str = "summary"
) -> dict[str, Any]:
    """Every figure of ``output``, by name, in :data:`FIGURES` order.

    Parameters
    ----------
    stats
        The run's ``"run"`` figures (:func:`summarize_run`).
    counts
        The runner's counters (:data:`COUNTS`).
    output
        One of :data:`ALL_OUTPUTS`.

    Returns
    -------
    name -> value (None where the run does not define it).
    """
    return {
        f.name: stats.values[f.name] if f.source == "run" else f.compute(counts)
        for f in figures_for(output)
    }


def printed_line(summary: Mapping[str, Any]) -> str:
    """The ``printed`` figures of a summary as one line (``name = value unit``, ...).

    Parameters
    ----------
    summary : mapping
        A run's summary.

    Returns
    -------
    str
        The line.
    """
    return "   ".join(f"{f.name} = {f.format(summary.get(f.name))}"
                      for f in figures_for("printed"))


def disturbance_error_ratio(data: RunData, system: System, t_skip: float) -> float | None:
    """RMS(d-hat - d) / RMS(d) over the fast slots after t_skip, d-hat as finally estimated.

    Parameters
    ----------
    data : RunData
        What the run's events gave.
    system : common.system.System
        The run's system.
    t_skip : float
        The start-up time left out, s.

    Returns
    -------
    float or None
        The ratio, or None when the run has no disturbance.
    """
    skip = round(t_skip / system.T)
    d_true = {int(s): float(d) for s, d in zip(data.slot, data.true_d, strict=True) if s >= skip}
    common = [s for s in sorted(data.d_hat) if s in d_true]
    if not common:
        return None
    d = np.array([d_true[s] for s in common])
    dh = np.array([data.d_hat[s] for s in common])
    rms_d = float(np.sqrt(np.mean(d * d)))
    if rms_d == 0:
        return None
    return float(np.sqrt(np.mean((dh - d) ** 2)) / rms_d)
