"""Faults in virtual time: --fault specs, kill -9 and restart of every process, and the
watchdog's silence in normal operation (Table 1 unchanged)."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.config import load_config, resolve_scenario
from common.system import build_system
from tests import locked
from wsn_ugv.app.faults import Fault, FaultSpecError, parse_faults
from wsn_ugv.app.sim import VirtualRunner
from wsn_ugv.app.table1 import aggregate

ROOT = Path(__file__).resolve().parents[3]


@functools.cache
def _system(name: str = "e"):
    return build_system(resolve_scenario(load_config(), name))


# ------------------------------------------------------------------------------ specs


def test_specs_parse_in_time_order():
    assert parse_faults("restart:base@9, kill:base@8,kill:netem@3.5") == [
        Fault("kill", "netem", 3.5),
        Fault("kill", "base", 8.0),
        Fault("restart", "base", 9.0),
    ]
    # The same instant: kill, then restart (a reboot with no pause).
    assert [f.what for f in parse_faults("kill:sensor@5,restart:sensor@5")] == [
        "kill",
        "restart",
    ]


@pytest.mark.parametrize(
    "spec, says",
    [
        ("", "empty"),
        ("kill:base", "kill:PROC@T"),
        ("stop:base@3", "'stop'"),
        ("kill:robot@3", "'robot'"),
        ("kill:base@soon", "number"),
        ("kill:base@-1", ">= 0"),
        ("kill:base@nan", "finite"),
        ("restart:base@3", "running"),
        ("kill:base@3,kill:base@4", "already dead"),
        ("kill:base@3,,restart:base@4", "kill:PROC@T"),
    ],
)
def test_bad_specs_say_what_is_wrong(spec, says):
    with pytest.raises(FaultSpecError, match=says):
        parse_faults(spec)


@pytest.mark.live
def test_demo_rejects_a_bad_spec_with_exit_2_before_starting_anything(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--out", str(tmp_path / "run"),
         "--fault", "kill:base@3,kill:base@4", "--rerun", "off"],
        capture_output=True, text=True, timeout=120,
    )
    assert p.returncode == 2
    assert "--fault" in p.stderr and "already dead" in p.stderr
    assert not (tmp_path / "run" / "netem.log").exists()


# ------------------------------------------------------------------------------ Table 1


def test_the_watchdog_never_acts_in_table_1_and_table_1_is_unchanged(table1_runs):
    # The scenarios with the longest open-loop stretches (e: up to 3.2 s) and a dry buffer
    # in most runs (c_net, h = 1): the watchdog never acts, and the rows are docs/table1.json's.
    table = json.loads((ROOT / "docs" / "table1.json").read_text())
    runs = {name: table1_runs[name] for name in ("c_net", "e")}
    for name, rs in runs.items():
        assert [r["safe_stops"] for r in rs] == [0] * 20, name
        assert [r["safe_stop_s"] for r in rs] == [0.0] * 20, name
    got = aggregate(runs, 20)
    for name in ("c_net", "e"):
        diff = locked.table_differences(got["scenarios"][name], table["scenarios"][name])
        assert not diff, (name, locked.describe(), diff[:10])


# ------------------------------------------------------------------------------ restarts


def _stop_bound_held(vr: VirtualRunner, bound_s: float) -> None:
    """Every watchdog stop of every boot reached rest within bound_s of the last packet, or
    a fresh packet came back before that."""
    from tests.sensor_node.test_watchdog import _check_every_stop

    for node, slots in zip(vr.nodes, vr.records.boot_slots, strict=True):
        _check_every_stop(node, list(slots), bound_s)


def test_kill_9_of_the_base_and_a_restart_1_s_later_in_5_seeded_runs():
    system = _system("e")
    hNT = system.h * system.N * system.T
    rng = np.random.default_rng(20260208)
    ratios = []
    for seed in range(1, 6):
        t_kill = float(np.round(rng.uniform(1.0, 20.0), 3))
        faults = [Fault("kill", "base", t_kill), Fault("restart", "base", t_kill + 1.0)]
        vr = VirtualRunner(system, seed, faults=faults)
        res = vr.run()
        clean = VirtualRunner(system, seed).run()
        assert res.completed, (seed, t_kill)
        assert len(vr.stations) == 2 and vr.checkpoints > 10
        # The restored station continued the mission: no resync, the odometry covers it all.
        assert vr.station.stats.resyncs == 0
        assert min(vr.station.odometry) == min(clean.station.odometry)
        ratios.append(res.costs_true.J1 / clean.costs_true.J1)
        assert res.costs_true.J1 <= 1.5 * clean.costs_true.J1, (seed, t_kill, ratios[-1])
        _stop_bound_held(vr, hNT + 0.5)
        eff = res.faults[1]
        assert eff["what"] == "restart" and eff["commands_resume_after_s"] is not None
    assert len(ratios) == 5


def test_a_longer_outage_of_the_base_stops_the_robot_and_the_mission_goes_on():
    system = _system("e")
    vr = VirtualRunner(system, 2, faults=parse_faults("kill:base@6,restart:base@13"))
    res = vr.run()
    assert res.completed and res.safe_stops == 1
    kill, restart = res.faults
    hNT = system.h * system.N * system.T
    assert kill["at_rest_after_last_command_s"] <= hNT + 0.5
    assert kill["at_rest_after_s"] <= hNT + 0.5
    assert kill["safe_stops"] == 1 and kill["commands_resume_at"] > 13.0
    assert 0 < restart["commands_resume_after_s"] < 2.0
    assert 0 < restart["measurements_resume_after_s"] < 1.0


def test_a_sensor_reboot_restarts_the_mission_and_old_commands_never_play():
    # A reboot with no pause at an instant when a control packet of the old boot is in
    # flight: the new boot rejects it; the base station resynchronises at the first
    # measurement of the new epoch, and the new robot completes the path from its start.
    system = _system("e")
    vr = VirtualRunner(system, 1, faults=parse_faults("kill:sensor@6.02,restart:sensor@6.02"))
    res = vr.run()
    old, new = vr.nodes
    assert new.epoch > old.epoch
    assert new.stats.control_old_epoch >= 1
    assert vr.station.stats.resyncs == 1 and vr.station.sensor_epoch == new.epoch
    assert res.completed
    # The new robot started at the path start, and its first command came within a round
    # trip or two of its first measurement.
    assert res.records.slots[0].pose == system.pose0  # the last boot's
    assert res.faults[1]["commands_resume_after_s"] < 1.0
    # Every packet the new boot played answers its own samples: played k <= sampled k.
    played = {s.kp for s in res.records.slots if s.kp is not None}
    assert played and max(played) <= new.k_sampled


def test_a_netem_restart_resumes_traffic_without_restarting_either_end():
    system = _system("e")
    vr = VirtualRunner(system, 3, faults=parse_faults("kill:netem@7,restart:netem@8"))
    res = vr.run()
    assert res.completed
    assert len(vr.nodes) == 1 and len(vr.stations) == 1
    assert res.faults[1]["measurements_resume_after_s"] < 1.0
    assert res.faults[1]["commands_resume_after_s"] < 2.0
