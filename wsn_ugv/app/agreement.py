"""A wall-clock demo against the virtual run of its seed: what they share, and why.

Both are the same sans-IO cores driven by the same seeded samplers, so (1) the packet
schedule is the same: datagram k of each direction gets the same sampled delay and drop
decision (``netem.csv`` against the virtual links' records), whatever the host; (2) the
runs are the same slot by slot until a datagram reaches its receiver's step in another slot
or order than in virtual time (a *crossing*, measured on the run's own traces: see
:func:`compare`); every divergence must be explained by one; (3) with no crossing J1-J4
equal the virtual run's (1e-9 relative). After a crossing the trajectory is another one,
and its indexes are read against the virtual runs of the same seed whose datagrams carry
the excess latency measured in this run (:func:`ensemble`, :func:`index_bounds`).

The wall-clock tests assert (1)-(3) (tests/wsn_ugv/app/test_demo.py); the timing report
measures the rest (:mod:`wsn_ugv.app.selftest.agreement`); on a run folder::

    python -m wsn_ugv.app.agreement RUN --scenario e --seed 6
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from common.config import load_config, resolve_scenario
from common.events import PacketFate
from common.system import build_system
from wsn_ugv.app.sim import RunResult, VirtualRunner, simulate
from wsn_ugv.app.summary import TABLE1_FIGURES

# The indexes compared between the virtual and the wall-clock runs are Table 1's
# (wsn_ugv.app.summary.TABLE1_FIGURES).
__all__ = ["Agreement", "compare", "ensemble", "index_bounds", "index_report", "main"]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


@dataclass
class Agreement:
    """The comparison of one wall-clock run with the virtual run of its seed."""

    schedule_mismatches: list[str]
    compared: dict[str, int]  # datagrams compared per direction
    first_divergent_slot: int | None
    crossings: list[dict[str, Any]]  # datagrams that reached their receiver in another slot
    excess_ms: dict[str, np.ndarray] = field(repr=False)  # measured extra latency per leg
    excess_by_seq: dict[str, dict[int, float]] = field(repr=False)  # ms, per datagram
    virtual: dict[str, Any] = field(repr=False)
    # The first measurement the base station answered differently from virtual time, and
    # whether its input (the measured speeds) already differed: where a divergence began.
    base_divergence: dict[str, Any] | None = None

    @property
    def explained(self) -> bool:
        """No divergence, or one at or after the first crossing datagram's slot."""
        if self.first_divergent_slot is None:
            return True
        return any(c["slot"] <= self.first_divergent_slot for c in self.crossings)

    def describe(self) -> str:
        """One paragraph: the schedule, the divergence, the crossings, the excess latency."""
        ex = {k: (f"p50 {np.median(v):.2f} p99 {np.percentile(v, 99):.2f} ms" if len(v) else "-")
              for k, v in self.excess_ms.items()}
        return (f"schedule: {self.compared} datagrams compared, "
                f"{len(self.schedule_mismatches)} mismatches; first divergent slot "
                f"{self.first_divergent_slot}; {len(self.crossings)} slot crossings "
                f"(first {self.crossings[:3]}); base station first answered differently "
                f"{self.base_divergence}; excess latency {ex}")


