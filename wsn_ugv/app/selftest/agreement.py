"""A demo against virtual time: the schedule, the crossings and the indexes in the timing
ensemble (long budget only: a demo is about 25 s).

``wsn-ugv demo --scenario e --seed 6`` runs as a user runs it, on free loopback ports,
over UDP (and over Zenoh peer to peer where Zenoh is installed), and
:mod:`wsn_ugv.app.agreement` compares its run folder with the virtual run of the same
seed: whether the packet schedule is the virtual run's datagram by datagram (the test
suite asserts that, and that every divergence has a crossing), how many datagrams crossed
a slot boundary, the excess latency per leg, the actuation lateness and the round trip,
each beside the host probed beside the process in the same run, and each index J1-J4 beside
the virtual run's and the interval of the virtual runs that carry this run's measured
latency (the timing ensemble). Nothing here is a pass/fail (docs/testing.md).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

from wsn_ugv.app import agreement
from wsn_ugv.app.selftest import Context
from wsn_ugv.app.selftest.report import Figure, Section, host_figures

NAME = "agreement"
TITLE = "A demo against virtual time: the indexes in the timing ensemble"
SCENARIO = "e"
#: A seed whose virtual-time J1, J2 and J4 lie in the middle of the 20-seed range.
SEED = 6
#: Ports a demo takes from its --port-base (wsn_ugv/app/demo.py).
PORTS = 5


def free_port_base(n: int = PORTS, start: int = 20000, stop: int = 60000) -> int:
    """A port P with P..P+n-1 free on 127.0.0.1 for UDP and TCP (Zenoh) a moment ago."""
    for base in range(start, stop, 97):
        socks: list[socket.socket] = []
        try:
            for p in range(base, base + n):
                for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                    s = socket.socket(socket.AF_INET, kind)
                    socks.append(s)
                    s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {n} consecutive free loopback ports in {start}..{stop}")


def _us_to_ms(v: float | None) -> float | None:
    return None if v is None else v / 1e3


def _demo(workdir: Path, transport: str) -> tuple[Path, dict[str, Any]]:
    run = workdir / transport
    argv = [sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--scenario", SCENARIO,
            "--seed", str(SEED), "--out", str(run), "--port-base", str(free_port_base()),
            "--rerun", "off", "--transport", transport]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    summary_file = run / "summary.json"
    if not summary_file.exists():
        raise RuntimeError(f"the {transport} demo wrote no summary (exit {p.returncode}): "
                           f"{(p.stdout + p.stderr)[-500:]}")
    return run, json.loads(summary_file.read_text())


def _lateness_ms(run: Path) -> list[float]:
    with (run / "sensor_slots.csv").open() as f:
        return [(int(r["now_ns"]) - int(r["t_ns"])) / 1e6 for r in csv.DictReader(f)]


def figures_of(run: Path, summary: dict[str, Any], transport: str) -> tuple[list[Figure],
                                                                          dict[str, Any]]:
    """The figures and facts of one demo run folder against virtual time."""
    a, idx = agreement.index_report(run, SCENARIO, SEED, summary)
    ctx = {"transport": transport, "scenario": SCENARIO, "seed": SEED}
    hosts = summary.get("host") or {}
    s50, s99 = map(_us_to_ms, host_figures(hosts.get("sensor")))
    b50, b99 = map(_us_to_ms, host_figures(hosts.get("base")))
    n50, n99 = map(_us_to_ms, host_figures(hosts.get("netem")))
    figs = [
        Figure.of("excess_latency_sc", "ms", a.excess_ms["sc"].tolist(), base_p50=b50,
                  base_p99=b99, baseline="host timer wake-up beside the base station",
                  context=ctx, note="a measurement's arrival at the base station less its "
                  "sampling instant and its sampled delay"),
        Figure.of("excess_latency_ca", "ms", a.excess_ms["ca"].tolist(), base_p50=s50,
                  base_p99=s99, baseline="host timer wake-up beside the sensor node",
                  context=ctx, note="a control packet's arrival at the robot less the "
                  "measurement's arrival, the modelled computing time and its sampled delay"),
        Figure.of("actuation_lateness", "ms", _lateness_ms(run), base_p50=s50, base_p99=s99,
                  baseline="host timer wake-up beside the sensor node", context=ctx),
    ]
    rtt = summary.get("rtt_ms") or {}
    figs.append(Figure("round_trip", "ms", int(rtt.get("n") or 0), rtt.get("p50"),
                       rtt.get("p99"), rtt.get("max"), base_p50=n50, base_p99=n99,
                       baseline="host timer wake-up beside the proxy", context=ctx,
                       note="(1) on the sensor node's clock; the link model alone gives "
                       "at least eta_sc + eta_ca and at most the caps plus computing"))
    for k, v in idx.items():
        fctx = dict(ctx)
        if v["lo"] is not None:
            fctx.update(ensemble_lo=round(v["lo"], 6), ensemble_hi=round(v["hi"], 6),
                        inside=v["inside"])
        figs.append(Figure(k, "1", 1, v["wall"], None, None, baseline="virtual run",
                           base_p50=v["virtual"], context=fctx,
                           note="equal to the virtual run's (1e-9) with no divergence; else "
                           "read against the timing ensemble's interval"))
    facts = {
        f"{transport}: schedule": f"{a.compared} datagrams compared, "
                                  f"{len(a.schedule_mismatches)} differ from virtual time",
        f"{transport}: first divergent slot": a.first_divergent_slot,
        f"{transport}: slot crossings": f"{len(a.crossings)} (first {a.crossings[:3]})",
        f"{transport}: every divergence explained": a.explained,
        f"{transport}: completed": summary.get("completed"),
    }
    return figs, facts


def measure(ctx: Context) -> Section:
    """One demo over UDP (and one over Zenoh where it is installed), against virtual time."""
    transports = ["udp"]
    if ctx.budget == "long" and importlib.util.find_spec("zenoh") is not None:
        transports.append("zenoh")
    section = Section(NAME, TITLE)
    for tr in transports:
        run, summary = _demo(ctx.workdir, tr)
        figs, facts = figures_of(run, summary, tr)
        section.figures += figs
        section.facts.update(facts)
        if section.host is None:
            section.host = (summary.get("host") or {}).get("sensor")
    return section
