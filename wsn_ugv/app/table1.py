"""Table 1 of the paper: R seeds of every scenario in virtual time, their means and 95 %
intervals (the engine of ``wsn-ugv table1`` and ``wsn-ugv report``).

:func:`run_grid` runs the seeds through :mod:`wsn_ugv.app.execution` (local processes or
a Dask cluster: the same numbers either way), :func:`aggregate` makes the table of the
figures :data:`wsn_ugv.app.summary.TABLE1_FIGURES`, :func:`render_table` prints it beside
the paper's values.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from wsn_ugv.app.summary import TABLE1_FIGURES, by_name

__all__ = ["SCENARIOS", "aggregate", "render_table", "run_grid", "table1"]

#: The scenarios of Table 1 (a-e) and c_net, ours over the network without the filter.
SCENARIOS = ("a", "b", "c", "c_net", "d", "e")


_SYSTEMS: dict[tuple[str | None, str], Any] = {}


def _one_run(job: tuple[str | None, str, int]) -> dict[str, Any]:
    """One seed of one scenario (where the execution backend runs it); its summary."""
    from common.config import load_config, resolve_scenario
    from common.system import build_system
    from wsn_ugv.app.execution import kept
    from wsn_ugv.app.sim import VirtualRunner

    config_text, name, seed = job
    # Each worker builds a scenario's models, designs and Riccati gains once, not per seed:
    # they depend on the configuration only.
    system = kept(_SYSTEMS, (config_text, name), lambda: build_system(
        resolve_scenario(load_config(text=config_text, source="--config"), name)))
    return VirtualRunner(system, seed).run().summary()


def run_grid(
    config: str | list[str] | None,
    runs: int,
    scenarios: tuple[str, ...] = SCENARIOS,
    seed0: int = 1,
    jobs: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    scheduler: str | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """The summaries of R seeds (seed0, seed0 + 1, ...) of every scenario, in seed order;
    run by :mod:`wsn_ugv.app.execution` (local processes, or the Dask cluster at
    ``scheduler``: the same numbers either way).

    Parameters
    ----------
    config : str or list of str or None
        The configuration file or files (``--config``; None: the defaults).
    runs : int
        Seeds per scenario.
    scenarios : tuple of str
        The scenarios.
    seed0 : int
        The first seed.
    jobs : int or None
        Local processes (None: one per CPU).
    progress : callable or None
        Called with (done, total) as runs end.
    scheduler : str or None
        A Dask scheduler's address, or None for local processes.

    Returns
    -------
    dict
        Scenario -> the summaries of its runs, in seed order.
    """
    from common.config import load_config, read_config_text, resolve_scenario
    from wsn_ugv.app.execution import Backend, in_order

    text = read_config_text(config)
    cfg = load_config(text=text, source=config)
    for s in scenarios:
        resolve_scenario(cfg, s)  # fail early on an unknown name
    work = [(text, s, seed0 + i) for s in scenarios for i in range(runs)]

    if scheduler is None:
        # The runs' modules (python-control and SciPy among them: over a second) are imported
        # once here, before the local workers fork, instead of once in each worker.
        import base_station.dual_rate  # noqa: F401
        import wsn_ugv.app.sim  # noqa: F401

    with Backend(scheduler, jobs) as backend:
        summaries = in_order(backend.map_unordered(_one_run, work), len(work), progress)
    results: dict[str, list[dict[str, Any]]] = {s: [] for s in scenarios}
    for job, r in zip(work, summaries, strict=True):
        results[job[1]].append(r)
    return results


def aggregate(
    results: dict[str, list[dict[str, Any]]], runs: int, seed0: int = 1
) -> dict[str, Any]:
    """Table 1 from the per-run summaries: the means and 95% intervals of every index.

    Parameters
    ----------
    results : dict
        Scenario -> the summaries of its runs, in seed order.
    runs : int
        Seeds per scenario.
    seed0 : int
        The first seed.

    Returns
    -------
    dict
        Table 1 (``scenarios``: per scenario, each index's mean and interval).
    """
    from common import paper
    from common.stats import clean, interval

    out: dict[str, Any] = {
        "scenarios": {},
        "paper": paper.TABLE1,
        "runs": runs,
        "seeds": [seed0, seed0 + runs - 1],
        "units": {k: by_name(k).unit for k in ("J1", "J2", "J3", "J4")},
    }
    for s, rs in results.items():
        row: dict[str, Any] = {k: interval([r[k] for r in rs]) for k in TABLE1_FIGURES}
        row["completed"] = sum(1 for r in rs if r["completed"]) / len(rs)
        ratios = [r["disturbance_rms_error_ratio"] for r in rs]
        row["disturbance_rms_error_ratio"] = (
            interval(ratios) if any(v is not None for v in ratios) else None
        )
        out["scenarios"][s] = row
    return clean(out)


def table1(
    config: str | list[str] | None,
    runs: int,
    scenarios: tuple[str, ...] = SCENARIOS,
    seed0: int = 1,
    jobs: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """R seeds per scenario; the means and 95% intervals of every index.

    Parameters
    ----------
    config : str or list of str or None
        The configuration file or files (``--config``; None: the defaults).
    runs : int
        Seeds per scenario.
    scenarios : tuple of str
        The scenarios.
    seed0 : int
        The first seed.
    jobs : int or None
        Local processes (None: one per CPU).
    progress : callable or None
        Called with (done, total) as runs end.
    scheduler : str or None
        A Dask scheduler's address, or None for local processes.

    Returns
    -------
    dict
        Table 1, as :func:`aggregate` gives it.
    """
    return aggregate(
        run_grid(config, runs, scenarios, seed0, jobs, progress, scheduler), runs, seed0
    )


def render_table(t: dict[str, Any], markdown: bool = False) -> str:
    """Table 1 as aligned text or Markdown, each cell beside the paper's value.

    Parameters
    ----------
    t : dict
        Table 1 from :func:`aggregate`.
    markdown : bool
        Markdown instead of aligned text.

    Returns
    -------
    str
        The table.
    """
    sc = list(t["scenarios"])
    paper = t["paper"]
    lines = []
    head = ["index"] + sc
    rows = []
    for k in TABLE1_FIGURES:
        cells = [k]
        for s in sc:
            v = t["scenarios"][s][k]
            if v["mean"] is None:
                cells.append("n/a")
                continue
            nd = by_name(k).digits
            cell = f"{v['mean']:.{nd}f} [{v['lo']:.{nd}f}, {v['hi']:.{nd}f}]"
            if k in paper.get(s, {}):
                cell += f" (paper {paper[s][k]:g})"
            cells.append(cell)
        rows.append(cells)
    rows.append(["completed"] + [f"{t['scenarios'][s]['completed'] * 100:.0f}%" for s in sc])
    if markdown:
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for r in rows:
            lines.append("| " + " | ".join(r) + " |")
        lines.append("")
        lines.append(
            f"Means over {t['runs']} seeds with 95% t-intervals of the mean; "
            "J1, J2 in mm (J1, J2 on the base station's odometry pose, the *_true "
            "ones on the robot's true pose), J3 in s, J4 in %. Paper values in "
            "parentheses (Table 1; c_net is not in the paper)."
        )
    else:
        widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
        lines.append("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
        for r in rows:
            lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
    return "\n".join(lines)
