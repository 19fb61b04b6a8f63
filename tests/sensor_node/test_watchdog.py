"""The actuator's safety watchdog: when the commands stop, the robot stops, gently and in time.

The bound of issue 8: both true wheel speeds below 0.05 rad/s within h N T + 0.5 s of the last
packet received; a bounded deceleration; a resume at the next fresh packet; never acting in
normal operation (Table 1 unchanged: see tests/wsn_ugv/app/test_faults.py).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from common.actuation import SafetyRule, safe_action
from common.config import ConfigError, load_config, resolve_scenario
from common.system import build_system
from common.wire import ControlPacket, encode
from sensor_node.node import SensorNode
from tests.cores import Tap
from wsn_ugv.app.faults import REST_SPEED, parse_faults
from wsn_ugv.app.sim import VirtualRunner

ROOT = Path(__file__).resolve().parents[2]


@functools.cache
def _system(name: str = "e", config: str | None = None):
    return build_system(resolve_scenario(load_config(config), name))


def _hNT(system) -> float:
    return system.h * system.N * system.T


def _rest_after(played: list, t_from_ns: int) -> float | None:
    """Seconds from t_from_ns until both true wheel speeds are (and stay) < 0.05 rad/s."""
    slots = [s for s in played if s.t_ns >= t_from_ns]
    for i, s in enumerate(slots):
        if all(max(abs(x.w[0]), abs(x.w[1])) < REST_SPEED for x in slots[i:]):
            return (s.t_ns - t_from_ns) / 1e9
    return None


# ------------------------------------------------------------------------------ the rule


def test_the_rule_acts_at_the_open_loop_limit_or_when_dry_and_ramps_to_zero():
    rule = SafetyRule(open_slots=35, ramp_slots=5, stop_when_dry=True)
    # A packet answering k = 10 (N = 2, L = 40 actions) that started playing at slot 22.
    assert rule.trigger_slot(10, 22, 40, 2) == 22 + 35
    # One that started late (slot 50): the buffer runs dry at 10 * 2 + 40 = 60 first.
    assert rule.trigger_slot(10, 50, 40, 2) == 60
    # Without packet-based control the dry buffer is ZOH as designed (c_net): time only.
    assert SafetyRule(35, 5, False).trigger_slot(10, 50, 40, 2) == 85
    acts = np.tile([[6.0, 3.0]], (40, 1))
    acts[:, 0] += np.arange(40) * 0.1  # the planned actions change slot by slot
    u0 = acts[56 - 20]  # the action of slot 56, the last before the watchdog (slot 57)
    scales = []
    for s in range(55, 64):
        u, _, _, sc = safe_action(acts, 10, 22, s, 2, "hold", rule)
        scales.append(sc)
        if s < 57:
            np.testing.assert_array_equal(u, acts[s - 20])
        else:
            # Both wheels scaled by one factor: the robot slows along its arc, no swerve.
            np.testing.assert_allclose(u, u0 * sc)
    assert scales == [1.0, 1.0, 0.8, 0.6, 0.4, 0.2, 0.0, 0.0, 0.0]
    # Before any packet: 0 V, and the watchdog is not involved.
    assert safe_action(None, None, None, 100, 2, "hold", rule)[3] == 1.0


def test_the_default_stops_in_time_by_construction():
    cfg = load_config()
    system = _system()
    rule = SafetyRule.from_config(cfg, system.T, packet_based=True)
    # The last packet arrives at most T before the slot it starts at; then open_slots, the
    # ramp; the motor's own decay (about 0.3 s from full speed) must fit in what is left.
    braked = (1 + rule.open_slots + rule.ramp_slots - 1) * system.T
    assert braked + 0.3 <= _hNT(system) + 0.5
    assert cfg["safety"]["max_open_loop"] <= _hNT(system)


def test_max_open_loop_beyond_the_packet_plan_is_a_config_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[safety]\nmax_open_loop = 4.5\n")
    with pytest.raises(ConfigError, match="max_open_loop"):
        load_config(bad)
    bad.write_text("[safety]\nramp_time = 0.0\n")
    with pytest.raises(ConfigError, match="ramp_time"):
        load_config(bad)


# ------------------------------------------------------------------------------ at the node


def _node_with_one_packet(system, first_slot_time_ns: int = 0):
    """A node that has sampled k = 0 and got one fresh packet (7 V and 5 V) for it."""
    node = Tap(SensorNode(system, seed=1, epoch=7))
    node.sample(0)
    pkt = ControlPacket.from_array(
        node.robot, 0, 0, 0, np.tile([[7.0, 5.0]], (node.L, 1)), node.N, sensor_epoch=7
    )
    assert node.receive(encode(pkt), first_slot_time_ns) is not None
    return node, pkt


def _run_slots(node: SensorNode, n: int, every: int | None = None, data: bytes | None = None):
    for _ in range(n):
        t = node.get_timer()
        if every and data is not None and node.slot % every == 0:
            node.receive_datagram(data, t - 1000)
        node.sample(t)
        node.actuate(t)


def test_stale_packets_do_not_feed_the_watchdog():
    # The same packet again and again (a replay, or a duplicate from the network) is stale:
    # it must not hold the watchdog off, or a stuck link would drive on forever.
    system = _system()
    node, pkt = _node_with_one_packet(system)
    _run_slots(node, 60, every=5, data=encode(pkt))
    # Stale while its plan lasts, then expired as well (its whole plan in the past).
    assert node.stats.control_stale >= 6 and node.stats.control_expired >= 3
    wd = node.watchdog
    assert wd.safe_stops == 1
    stop = wd.events[0]
    assert stop.kind == "stop" and stop.reason == "open_loop"
    assert stop.slot == wd.rule.open_slots  # counted from the one fresh packet (slot 0)


def test_a_fresh_packet_resumes_and_the_robot_was_braked_meanwhile():
    system = _system()
    node, _ = _node_with_one_packet(system)
    _run_slots(node, 50)
    wd = node.watchdog
    assert wd.active and wd.safe_stops == 1
    braked = [s for s in node.slots if s.safe_stop and s.u == (0.0, 0.0)]
    assert braked and all(s.safe_stop for s in node.slots[braked[0].slot :])
    # A newer packet (answering the sample just taken): played from the next slot.
    k = node.k_sampled
    pkt = ControlPacket.from_array(
        node.robot, 1, k, 0, np.tile([[4.0, 4.0]], (node.L, 1)), node.N, sensor_epoch=7
    )
    node.receive_datagram(encode(pkt), node.get_timer() - 1000)
    _run_slots(node, 3)
    assert not wd.active and [e.kind for e in wd.events] == ["stop", "resume"]
    assert node.slots[-1].u == (4.0, 4.0) and not node.slots[-1].safe_stop
    assert wd.safe_stop_s == pytest.approx(sum(s.safe_stop for s in node.slots) * system.T)


def test_a_dry_buffer_stops_the_robot_when_the_plan_ends_first():
    # A packet that took 1.5 s to arrive: its plan ends (slot 40) before the open-loop limit.
    system = _system()
    node = Tap(SensorNode(system, seed=1))
    for _ in range(15):
        t = node.get_timer()
        node.sample(t)
        node.actuate(t)
    pkt = ControlPacket.from_array(node.robot, 0, 0, 0, np.full((node.L, 2), 6.0), node.N)
    node.receive_datagram(encode(pkt), node.get_timer() - 1000)
    _run_slots(node, 40)
    ev = node.watchdog.events[0]
    assert (ev.kind, ev.reason, ev.slot) == ("stop", "dry", node.L)


# ------------------------------------------------------------------------------ in a run


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_with_the_base_silenced_the_robot_stops_within_the_bound(seed):
    # The base station dies at t = 8 s and never comes back: no control packet after that.
    system = _system()
    vr = VirtualRunner(system, seed, faults=parse_faults("kill:base@8"))
    res = vr.run()
    node = vr.node
    wd = node.watchdog
    assert wd.safe_stops == 1 and wd.events[0].reason == "open_loop"
    last_ns = wd.events[0].fresh_ns
    assert last_ns is not None and last_ns <= 8e9
    slots = list(res.records.slots)
    t_rest = _rest_after(slots, last_ns)
    assert t_rest is not None and t_rest <= _hNT(system) + 0.5, t_rest
    # It stays at rest: braked, 0 V, to the end of the run.
    after = [s for s in slots if s.t_ns >= last_ns + (_hNT(system) + 0.5) * 1e9]
    assert after and all(s.safe_stop and s.u == (0.0, 0.0) for s in after)
    assert max(max(abs(s.w[0]), abs(s.w[1])) for s in after) < REST_SPEED
    assert max(max(abs(s.w[0]), abs(s.w[1])) for s in after[10:]) < 1e-4  # and decays to 0
    # Bounded deceleration: the drive falls linearly in ramp_time, so a wheel decelerates at
    # most K (u_max + |d|) / ramp_time (|d| <= 3 sigma): 3.7 rad/s^2 with the defaults.
    cfg = system.cfg
    bound = cfg["plant"]["K"] * (cfg["plant"]["u_max"] + 3 * cfg["disturbance"]["rms"])
    bound /= cfg["safety"]["ramp_time"]
    w = np.array([s.w for s in slots])
    safe = np.array([s.safe_stop for s in slots])
    decel = -np.diff(w, axis=0)[safe[:-1]] / system.T
    assert decel.max() <= bound, (decel.max(), bound)
    summary = res.summary()
    assert summary["safe_stops"] == 1
    assert summary["safe_stop_s"] == pytest.approx(safe.sum() * system.T)
    eff = summary["faults"][0]
    assert eff["at_rest_after_last_command_s"] <= _hNT(system) + 0.5


def test_heavy_loss_no_longer_drives_off(tmp_path):
    # Issue 8 on main: J1_true 11-60 m and up to 0.52 m from the path; the robot drove off.
    cfg = tmp_path / "heavy.toml"
    cfg.write_text("[network.sc]\nloss = 0.5\n[network.ca]\nloss = 0.9\n")
    system = _system("e", str(cfg))
    for seed in (1, 2, 3):
        res = VirtualRunner(system, seed).run()
        xy = np.array([s.pose[:2] for s in res.records.slots])
        far = float(system.path.distance(xy).max())
        assert far < 0.1, (seed, far)
        assert res.safe_stops >= 1
        # Every stop met the bound (from the last fresh packet before it), unless a fresh
        # packet resumed the robot before the bound was up.
        _check_every_stop(res.node, list(res.records.slots), _hNT(system) + 0.5)


def _check_every_stop(node: SensorNode, slots: list, bound_s: float) -> int:
    events = node.watchdog.events
    n = 0
    for i, ev in enumerate(events):
        if ev.kind != "stop":
            continue
        end = events[i + 1].slot if i + 1 < len(events) else len(slots)
        deadline = ev.fresh_ns + bound_s * 1e9
        window = slots[ev.slot : end]
        if window and window[-1].t_ns < deadline and end < len(slots):
            continue  # resumed in time
        rest = [
            s for s in window if s.t_ns <= deadline and max(abs(s.w[0]), abs(s.w[1])) < REST_SPEED
        ]
        assert rest, f"stop at slot {ev.slot}: not at rest {bound_s} s after the last packet"
        n += 1
    return n


def test_defaults_toml_documents_the_safety_section():
    text = (ROOT / "common" / "defaults.toml").read_text()
    assert "[safety]" in text and "max_open_loop" in text and "ramp_time" in text
    assert json.loads(json.dumps(load_config()["safety"])) == {
        "max_open_loop": 3.5,
        "ramp_time": 0.5,
    }