def compare(run: Path, scenario: str, seed: int, virtual: RunResult | None = None) -> Agreement:
    """Compare the demo's run folder ``run`` with the virtual run of ``scenario``/``seed``.

    The crossings: a control packet stamped, or read by the sensor node's shell
    (``sensor_receipts.csv``'s ``read_ns``: a loaded kernel may stamp a datagram and queue it
    to the socket later), in another slot than it arrived in virtual time; a measurement
    that reached the base station in another slot; and the base station handling the
    measurements both sensor nodes sent in another sequence (one superseded in a backlog,
    :meth:`base_station.station.BaseStation.receive_batch`, or two reordered).
    """
    if virtual is None:
        virtual = simulate(resolve_scenario(load_config(), scenario), seed)
    if (virtual.system is None or virtual.links is None or virtual.records is None
            or not virtual.records.full):
        raise ValueError("the virtual run kept no records (run it with keep_records)")
    T_ns = virtual.system.T_ns
    slots_w = _rows(run / "sensor_slots.csv")
    t0 = int(slots_w[0]["t_ns"])

    # 1. The packet schedule, datagram by datagram.
    wall: dict[str, dict[int, dict[str, str]]] = {"sc": {}, "ca": {}}
    for r in _rows(run / "netem.csv"):
        if r["duplicate"] == "0":
            wall[r["direction"]][int(r["seq"])] = r
    links = dict(zip(("sc", "ca"), virtual.links, strict=True))
    mismatches: list[str] = []
    compared: dict[str, int] = {}
    vrec: dict[str, dict[int, Any]] = {}
    for d, link in links.items():
        vrec[d] = {rec.seq: rec for rec in link.records if not rec.duplicate}
        common = sorted(set(vrec[d]) & set(wall[d]))
        compared[d] = len(common)
        for k in common:
            w, v = wall[d][k], vrec[d][k]
            got = (bool(int(w["dropped"])), int(w["delay_ns"]) if w["delay_ns"] else None)
            if got != (v.dropped, v.delay_ns):
                mismatches.append(f"{d} seq {k}: wall (dropped, delay ns) {got}, virtual "
                                  f"{(v.dropped, v.delay_ns)}")

    # 2. Slot by slot, and the datagrams that crossed a slot boundary.
    slots_v = virtual.records.slots
    first = None
    for s, (w, v) in enumerate(zip(slots_w, slots_v, strict=False)):
        same = (w["kp"] == ("" if v.kp is None else str(v.kp))
                and w["entry"] == ("" if v.entry is None else str(v.entry))
                and w["dry"] == str(bool(v.dry)) and w["safe_stop"] == str(bool(v.safe_stop))
                and (float(w["u_r"]), float(w["u_l"])) == (float(v.u[0]), float(v.u[1])))
        if not same:
            first = s
            break
    now_w = np.array([int(r["now_ns"]) for r in slots_w]) - t0
    crossings: list[dict[str, Any]] = []
    # The wall clock's own timestamps, per datagram (ns from the sensor's slot 0): when
    # each measurement was taken and reached the base station, when each control packet
    # left the base station and reached the robot; and the virtual run's.
    samples_w = {int(r["k"]): r for r in _rows(run / "sensor_samples.csv")}
    steps_w: dict[int, int] = {}
    sent_w: list[int] = []
    for r in _rows(run / "base_steps.csv"):
        k = int(r["k"])
        if k not in steps_w:
            steps_w[k] = int(r["t_ns"]) - t0
            if r["sent"] == "True":
                sent_w.append(k)
    sends_w = [int(r["t_ns"]) - t0 for r in _rows(run / "base_sends.csv")]
    receipts_w: dict[int, int] = {}
    read_w: dict[int, int] = {}
    for r in _rows(run / "sensor_receipts.csv"):
        k = int(r["k"])
        if k not in receipts_w:
            receipts_w[k] = int(r["t_ns"]) - t0
            # Traces from before the read time was recorded: the stamp stands for it.
            read_w[k] = int(r.get("read_ns") or r["t_ns"]) - t0
    steps_v: dict[int, int] = {}
    sent_v: list[int] = []
    for st in virtual.records.steps:
        if st.k not in steps_v:
            steps_v[st.k] = st.t_ns
            if st.sent:
                sent_v.append(st.k)
    arrivals_v = {k: rec.t_out_ns for k, rec in zip(sent_v, (vrec["ca"][j] for j in
                  sorted(vrec["ca"])), strict=False) if not rec.dropped}
    # A control packet is played from the first slot at or after its arrival (in virtual
    # time network releases come before actuation at one instant). On the wall clock the
    # actuation runs a little after the slot instant, and the shell may read a packet after
    # its stamp: a packet stamped, or read, in another slot than in virtual time counts as
    # a crossing whichever of the instants the node went by.
    for k in sorted(set(receipts_w) & set(arrivals_v)):
        s_v = math.ceil(arrivals_v[k] / T_ns)
        s_nominal = math.ceil(receipts_w[k] / T_ns)
        s_actual = int(np.searchsorted(now_w, receipts_w[k], side="left"))
        s_read = int(np.searchsorted(now_w, read_w[k], side="left"))
        if s_nominal != s_v or s_actual != s_v or s_read != s_v:
            crossings.append({"dir": "ca", "k": k,
                              "slot": min(s_nominal, s_actual, s_read, s_v),
                              "wall_ms": receipts_w[k] / 1e6, "read_ms": read_w[k] / 1e6,
                              "virtual_ms": arrivals_v[k] / 1e6})
    # A measurement reaches the base station in the slot of its arrival.
    for k in sorted(set(steps_w) & set(steps_v)):
        a_w, a_v = steps_w[k], steps_v[k]
        if a_w // T_ns != a_v // T_ns:
            crossings.append({"dir": "sc", "k": k, "slot": int(min(a_w, a_v) // T_ns),
                              "wall_ms": a_w / 1e6, "virtual_ms": a_v / 1e6})
    # The base station answers the measurements in the sequence it handles them: one that
    # is handled on one side only (superseded in a backlog, dropped by a reorder as stale)
    # or in another order is a crossing at its sample's slot.
    # Only measurements both sensor nodes sent as the same datagram count: one the sensor
    # sent on one side only is the sensor's divergence, not the station's.
    sent_both = {int(r["k"]) for r in samples_w.values() if r["seq"]} & {
        s.k for s in virtual.records.samples if s.sent}
    seq_w = {int(r["k"]): int(r["seq"]) for r in samples_w.values() if r["seq"]}
    same = {k for k in sent_both
            if seq_w[k] == next(s.seq for s in virtual.records.samples if s.k == k)}
    order_w = [k for k in steps_w if k in same]
    order_v = [k for k in steps_v if k in same]
    for i in range(max(len(order_w), len(order_v))):
        kw = order_w[i] if i < len(order_w) else None
        kv = order_v[i] if i < len(order_v) else None
        if kw != kv:
            k = min(x for x in (kw, kv) if x is not None)
            crossings.append({"dir": "sc-order", "k": k, "slot": k * virtual.system.N,
                              "wall_k": kw, "virtual_k": kv})
            break
    base_div = _base_divergence(_rows(run / "base_steps.csv"), virtual.records.steps, t0)
    # The excess latency of each leg over the virtual run's timing, from the wall run
    # alone (valid after a divergence too): a measurement's arrival less its sampling
    # instant and sampled delay; a control packet's arrival less the arrival of the
    # measurement it answers, the modelled computing time and its sampled delay.
    compute_ns = virtual.system.cfg["network"]["compute_delay"] * 1e9
    delays = {d: {k: int(r["delay_ns"]) for k, r in wall[d].items() if r["delay_ns"]}
              for d in wall}
    excess: dict[str, dict[int, float]] = {"sc": {}, "ca": {}}
    for k, a_w in steps_w.items():
        smp = samples_w.get(k)
        if smp is not None and smp["seq"] and int(smp["seq"]) in delays["sc"]:
            seq = int(smp["seq"])
            excess["sc"][seq] = (a_w - (int(smp["t_ns"]) - t0) - delays["sc"][seq]) / 1e6
    for j, k in enumerate(sent_w[:len(sends_w)]):
        if k in receipts_w and j in delays["ca"]:
            excess["ca"][j] = (receipts_w[k] - steps_w[k] - compute_ns - delays["ca"][j]) / 1e6
    crossings.sort(key=lambda c: c["slot"])
    return Agreement(mismatches, compared, first, crossings,
                     {d: np.array(list(v.values())) for d, v in excess.items()}, excess,
                     virtual.summary(), base_div)


def _base_divergence(rows: list[dict[str, str]], steps_v: Any, t0: int) -> dict[str, Any] | None:
    """The first sample the base station answered differently on the two sides (its speeds
    in, its estimate and first action out), and whether the input already differed (the
    robot was elsewhere: a divergence of the sensor side) or not (the station computed
    something else from the same input and history: its history differed, or a bug)."""
    wall: dict[int, dict[str, str]] = {}
    for r in rows:
        wall.setdefault(int(r["k"]), r)
    for st in steps_v:
        r = wall.get(st.k)
        if r is None:
            continue
        y_w = (float(r["y_r"]), float(r["y_l"]))
        out_w = (float(r["y_hat_r"]), float(r["y_hat_l"]), float(r["u_first_r"]),
                 float(r["u_first_l"]), r["sent"] == "True")
        out_v = (*map(float, st.y_hat), *map(float, st.u_first), bool(st.sent))
        if y_w != tuple(map(float, st.y)) or out_w != out_v:
            return {"k": st.k, "input_differed": y_w != tuple(map(float, st.y)),
                    "wall_ms": (int(r["t_ns"]) - t0) / 1e6, "virtual_ms": st.t_ns / 1e6}
    return None


class _JitteredLink:
    """A link whose datagram number ``seq`` reaches its receiver ``jitter(seq)`` ns after
    its sampled delay: the same schedule (drops, draws), the host's extra latency on top."""

    def __init__(self, link: Any, jitter_ns: Callable[[int], int]) -> None:
        self._link, self._jitter = link, jitter_ns

    def next_event(self) -> Any:
        """The link's next event, a datagram's own fate late by its jitter (the runner
        schedules its release from the fate)."""
        ev = self._link.next_event()
        if type(ev) is PacketFate and not ev.dropped and not ev.duplicate:
            ev = replace(ev, t_out_ns=ev.t_out_ns + max(0, self._jitter(ev.seq)))
        return ev

    def __getattr__(self, name: str) -> Any:
        return getattr(self._link, name)


def ensemble(scenario: str, seed: int, a: Agreement, members: int = 10,
             redraw: float = 0.25) -> list[dict[str, Any]]:
    """Virtual runs of ``seed`` whose datagrams carry this run's measured excess latency.

    Member 0 replays it: datagram ``seq`` of each direction is late by what the wall-clock
    run measured for its datagram ``seq`` (the same datagram up to the first divergence),
    so it goes through the same slot crossings. Each other member redraws a share
    ``redraw`` of the datagrams' excess from the direction's measured distribution (seeded
    by the member): the trajectories the host's timing could as well have given."""
    system = build_system(resolve_scenario(load_config(), scenario))
    out = []
    for i in range(members):
        vr = VirtualRunner(system, seed)
        for d in ("sc", "ca"):
            measured = a.excess_by_seq[d]
            pool = np.array(list(measured.values()) or [0.0])
            rng = np.random.default_rng([seed, i, d == "ca"])
            default = float(np.median(pool))

            def jitter(seq: int, measured: dict[int, float] = measured,
                       pool: np.ndarray = pool, rng: np.random.Generator = rng, i: int = i,
                       default: float = default) -> int:
                ms = measured.get(seq, default)
                if i > 0 and rng.random() < redraw:
                    ms = float(rng.choice(pool))
                return round(ms * 1e6)

            link = "sc_link" if d == "sc" else "ca_link"
            setattr(vr, link, _JitteredLink(getattr(vr, link), jitter))
        out.append(vr.run().summary())
    return out


def index_bounds(members: list[dict[str, Any]], virtual: dict[str, Any], key: str,
                 resolution: float = 0.0, widen_sd: float = 3.0) -> tuple[float, float]:
    """The interval the wall run's index ``key`` must lie in after a crossing: the
    ensemble's range (the unperturbed virtual run included), widened by ``widen_sd`` of
    its standard deviations and by the index's own resolution (J3 moves in sensing
    periods, J4 in measurements)."""
    vals = np.array([m[key] for m in members] + [virtual[key]], dtype=float)
    pad = widen_sd * float(vals.std(ddof=1)) + resolution
    return float(vals.min() - pad), float(vals.max() + pad)


def index_report(run: Path, scenario: str, seed: int, summary: dict[str, Any],
                 a: Agreement | None = None) -> tuple[Agreement, dict[str, dict[str, Any]]]:
    """Each index of the wall run (``summary``) beside the virtual run's and, after a
    divergence, the interval of the timing ensemble (:func:`ensemble`, :func:`index_bounds`):
    ``{key: {"wall", "virtual", "lo", "hi", "inside"}}`` (the interval None with no
    divergence, where the wall run must equal the virtual run)."""
    if a is None:
        a = compare(run, scenario, seed)
    out: dict[str, dict[str, Any]] = {}
    if a.first_divergent_slot is None:
        for k in TABLE1_FIGURES:
            out[k] = {"wall": summary[k], "virtual": a.virtual[k], "lo": None, "hi": None,
                      "inside": math.isclose(summary[k], a.virtual[k], rel_tol=1e-9)}
        return a, out
    members = ensemble(scenario, seed, a)
    system = build_system(resolve_scenario(load_config(), scenario))
    n_samples = len(_rows(run / "sensor_samples.csv"))
    resolution = {"J3": system.N * system.T, "J4": 100.0 / max(n_samples, 1)}
    for k in TABLE1_FIGURES:
        lo, hi = index_bounds(members, a.virtual, k, resolution.get(k, 0.0))
        out[k] = {"wall": summary[k], "virtual": a.virtual[k], "lo": lo, "hi": hi,
                  "inside": lo <= summary[k] <= hi,
                  "replayed": members[0][k]}
    return a, out


def main(argv: list[str] | None = None) -> int:
    """``python -m wsn_ugv.app.agreement RUN``: a demo's run folder against virtual time."""
    p = argparse.ArgumentParser(prog="python -m wsn_ugv.app.agreement",
                                description="Compare a `wsn-ugv demo` run folder with the "
                                "virtual run of its scenario and seed.")
    p.add_argument("run", type=Path, help="the demo's --out folder")
    p.add_argument("--scenario", default=None, help="default: the run's summary.json")
    p.add_argument("--seed", type=int, default=None, help="default: the run's summary.json")
    args = p.parse_args(argv)
    summary = json.loads((args.run / "summary.json").read_text())
    scenario = args.scenario or summary["scenario"]
    seed = args.seed if args.seed is not None else summary["seed"]
    a, idx = index_report(args.run, scenario, seed, summary)
    print(a.describe())
    for k, v in idx.items():
        band = "" if v["lo"] is None else f", timing ensemble [{v['lo']:.4f}, {v['hi']:.4f}]"
        print(f"  {k} = {v['wall']:.6g}, virtual {v['virtual']:.6g}{band}"
              f"{'' if v['inside'] else '  OUTSIDE'}")
    ok = not a.schedule_mismatches and a.explained
    print("schedule identical, every divergence explained" if ok else
          "NOT EXPLAINED: a bug (the schedule differs or a divergence has no crossing)",
          file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
