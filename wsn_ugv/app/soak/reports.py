"""The reports of a soak sweep: soak.png (J1_true and the completion against one axis, or
a heat map over two) and soak.md (the grid as a table, the limits, the wall-clock check).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from wsn_ugv.app.soak.grid import Axis
from wsn_ugv.app.soak.limits import COMPLETION_LIMIT, J1_LIMIT
from wsn_ugv.app.soak.wall import WALL_FIGURES

__all__ = ["plot", "render_md"]


def plot(result: dict[str, Any], rows: list[dict[str, Any]], path: Path) -> dict[str, Any]:
    """soak.png: J1_true (mean, 95 % band, every run), J4 (the figure a trigger changes:
    mean and band) and the completion against one axis; with two axes a heat map of the
    J1_true mean, each cell with its J4 mean and completion. Returns what was drawn: each
    line's label and values (one axis), or each cell's text (two)."""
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
        # J4 (%) shares the right-hand percent scale with the completion.
        j4 = np.array([_nan(p["indexes"]["J4"]["mean"]) for p in pts])
        j4_lo = np.array([_nan(p["indexes"]["J4"]["lo"]) for p in pts])
        j4_hi = np.array([_nan(p["indexes"]["J4"]["hi"]) for p in pts])
        ax2.fill_between(x, j4_lo, j4_hi, color="tab:orange", alpha=0.15,
                         label="J4 95 % interval of the mean")
        ax2.plot(x, j4, "D-", color="tab:orange", ms=4, label="J4 mean (%)")
        ax2.set_ylim(-5, 105)
        ax2.set_ylabel("completed, J4 (%)", color="tab:green")
        ax2.tick_params(axis="y", colors="tab:green")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        fig.legend(h1 + h2, l1 + l2, loc="lower center", ncol=3, fontsize=8, frameon=False)
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="major", alpha=0.3)
        drawn: dict[str, Any] = {ln.get_label(): [float(v) for v in ln.get_ydata()]
                                 for a in (ax, ax2) for ln in a.get_lines()
                                 if not ln.get_label().startswith("_")}
    else:
        a0, a1 = axes
        grid_m = np.full((len(a1.values), len(a0.values)), np.nan)
        grid_c = np.full_like(grid_m, np.nan)
        grid_j4 = np.full_like(grid_m, np.nan)
        for p in pts:
            i = list(a0.values).index(p["values"][a0.key])
            j = list(a1.values).index(p["values"][a1.key])
            grid_m[j, i] = _nan(p["indexes"]["J1_true"]["mean"])
            grid_c[j, i] = _nan(p["completed"])
            grid_j4[j, i] = _nan(p["indexes"]["J4"]["mean"])
        passing = dict(zip(
            [tuple(p["values"].values()) for p in pts], result["limit_detail"]["passing"],
            strict=True,
        ))
        fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
        drawn = {}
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
                cell = (f"{grid_m[j, i]:.0f}\nJ4 {grid_j4[j, i]:.1f} %\n"
                        f"{grid_c[j, i] * 100:.0f} %" + ("\npasses" if ok else ""))
                drawn[(a0.values[i], a1.values[j])] = cell
                ax.text(i, j, cell, ha="center", va="center", fontsize=7,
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
        ax.set_title(title + "\ncell: J1_true mean (mm), J4 mean, completed; framed: passes "
                     f"(>= {COMPLETION_LIMIT * 100:.0f} % completed, J1_true <= "
                     f"{J1_LIMIT:g}x the first point)", fontsize=9)
    fig.tight_layout(rect=(0, 0.1 if len(axes) == 1 else 0, 1, 1))
    fig.savefig(path)
    plt.close(fig)
    return drawn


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
                vals = [_fmt(r.get(k)) for k in WALL_FIGURES]
                off = r.get("outside_by_percent", {})
                ins = ", ".join(
                    f"{k} yes" if r["inside"].get(k)
                    else f"{k} NO" + (f" ({off[k]:+.1f} %)" if off.get(k) is not None else "")
                    for k in WALL_FIGURES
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
