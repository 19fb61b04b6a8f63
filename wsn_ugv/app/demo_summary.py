"""The demo's summary: ``summary.json`` of a run folder from the processes' summaries and
traces (the figures of :mod:`wsn_ugv.app.summary`, computed by the same
:func:`~wsn_ugv.app.summary.summarize_run` as in virtual time),
the timeline of the boots, the energy and the printed lines; ``wsn-ugv summarize``.
"""


from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from common.config import ConfigError, load_config, resolve_scenario
from common.energy import energy_brief, energy_summary, expand_sizes
from common.system import build_system
from wsn_io.args import add_config_argument
from wsn_io.files import write_json_atomic
from wsn_io.hostprobe import host_limited
from wsn_ugv.app.attack import Attack
from wsn_ugv.app.faults import Timeline
from wsn_ugv.app.summary import (
    RunData,
    figure_values,
    figures_for,
    printed_line,
    summarize_run,
    units,
)

if TYPE_CHECKING:
    from wsn_ugv.app.demo_supervisor import Malformed


def _read_csv(path: Path) -> list[dict[str, str]]:
    try:
        with open(path, newline="") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def demo_timeline(out: Path, n_boots: int, t0_ns: int, T: float) -> Timeline:
    """The per-slot timeline of every sensor boot and the base's measurement arrivals, from
    the run folder's traces (times in s from ``t0_ns``), for :func:`fault_effects`."""
    files = [out / f"sensor_slots.boot{i}.csv" for i in range(n_boots - 1)]
    files.append(out / "sensor_slots.csv")
    t, boot, kp, w, safe = [], [], [], [], []
    for b, path in enumerate(files):
        for r in _read_csv(path):
            try:
                row = ((int(r["t_ns"]) - t0_ns) / 1e9,
                       int(r["kp"]) if r["kp"] not in ("", None) else -1,
                       (float(r["w_r"]), float(r["w_l"])))
            except (KeyError, ValueError, TypeError):
                # A row cut short by a kill -9 (csv gives None for its missing fields): left
                # out whole, so the columns stay aligned.
                continue
            t.append(row[0])
            kp.append(row[1])
            w.append(row[2])
            safe.append(r.get("safe_stop") in ("True", "1", "true"))
            boot.append(b)
    meas = []
    for r in _read_csv(out / "base_steps.csv"):
        try:
            meas.append((int(r["t_ns"]) - t0_ns) / 1e9)
        except (KeyError, ValueError, TypeError):
            continue
    return Timeline(
        t=np.array(t, dtype=float),
        boot=np.array(boot, dtype=int),
        kp=np.array(kp, dtype=int),
        w=np.array(w, dtype=float).reshape(-1, 2),
        safe=np.array(safe, dtype=bool),
        meas_t=np.sort(np.array(meas, dtype=float)),
        T=T,
    )


def safe_stop_counts(tl: Timeline) -> tuple[int, float]:
    """(safe stops, seconds under the watchdog) over every boot of a timeline."""
    if len(tl.t) == 0:
        return 0, 0.0
    starts = tl.safe.copy()
    starts[1:] &= ~tl.safe[:-1] | (tl.boot[1:] != tl.boot[:-1])
    return int(starts.sum()), float(tl.safe.sum() * tl.T)


