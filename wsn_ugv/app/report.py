"""``wsn-ugv report``: Table 1, the paper's figures and the energy of every scenario.

It runs Table 1 through the table1 code, then one representative seed of each scenario
(the seed whose J1_true is the median of its runs) with traces, and writes
``report.md`` and a self-contained ``report.html`` (the PNGs embedded) into the folder.
"""

from __future__ import annotations

import argparse
import base64
import csv
import html
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from common.config import ConfigError, load_config, resolve_scenario
from common.stats import clean, interval
from wsn_io.args import add_config_argument
from wsn_io.files import write_json_atomic
from wsn_ugv.app.execution import add_scheduler_argument
from wsn_ugv.app.provenance import describe, provenance
from wsn_ugv.app.summary import figures_for
from wsn_ugv.app.table1 import SCENARIOS, aggregate, render_table, run_grid

FIGURES = {
    "a": "Fig. 6: single rate at NT (scenario a)",
    "b": "Fig. 7: single rate at T (scenario b)",
    "c": "Fig. 8: dual rate (scenario c)",
    "c_net": "Fig. 9: dual rate over the network, no filter, no packets (c_net)",
    "d": "Fig. 10: TVDRKF and packet-based control (scenario d)",
}
ENERGY_KEYS = ("energy_mJ", "bytes_sent", "frames_sent")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``wsn-ugv report``."""
    p.add_argument("--runs", type=int, default=20, help="seeds per scenario (default 20)")
    p.add_argument(
        "--scenarios", default=",".join(SCENARIOS), help="comma-separated (default all six)"
    )
    p.add_argument("--out", default=None, help="output folder (default runs/report-<time>)")
    add_config_argument(p)
    p.add_argument("--jobs", type=int, default=None, help="parallel workers (default: cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_scheduler_argument(p)


# -- traces of the representative runs ---------------------------------------------------
def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    out: dict[str, np.ndarray] = {}
    for k in rows[0]:
        vals = [r[k] for r in rows]
        try:
            out[k] = np.array([float(v) if v not in ("", "None") else math.nan for v in vals])
        except ValueError:
            out[k] = np.array([v in ("True", "true", "1") for v in vals])
    return out


def _representative(rs: list[dict[str, Any]]) -> int:
    vals = [(r["J1_true"] if r["J1_true"] is not None else math.inf, r["seed"]) for r in rs]
    med = float(np.median([v for v, _ in vals]))
    return min(vals, key=lambda x: (abs(x[0] - med), x[1]))[1]


def _trace_run(config: str | None, name: str, seed: int, folder: Path) -> dict[str, Any]:
    from common.system import build_system
    from wsn_ugv.app.sim import VirtualRunner
    from wsn_ugv.app.traces import write_run_traces

    system = build_system(resolve_scenario(load_config(config), name))
    res = VirtualRunner(system, seed).run()
    write_run_traces(res, folder)
    with open(folder / "disturbance.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["slot", "t", "d", "d_hat"])
        for x in res.records.slots:
            dh = res.records.d_hat.get(x.slot)
            w.writerow([x.slot, x.t_ns / 1e9, x.d, "" if dh is None else dh])
    np.savetxt(folder / "path.csv", system.path.points, delimiter=",", header="x,y", comments="")
    return res.summary()


# -- figures -------------------------------------------------------------------------------
def _scenario_figures(
    cfg: dict[str, Any], scen: tuple[str, ...] | list[str], reps: dict[str, int], out: Path
) -> dict[str, Path]:
    """The figures of every scenario the report ran, from its representative run's traces:
    the paper's numbered ones for its own scenarios (Figs. 6-12 and e's packets), and for
    any other (e_half, the user's) the same kinds under its name, each where the scenario
    has what it shows (d-hat with a filter and a disturbance, the events with a trigger and
    a network, the packets with a network)."""
    figs: dict[str, Path] = {}

    def add(p: Path) -> None:
        figs[p.name] = p

    for name in scen:
        traces, seed = out / "traces" / name, reps[name]
        if name in FIGURES:  # the paper's Figs. 6-12, as the paper has them
            add(out / f"fig_{name}.png")
            _trajectory_figure(traces, f"{FIGURES[name]}, seed {seed}", figs[f"fig_{name}.png"],
                               odometry=name in ("c_net", "d"))
            if name == "d":
                add(out / "fig11_disturbance.png")
                _disturbance_figure(traces, figs["fig11_disturbance.png"])
            continue
        if name == "e":
            add(out / "fig12_events.png")
            _events_figure(traces, figs["fig12_events.png"])
            add(out / "packets.png")
            _packet_figure(traces, figs["packets.png"])
            continue
        # Any other scenario: the same kinds of figure under its name, where it has what
        # each shows.
        sc = resolve_scenario(cfg, name)
        add(out / f"fig_{name}.png")
        _trajectory_figure(traces, f"scenario {name}, seed {seed}", figs[f"fig_{name}.png"],
                           odometry=sc.network and not sc.filter)
        if sc.filter and sc.disturbance:
            add(out / f"disturbance_{name}.png")
            _disturbance_figure(traces, figs[f"disturbance_{name}.png"])
        if sc.network and sc.event_triggered:
            add(out / f"events_{name}.png")
            _events_figure(traces, figs[f"events_{name}.png"])
        if sc.network:
            add(out / f"packets_{name}.png")
            _packet_figure(traces, figs[f"packets_{name}.png"])
    return figs


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _trajectory_figure(folder: Path, title: str, out: Path, odometry: bool) -> None:
    plt = _plt()
    path = _read_csv(folder / "path.csv")
    slots = _read_csv(folder / "sensor_slots.csv")
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    ax.plot(path["x"], path["y"], color="0.55", lw=2.5, label="reference path")
    ax.plot(slots["pose_x"], slots["pose_y"], color="tab:blue", lw=1.4, label="true trajectory")
    if odometry:
        odo = _read_csv(folder / "odometry.csv")
        ax.plot(odo["x"], odo["y"], color="tab:orange", lw=1.2, ls="--",
                label="odometry (base station)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _disturbance_figure(folder: Path, out: Path) -> None:
    plt = _plt()
    d = _read_csv(folder / "disturbance.csv")
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    ax.plot(d["t"], d["d"], color="tab:blue", lw=1.3, label="disturbance d (true)")
    ax.plot(d["t"], d["d_hat"], color="tab:red", lw=1.1, ls="--", label="estimate d-hat (TVDRKF)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("d (V)")
    ax.set_title("Fig. 11: the disturbance and its estimate (scenario d)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _events_figure(folder: Path, out: Path) -> None:
    """Fig. 12: scenario e's trajectory and the trigger events of both sides in time."""
    plt = _plt()
    path = _read_csv(folder / "path.csv")
    slots = _read_csv(folder / "sensor_slots.csv")
    odo = _read_csv(folder / "odometry.csv")
    samples = _read_csv(folder / "sensor_samples.csv")
    steps = _read_csv(folder / "base_steps.csv")
    fig = plt.figure(figsize=(10, 4.8))
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(path["x"], path["y"], color="0.55", lw=2.5, label="reference path")
    ax.plot(slots["pose_x"], slots["pose_y"], color="tab:blue", lw=1.4, label="true trajectory")
    ax.plot(odo["x"], odo["y"], color="tab:orange", lw=1.2, ls="--", label="odometry")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Fig. 12: event-triggered (scenario e)")
    bx = fig.add_subplot(1, 2, 2)
    ts = samples["t_ns"] / 1e9
    sent = samples["sent"].astype(bool)
    bx.eventplot([ts[sent], ts[~sent]], lineoffsets=[1.0, 0.0], linelengths=0.8,
                 colors=["tab:green", "0.75"])
    tb = steps["t_ns"] / 1e9
    bsent = steps["sent"].astype(bool)
    bx.eventplot([tb[bsent]], lineoffsets=[2.0], linelengths=0.8, colors=["tab:purple"])
    bx.set_yticks([0.0, 1.0, 2.0])
    bx.set_yticklabels(["sensor: sample\nnot sent", "sensor trigger (13):\nsent",
                        "controller trigger\n(15): packet sent"], fontsize=8)
    bx.set_xlabel("time (s)")
    bx.set_title(f"trigger events: {int(sent.sum())} of {len(sent)} samples sent, "
                 f"{int(bsent.sum())} packets", fontsize=9)
    bx.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _j4_figure(table: dict[str, Any], erows: list[dict[str, Any]], out: Path) -> None:
    plt = _plt()
    sc = list(table["scenarios"])
    paper = table["paper"]
    x = np.arange(len(sc))
    m = [table["scenarios"][s]["J4"]["mean"] for s in sc]
    lo = [table["scenarios"][s]["J4"]["mean"] - table["scenarios"][s]["J4"]["lo"] for s in sc]
    hi = [table["scenarios"][s]["J4"]["hi"] - table["scenarios"][s]["J4"]["mean"] for s in sc]
    fig, ax = plt.subplots(figsize=(7, 3.8))
    ax.bar(x - 0.2, m, 0.4, yerr=[lo, hi], color="tab:blue", capsize=3, label="this emulator")
    pv = [paper.get(s, {}).get("J4", math.nan) for s in sc]
    ax.bar(x + 0.2, pv, 0.4, color="0.6", label="paper (Table 1)")
    kb = {r["scenario"]: (r["bytes_sent_sc"] + r["bytes_sent_ca"]) / 1000 for r in erows}
    for i, name in enumerate(sc):
        if name in kb:
            ax.annotate(f"{kb[name]:.0f} kB", (x[i] - 0.2, m[i]), xytext=(0, 4),
                        textcoords="offset points", ha="center", fontsize=7)
    ax.set_xticks(x)
    ax.set_xticklabels(sc)
    ax.set_ylim(0, 112)
    ax.set_ylabel("J4 (% of time-triggered traffic)")
    ax.set_xlabel("scenario")
    ax.set_title("J4, eq. (43): network usage (labels: bytes sent, both directions)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _packet_figure(folder: Path, out: Path) -> None:
    """Every packet of scenario e: send time against its one-way delay, drops marked."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 4.8), sharex=True)
    for ax, d, label in zip(axes, ("sc", "ca"), ("sensor -> controller", "controller -> actuator"),
                            strict=True):
        p = folder / f"netem_{d}.csv"
        if not p.exists():
            continue
        r = _read_csv(p)
        if not r:
            continue
        t = r["t_in_ns"] / 1e9
        dropped = r["dropped"].astype(bool) if r["dropped"].dtype == bool else r["dropped"] > 0
        delay = r["delay_ns"] / 1e6
        ax.scatter(t[~dropped], delay[~dropped], s=8, color="tab:blue", label="delivered")
        ax.scatter(t[dropped], np.zeros(int(dropped.sum())), s=18, marker="x", color="tab:red",
                   label="dropped")
        ax.set_ylabel("delay (ms)")
        ax.set_title(f"{label}: {len(t)} sent, {int(dropped.sum())} dropped", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("send time (s)")
    fig.suptitle("Packet timeline (scenario e)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


# -- the text --------------------------------------------------------------------------------
def relations(table: dict[str, Any]) -> list[tuple[bool, str]]:
    """The relations of Table 1 that the paper's argument rests on, checked on our means."""
    s = table["scenarios"]

    def m(name: str, key: str) -> float | None:
        return s[name][key]["mean"] if name in s else None

    out: list[tuple[bool, str]] = []
    a, b = m("a", "J1_true"), m("b", "J1_true")
    if a is not None and b is not None:
        out.append((a > b, f"a (single rate at NT) follows the path worst: J1_true {a:.0f} mm "
                           f"against {b:.0f} mm for b ({100 * (a / b - 1):+.0f} %)."))
    for name in ("c", "d"):
        v = m(name, "J1")
        bb = m("b", "J1")
        if v is not None and bb is not None:
            out.append((v <= 1.1 * bb, f"{name} matches the nominal b on the odometry: J1 {v:.0f} "
                                       f"against {bb:.0f} mm."))
    e, bb = m("e", "J1"), m("b", "J1")
    if e is not None and bb is not None:
        out.append((e <= 1.1 * bb, f"e (the proposal) keeps J1 no more than 10 % above b: {e:.0f} "
                                   f"against {bb:.0f} mm ({100 * (e / bb - 1):+.1f} %)."))
    j4e = m("e", "J4")
    if j4e is not None:
        out.append((j4e < 30.0, f"e sends {j4e:.1f} % of the time-triggered traffic "
                                f"(paper: {table['paper']['e']['J4']:g} %)."))
    cn, d = m("c_net", "J2_true"), m("d", "J2_true")
    if cn is not None and d is not None:
        out.append((cn > 1.5 * d, f"without the filter and packet-based control the lossy loop "
                                  f"(c_net) drifts: J2_true {cn:.1f} mm against {d:.1f} mm for d "
                                  f"({cn / d:.1f}x)."))
    for name in s:
        if s[name]["completed"] < 1.0:
            out.append((name == "c_net", f"{name} completed {100 * s[name]['completed']:.0f} % "
                                         "of its runs."))
    return out


def energy_rows(results: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per scenario, the means of the robot radio's energy, bytes, battery life and share."""
    rows = []
    for name, rs in results.items():
        es = [r["energy"] for r in rs if r.get("energy")]
        if not es:
            continue

        def mean(f: Any, es: list[dict[str, Any]] = es) -> float | None:
            return interval([f(e) for e in es])["mean"]

        rows.append({
            "scenario": name,
            "radio_mJ_always_on": mean(lambda e: e["sensor"]["always_on"]["energy_mJ"]),
            "radio_mJ_duty_cycled": mean(lambda e: e["sensor"]["duty_cycled"]["energy_mJ"]),
            "bytes_sent_sc": mean(lambda e: e["bytes_sent"]["sc"]),
            "bytes_sent_ca": mean(lambda e: e["bytes_sent"]["ca"]),
            "frames_sent_sc": mean(lambda e: e["sensor"]["always_on"]["frames_sent"]),
            "battery_h_always_on": mean(lambda e: e["sensor"]["battery_hours_always_on"]),
            "battery_h_duty_cycled": mean(lambda e: e["sensor"]["battery_hours_duty_cycled"]),
            "motors_mJ": mean(lambda e: e["motors_mJ"]),
            "radio_share_always_on": mean(lambda e: e["radio_share_always_on"]),
            "radio_share_duty_cycled": mean(lambda e: e["radio_share_duty_cycled"]),
            "J4": interval([r["J4"] for r in rs])["mean"],
        })
    return rows


def figure_rows(results: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Per figure of the report (:func:`wsn_ugv.app.summary.figures_for` ``("report")``), per
    scenario: the mean and 95 % interval over its runs (a flag: the share of runs that have
    it)."""
    out: dict[str, dict[str, Any]] = {}
    for f in figures_for("report"):
        out[f.name] = {
            name: interval([None if r.get(f.name) is None else float(r[f.name]) for r in rs])
            for name, rs in results.items()
        }
    return out


def _figures_md(rows: dict[str, dict[str, Any]]) -> str:
    names = list(next(iter(rows.values()))) if rows else []
    lines = ["| figure | unit | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 2)]
    for f in figures_for("report"):
        cells = []
        for name in names:
            iv = rows[f.name][name]
            nd = f.digits if f.kind == "float" else 2
            cells.append("n/a" if iv["mean"] is None else
                         f"{iv['mean']:.{nd}f} [{iv['lo']:.{nd}f}, {iv['hi']:.{nd}f}]")
        unit = f.unit or ("share of runs" if f.kind == "bool" else "")
        lines.append(f"| {f.name} | {unit} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Every figure of a run's summary (wsn_ugv/app/summary.py): the mean over the "
                 "seeds with its 95 % t-interval.")
    return "\n".join(lines)


def _energy_md(rows: list[dict[str, Any]], battery: str) -> str:
    head = ("| scenario | J4 (%) | bytes sent sc / ca | frames sc | robot radio mJ always-on / "
            "duty-cycled | battery h (radio only) | motors mJ | radio share |\n"
            "|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['J4']:.1f} | {r['bytes_sent_sc']:.0f} / "
            f"{r['bytes_sent_ca']:.0f} | {r['frames_sent_sc']:.0f} | "
            f"{r['radio_mJ_always_on']:.0f} / {r['radio_mJ_duty_cycled']:.0f} | "
            f"{r['battery_h_always_on']:.0f} / {r['battery_h_duty_cycled']:.0f} | "
            f"{r['motors_mJ']:.0f} | {100 * r['radio_share_always_on']:.1f} % / "
            f"{100 * r['radio_share_duty_cycled']:.1f} % |"
        )
    lines.append("")
    lines.append(
        "Means over the seeds. The robot's radio is a CC2420 on IEEE 802.15.4 (250 kbit/s): "
        "every datagram is counted at its real size from the wire codec plus PHY, MAC and "
        "6LoWPAN framing (a 40-action control packet is several 127-byte frames), with "
        "unslotted CSMA-CA back-offs and ACKs. *Always-on*: the robot listens the whole run. "
        "*Duty-cycled*: it listens only for the largest round trip after each measurement it "
        f"sent (a control packet only ever answers one) and idles otherwise. Battery: {battery}; "
        "battery hours are for the radio alone. The motors' electrical energy comes from the "
        "plant model (44) with the armature resistance in defaults.toml; the radio's share "
        "is of radio + motors."
    )
    return "\n".join(lines)


def _html(md_sections: list[tuple[str, str]], images: dict[str, Path]) -> str:
    """A self-contained HTML page: the markdown tables as <pre>, the PNGs inline."""
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>wsn-ugv report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:3px 6px;"
        "font-size:13px}img{max-width:100%}pre{white-space:pre-wrap}</style></head><body>",
    ]
    for title, body in md_sections:
        parts.append(f"<h2>{html.escape(title)}</h2>")
        parts.append(_md_to_html(body, images))
    parts.append("</body></html>")
    return "\n".join(parts)


def _md_to_html(body: str, images: dict[str, Path]) -> str:
    out: list[str] = []
    table: list[list[str]] = []

    def flush() -> None:
        if table:
            rows = [r for r in table if not all(set(c) <= {"-"} for c in r)]
            out.append("<table>")
            for i, r in enumerate(rows):
                tag = "th" if i == 0 else "td"
                out.append("<tr>" + "".join(f"<{tag}>{html.escape(c)}</{tag}>" for c in r)
                           + "</tr>")
            out.append("</table>")
            table.clear()

    for line in body.splitlines():
        if line.startswith("|"):
            table.append([c.strip() for c in line.strip().strip("|").split("|")])
            continue
        flush()
        if line.startswith("!["):
            name = line[line.index("(") + 1:line.index(")")]
            data = base64.b64encode(images[name].read_bytes()).decode()
            alt = html.escape(line[2:line.index("]")])
            out.append(f"<p><img alt='{alt}' src='data:image/png;base64,{data}'></p>")
        elif line.startswith("- "):
            out.append(f"<p>&bull; {html.escape(line[2:])}</p>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    flush()
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    """``wsn-ugv report``: exit 0 when written, 2 on bad input."""
    from tqdm import tqdm

    t0 = time.monotonic()
    scen = tuple(s for s in args.scenarios.split(",") if s)
    if args.runs < 1:
        print("report: error: --runs must be >= 1", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config)
        for s in scen:
            resolve_scenario(cfg, s)
    except (ConfigError, ValueError) as e:
        print(f"report: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out or time.strftime("runs/report-%Y%m%d-%H%M%S"))
    out.mkdir(parents=True, exist_ok=True)
    total = args.runs * len(scen) + len(scen)
    bar = tqdm(total=total, desc="report", unit="run", file=sys.stderr, disable=args.quiet)
    last = [0]

    def progress(done: int, _total: int) -> None:
        bar.update(done - last[0])
        last[0] = done

    results = run_grid(args.config, args.runs, scen, 1, args.jobs, progress, args.scheduler)
    for rs in results.values():
        for i, r in enumerate(rs):
            r.setdefault("seed", 1 + i)
    table = aggregate(results, args.runs)
    reps: dict[str, int] = {}
    for name in scen:
        seed = _representative(results[name])
        reps[name] = seed
        _trace_run(args.config, name, seed, out / "traces" / name)
        bar.update(1)
    bar.close()

    figs = _scenario_figures(cfg, scen, reps, out)
    prov = provenance({name: resolve_scenario(cfg, name).cfg for name in scen})
    rel = relations(table)
    erows = energy_rows(results)
    frows = figure_rows(results)
    p = out / "j4.png"
    _j4_figure(table, erows, p)
    figs[p.name] = p
    sections = [
        ("Table 1", render_table(table, markdown=True)),
        ("Relations", "\n".join(f"- {'holds' if ok else 'DOES NOT HOLD'}: {t}" for ok, t in rel)),
        ("Figures", "\n\n".join(
            f"![{p.stem}]({p.name})" for p in figs.values()
        ) + "\n\nRepresentative seeds (median J1_true): "
            + ", ".join(f"{k} {v}" for k, v in reps.items()) + "."),
        ("Energy", _energy_md(erows, cfg["energy"]["battery"]) if erows else "no energy data"),
        ("Run figures", _figures_md(frows)),
        ("Provenance", "\n".join(f"- {line}" for line in describe(prov))),
    ]
    md = "# wsn-ugv report\n\n" + "\n\n".join(f"## {t}\n\n{b}" for t, b in sections) + "\n"
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(_html(sections, figs))
    write_json_atomic(out / "report.json", {
        "table1": table, "relations": [{"holds": ok, "text": t} for ok, t in rel],
        "energy": erows, "run_figures": clean(frows), "representative_seeds": reps,
        "figures": sorted(figs),
        "provenance": prov,
        "elapsed_s": time.monotonic() - t0,
    })
    print(f"report: {out / 'report.html'} and report.md ({time.monotonic() - t0:.1f} s)")
    return 0
