"""Graceful degradation past NT (issue 9; docs/design.md, "Degradation past NT").

The paper's loop assumes tau_max < NT. The targets, in a cheap form (5 seeds; the
20-seed figures are in docs/design.md): scenario e with the same delays both ways stays
within 1.1x of the default network's J1_true at a mean one-way delay of 0.15 s and
within 1.5x at 0.3 s (1.5 NT), every run completing; beyond the limit no run leaves
the path by more than 0.25 m.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from common.config import load_config, resolve_scenario, with_overrides
from common.system import build_system
from wsn_ugv.app.sim import RunResult, VirtualRunner

SEEDS = range(1, 6)


def _net(eta: float, phi: float, cap: float) -> tuple:
    return tuple(
        (f"network.{d}.{k}", v) for d in ("sc", "ca") for k, v in zip(
            ("eta", "phi", "cap"), (eta, phi, cap), strict=True)
    )


@functools.cache
def _system(over: tuple = ()):
    cfg = with_overrides(load_config(), "e", dict(over))
    return build_system(resolve_scenario(cfg, "e"))


@functools.cache
def _run(over: tuple, seed: int) -> RunResult:
    return VirtualRunner(_system(over), seed).run()


def _j1_true(over: tuple) -> float:
    return float(np.mean([_run(over, s).costs_true.J1 for s in SEEDS]))


@pytest.mark.parametrize(
    "eta, phi, cap, bound",
    [
        (0.05, 0.1, 0.6, 1.1),  # mean one-way 0.15 s; the paper's loop: 2.4x, 1 in 20 fails
        (0.05, 0.25, 3.0, 1.5),  # 0.3 s = 1.5 NT; the paper's loop: 9x, 2 in 10 fail
    ],
)
def test_past_nt_tracking_degrades_gracefully(eta, phi, cap, bound):
    over = _net(eta, phi, cap)
    runs = [_run(over, s) for s in SEEDS]
    assert all(r.completed for r in runs)
    assert _j1_true(over) <= bound * _j1_true(())
    assert max(r.max_path_error_m for r in runs) <= 0.1
    # Packets did start playing well after NT, and the station knew it.
    assert all(r.station.past_nt() for r in runs)


@pytest.mark.parametrize(
    "over",
    [
        _net(0.015, 0.485, 100.0),  # mean one-way 0.5 s, no cap
        (("network.sc.loss", 0.5), ("network.ca.loss", 0.9)),
    ],
    ids=["delay_mean_0.5", "loss_0.5_0.9"],
)
def test_beyond_the_limit_the_robot_does_not_drive_off(over):
    for seed in (1, 2, 3):
        r = _run(over, seed)
        w_end = np.abs(r.records.slots[-1].w).max()
        assert r.completed or w_end < 0.2, f"seed {seed}: neither done nor stopped"
        assert r.max_path_error_m <= 0.25, f"seed {seed}"


@pytest.mark.parametrize("brake", [2, 0])
def test_a_robot_whose_packets_stop_coming_stops_at_the_plan_end(brake):
    """From t = 6 s no control packet reaches the actuator: it plays the last plan to its
    end, whose last `packet.brake` periods are the disturbance compensation alone, so the
    wheels are coming to rest when the plan ends. Without the brake the plan drives on to
    its last entry, and only the safety watchdog stops the robot (after max_open_loop)."""
    system = _system((("packet.brake", brake), ("run.t_max", 14.0)))
    runner = VirtualRunner(system, 2)
    send = runner._send_ca
    runner._send_ca = lambda t, data, *a: send(t, data, *a) if t < 6 * 10**9 else None
    r = runner.run()
    last_packet = max(s.kp for s in r.records.slots if s.kp is not None)
    assert last_packet < 6 / (system.N * system.T)
    slots = [s for s in r.records.slots if s.kp == last_packet]
    n = system.cfg["packet"]["h"] * system.N
    # The plan's last two periods (the default brake), before the watchdog takes over.
    tail = [s for s in slots if s.entry >= n - 2 * system.N and not s.safe_stop]
    assert tail
    drive = max(abs(u) for s in tail for u in s.u)
    if brake:
        # The tail plays -d-hat only: a fraction of a volt, not the ~6 V of driving.
        assert drive < 1.0, drive
        assert r.max_path_error_m <= 0.1
    else:
        assert drive > 3.0, drive
    # Either way the robot ends at rest (with packet-based control the watchdog brakes a
    # dry buffer).
    w_end = np.abs([s.w for s in r.records.slots[-10:]]).max()
    assert w_end < 0.2