def _load(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _packets(
    netem: dict[str, Any] | None, sensor: dict[str, Any] | None, base: dict[str, Any] | None
) -> dict[str, dict[str, int | None]]:
    out: dict[str, dict[str, int | None]] = {}
    links = (netem or {}).get("links", {})
    sent = {"sc": (sensor or {}).get("sent"), "ca": (base or {}).get("sent")}
    for d in ("sc", "ca"):
        ln = links.get(d, {})
        out[d] = {
            "sent": sent[d],
            "received_by_proxy": ln.get("received"),
            "delivered": ln.get("delivered"),
            "dropped": ln.get("dropped"),
            "reordered": ln.get("reordered"),
            "duplicated": ln.get("duplicated"),
        }
    return out


def build_summary(
    system: Any,
    out: Path,
    seed: int,
    addr: dict[str, str],
    codes: dict[str, int],
    failures: list[str],
    fuzz: Malformed | None,
    t_wall0: float,
    attack: Attack | None = None,
    restarted: Iterable[str] = (),
) -> dict[str, Any]:
    """summary.json of a run folder: J1-J4 (40)-(43) from the processes' own summaries,
    the packet counts, the timing and what went wrong. ``restarted``: the processes that
    ``--fault`` started again (their summaries cover their last boot)."""
    sensor = _load(out / "sensor_summary.json")
    base = _load(out / "base_summary.json")
    netem = _load(out / "netem_stats.json")
    from wsn_ugv.app.provenance import provenance

    summary: dict[str, Any] = {
        "scenario": system.scenario.name,
        "seed": seed,
        "provenance": provenance({system.scenario.name: system.cfg}),
        "transport": ((sensor or {}).get("transport") or {}).get("transport", "udp"),
        "addresses": addr,
        "exit_codes": codes,
        "wall_time_s": time.time() - t_wall0,
    }
    if sensor is None or base is None:
        failures.append("a process left no summary")
        summary.update({"completed": False, "ok": False, "failures": failures})
        return summary
    start = sensor["start_ns"]
    truth = sensor["truth"]
    data = RunData(
        odometry={int(k): tuple(v) for k, v in base["odometry"].items()},
        done_k=base["done_k"],
        d_hat={int(k): v for k, v in base["d_hat"].items()},
        slot=np.array(truth["slot"], dtype=int),
        true_pose=np.array(truth["pose"]),
        true_d=np.array(truth["d"]),
        final_xy=tuple(truth["final_xy"]),
        t_start=sensor["t_start"],
        sc_sends=np.array(sensor["sends"]),
        # (A base station that outlived a sensor reboot also sent before this boot's slot 0.)
        ca_sends=np.array(
            [(t - start) / 1e9 for t in base["sends_ns"] if t >= start], dtype=float
        ),
        t_end=sensor["slots"] * system.T,
    )
    st = summarize_run(system, data)
    packets = _packets(netem, sensor, base)
    counts = {
        "dry_slots": sensor.get("dry_slots"),
        "round_trips": sensor.get("round_trips"),
        "late_round_trips": sensor.get("late_round_trips"),
        # The last boot's; the demo recounts them over every boot from the traces.
        "safe_stops": sensor.get("safe_stops"),
        "safe_stop_s": sensor.get("safe_stop_s"),
        "packets": packets,
    }
    summary.update(
        {
            **figure_values(st, counts),
            "units": units(),
            "packets": packets,
            "rejected": {
                "sensor": sum(sensor["rejected"].values()),
                "base": sum(base["rejected"].values()),
                "by_reason": {"sensor": sensor["rejected"], "base": base["rejected"]},
            },
            # Every refusal of each process by reason, its own checks included (the station's
            # implausible, stale, old_epoch, superseded; the node's control_*).
            "refused": {"sensor": sensor.get("refused"), "base": base.get("refused")},
            "malformed_sent": fuzz.sent if fuzz else 0,
            "auth": {
                "sensor": sensor.get("auth"),
                "base": base.get("auth"),
                "key_mismatch": any(
                    (p.get("auth") or {}).get("key_mismatch") for p in (sensor, base)
                ),
            },
            "lateness_ms": sensor["lateness_ms"],
            "rtt_ms": sensor["rtt_ms"],
            "stalls": {
                "sensor": _stall_brief(sensor.get("stalls")),
                "netem": _stall_brief((netem or {}).get("stall_monitor")),
            },
            "netem_added_error_us": (netem or {}).get("added_error_us"),
            **_host_fields(sensor, base, netem),
            "base_compute_ms": base.get("compute_ms"),
            "resyncs": base.get("resyncs"),
            "old_epoch": {"sensor": sensor.get("old_epoch"), "base": base.get("old_epoch")},
        }
    )
    summary["energy"] = demo_energy(system, sensor, base)
    if summary["auth"]["key_mismatch"]:
        failures.append(
            "auth.key_mismatch: a process rejected every datagram of its peer for its MAC "
            "(different keys, or a key on one side only)"
        )
    if attack is not None:
        summary["attack"] = attack.report(
            {"sensor": sensor.get("rejected"), "base": base.get("rejected")}, restarted
        )
        if not summary["attack"]["matched"]:
            failures.append(
                "attack: the rejections counted differ from what was sent "
                f"(expected {summary['attack']['expected_rejected']}, "
                f"observed {summary['attack']['observed_rejected']})"
            )
    if not st.completed:
        failures.append("the robot did not complete the path")
    summary["failures"] = failures
    summary["ok"] = not failures
    return summary


def summary_rows(s: dict[str, Any]) -> list[tuple[str, str]]:
    """Every figure of a summary as (name, value with its unit), in order: what the demo
    shows in the live view (:meth:`wsn_io.viz.RerunSink.log_summary`)."""
    return [(f.name, f.format(s.get(f.name))) for f in figures_for("summary")]


def demo_energy(system: Any, sensor: dict, base: dict) -> dict[str, Any] | None:
    """The ``energy`` section (common/energy.py) from the datagram sizes the two processes
    counted and the sensor's per-slot truth; None for summaries that predate the counts.

    A resumed base station counts its own boot only, so after a base restart its radio
    figures cover the last boot.
    """
    sizes_s, sizes_b = sensor.get("datagram_bytes"), base.get("datagram_bytes")
    truth = sensor["truth"]
    if sizes_s is None or sizes_b is None or "u" not in truth:
        return None
    n = len(truth["u"])
    return energy_summary(
        system.cfg,
        expand_sizes(sizes_s["sent"]),
        expand_sizes(sizes_s["received"]),
        expand_sizes(sizes_b["sent"]),
        expand_sizes(sizes_b["received"]),
        sensor["slots"] * system.T,
        sum(sizes_s["sent"].values()),
        np.array(truth["u"], dtype=float).reshape(n, 2),
        np.array(truth["w"], dtype=float).reshape(n, 2),
        np.array(truth["d"], dtype=float),
    )


def add_summarize_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of `wsn-ugv summarize`."""
    p.add_argument("folder", help="a run folder with sensor_summary.json and base_summary.json")
    p.add_argument("--scenario", default="e")
    add_config_argument(p)
    p.add_argument("--json", default=None, metavar="FILE", help="also write the summary here")


def run_summarize(args: argparse.Namespace) -> int:
    """`wsn-ugv summarize DIR`: summary.json for a run made by separate processes."""
    try:
        cfg = load_config(args.config)
        system = build_system(resolve_scenario(cfg, args.scenario))
    except ConfigError as e:
        print(f"summarize: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.folder)
    sensor = _load(out / "sensor_summary.json") or {}
    base = _load(out / "base_summary.json") or {}
    addr = {"sensor": sensor.get("listen"), "base": base.get("listen")}
    summary = build_summary(
        system, out, sensor.get("seed", cfg["run"]["seed"]), addr, {}, [], None, time.time()
    )
    summary.pop("wall_time_s", None)
    write_json_atomic(out / "summary.json", summary)
    if args.json:
        write_json_atomic(args.json, summary)
    print_summary(summary, out)
    return 0 if summary["ok"] else 1


def _host_brief(host: dict | None) -> dict | None:
    """A process's host probe without the stall windows."""
    if not host:
        return None
    out = dict(host)
    if "stalls" in out:
        out["stalls"] = {k: v for k, v in out["stalls"].items() if k != "windows_ns"}
    return out


def _host_fields(sensor: dict, base: dict, netem: dict | None) -> dict:
    """``host`` (each process's probe), the ratios of the product's p99s to the host's p99
    in the same run, and ``host_limited``: whether the worse host timer p99 of the proxy and
    the sensor node exceeded HOST_NOISE_SHARE of the mean emulated delay."""
    netem = netem or {}
    hosts = {"sensor": sensor.get("host"), "base": base.get("host"), "netem": netem.get("host")}
    # The two whose timers are the emulation: the proxy's releases and the actuator's slots
    # (the base station answers on arrival, at normal priority; its probe is reported too).
    p99s = [h["timer_wake_us"]["p99"] for k, h in hosts.items()
            if k != "base" and h and (h.get("timer_wake_us") or {}).get("p99") is not None]
    links = (netem.get("links") or {}).values()
    means = [(ls["delay_ms"]["mean"], ls["delivered"]) for ls in links
             if (ls.get("delay_ms") or {}).get("mean") is not None and ls.get("delivered")]
    n = sum(k for _, k in means)
    mean_s = sum(m * k for m, k in means) / n / 1e3 if n else None
    worst = {"timer_wake_us": {"p99": max(p99s)}} if p99s else {}
    return {
        "host": {k: _host_brief(v) for k, v in hosts.items()},
        "lateness_over_host_p99": sensor.get("lateness_over_host_p99"),
        "netem_added_error_over_host_p99": netem.get("added_error_over_host_p99"),
        **host_limited(worst, mean_s),
    }


def _stall_brief(m: dict[str, Any] | None) -> dict[str, Any] | None:
    if not m:
        return None
    return {k: m.get(k) for k in ("stalls", "stall_max_ms", "stall_total_ms", "by_kind")}


def print_summary(s: dict[str, Any], out: Path) -> None:
    """The demo's summary as a few lines on stdout."""
    def f(v: Any, nd: int = 2) -> str:
        return "n/a" if v is None else f"{v:.{nd}f}"

    print(f"demo: scenario {s['scenario']} {'completed' if s.get('completed') else 'FAILED'}")
    if s.get("provenance"):
        from wsn_ugv.app.provenance import describe

        for line in describe(s["provenance"]):
            print("  " + line)
    if "J1" in s:
        print(
            f"  J1 = {f(s['J1'])} mm  J2 = {f(s['J2'])} mm  J3 = {f(s['J3'])} s  "
            f"J4 = {f(s['J4'])} %   (true pose: J1 = {f(s['J1_true'])}, "
            f"J2 = {f(s['J2_true'])} mm)"
        )
        print("  " + printed_line(s))
        lat, rtt = s["lateness_ms"], s["rtt_ms"]
        print(
            f"  actuation lateness p50 {f(lat['p50'], 3)} p99 {f(lat['p99'], 3)} "
            f"max {f(lat['max'], 3)} ms; rtt p50 {f(rtt['p50'], 1)} p99 {f(rtt['p99'], 1)} "
            f"max {f(rtt['max'], 1)} ms"
        )
        for d, p in s["packets"].items():
            print(
                f"  {d}: sent {p['sent']} delivered {p['delivered']} dropped {p['dropped']} "
                f"reordered {p['reordered']}"
            )
        if s.get("energy"):
            print("  " + energy_brief(s["energy"]))
        print(
            f"  rejected malformed datagrams: sensor {s['rejected']['sensor']}, "
            f"base {s['rejected']['base']} (sent {s['malformed_sent']})"
        )
        refused = {
            name: {r: n for r, n in (by or {}).items() if n}
            for name, by in s.get("refused", {}).items()
        }
        if any(refused.values()):
            print(f"  refused by reason: {refused}")
        if "attack" in s:
            a = s["attack"]
            print(
                f"  attack: sent {a['total']} ({a['sent']}); rejected as expected: "
                f"{'yes' if a['matched'] else 'NO'} {a['observed_rejected']}"
            )
    for msg in s.get("failures", []):
        print(f"  failure: {msg}")
    print(f"  run folder: {out}  (summary.json)")
    if s.get("rerun", {}).get("hint"):
        print(f"  {s['rerun']['hint']}")
