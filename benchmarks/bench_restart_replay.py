"""Replays of authentic datagrams around a base-station restart, on the sans-IO cores.

A sensor node and a base station with a key, joined by an ideal network (40 ms each way), in
virtual time. The base station is killed at ``--kill`` s and restarted ``--down`` s later,
fresh or from the snapshot of its last measurement (what ``--resume`` reads); at the restart
an attacker replays one authentic measurement it recorded earlier: one sent while the base
was down, or one of the first seconds of the run. Printed, and written to
``benchmarks/results/restart_replay.json``: the fresh control packets the robot accepted in
the ``--window`` s after the restart, and the station's refusals by reason.

    .venv/bin/python benchmarks/bench_restart_replay.py
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.system import build_system
from sensor_node.node import SensorNode

KEY = bytes(range(32))
MS = 1_000_000


def fresh_commands(node: SensorNode) -> int:
    st = node.stats
    return st.round_trips - st.control_stale - st.control_expired


def run(scenario: str, kill_s: float, down_s: float, window_s: float, restart: str,
        replay: str, seed: int = 1) -> dict:
    system = build_system(resolve_scenario(load_config(None), scenario))
    node = SensorNode(system, seed, epoch=1, key=KEY)
    base: BaseStation | None = BaseStation(system, epoch=1, key=KEY)
    T = system.T_ns
    sent: list[tuple[int, bytes]] = []
    snap: bytes | None = None
    t_kill, t_up = round(kill_s * 1e9), round((kill_s + down_s) * 1e9)
    t_end = t_up + round(window_s * 1e9)
    fresh_at_up = None
    replayed = False
    slot = 0
    while True:
        t = slot * T
        if t >= t_end:
            break
        if base is not None and t >= t_kill and t < t_up:
            base = None
        if base is None and t >= t_up:
            if restart == "resume":
                base = BaseStation.restore(system, snap, epoch=2, key=KEY)
            else:
                base = BaseStation(system, epoch=2, key=KEY)
            fresh_at_up = fresh_commands(node)
            if replay != "none":
                pick = [d for ts, d in sent if (t_kill <= ts < t_up if replay == "down"
                                                else ts < 2e9)]
                base.receive_datagram(pick[len(pick) // 2], t)
                base.datagrams_to_send(t)  # what it answers to a replay is not sent
                replayed = True
        node.sample(t)
        node.actuate(t)
        for data, _ in node.datagrams_to_send(t):
            sent.append((t, data))
            if base is not None:
                base.receive_datagram(data, t + 40 * MS)
                for pkt, _ in base.datagrams_to_send(t + 40 * MS):
                    node.receive_datagram(pkt, t + 80 * MS)
                if hasattr(base, "snapshot") and t < t_kill:
                    snap = base.snapshot() if restart == "resume" else None
        slot += 1
    assert base is not None and fresh_at_up is not None
    return {
        "restart": restart,
        "replay": replay if replayed else "none",
        "fresh_commands_after_restart": fresh_commands(node) - fresh_at_up,
        "station": {"implausible": base.stats.implausible, "stale": base.stats.stale,
                    "old_epoch": base.stats.old_epoch, "rejected": dict(base.decoder.rejected)},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="e")
    p.add_argument("--kill", type=float, default=5.0)
    p.add_argument("--down", type=float, default=10.0)
    p.add_argument("--window", type=float, default=15.0)
    p.add_argument("--json", default="benchmarks/results/restart_replay.json")
    a = p.parse_args()
    rows = [run(a.scenario, a.kill, a.down, a.window, r, rp)
            for r in ("fresh", "resume") for rp in ("none", "down", "early")]
    for r in rows:
        print(f"{r['restart']:6} replay={r['replay']:5} fresh commands in {a.window:.0f} s: "
              f"{r['fresh_commands_after_restart']:3d}  {r['station']}")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({"args": vars(a), "runs": rows}, indent=1))


if __name__ == "__main__":
    main()
