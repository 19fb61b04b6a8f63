"""Cost indexes J1-J4, eqs. (40)-(43), on trajectories made by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.costs import cost_indexes, horizon, j1_j2, j4, mission_start, sample_poses
from common.path import Path

L_PATH = Path.from_points([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)])
# Poses at hand-computed distances from the L: 10 mm, 20 mm, 50 mm (3-4-5 to the corner), 0.
XY = np.array([(0.5, 0.01), (1.02, 0.5), (1.03, -0.04), (1.0, 0.7)])
DIST_MM = [10.0, 20.0, 50.0, 0.0]


def test_j1_is_the_sum_and_j2_the_max_in_mm():
    J1, J2 = j1_j2(L_PATH, XY)
    assert J1 == pytest.approx(sum(DIST_MM), abs=1e-9)
    assert J2 == pytest.approx(max(DIST_MM), abs=1e-9)


def test_j1_j2_of_no_pose_is_nan():
    J1, J2 = j1_j2(L_PATH, np.zeros((0, 2)))
    assert math.isnan(J1) and math.isnan(J2)


@pytest.mark.parametrize(
    "t_done, t0, l",
    [
        (22.0, 0.0, 110),  # exactly on a sampling instant: no extra period (22/0.2 is 110.000..01)
        (22.01, 0.0, 111),  # just after: the next instant
        (21.99, 0.0, 110),
        (0.0, 0.0, 1),  # at least one period
        (22.2, 0.2, 110),  # counted from the mission start t0
        (0.6, 0.0, 3),
    ],
)
def test_horizon_ceil_rule(t_done, t0, l):
    assert horizon(t_done, t0, 0.2) == l


@pytest.mark.parametrize("t_start, t0", [(None, 0.0), (0.0, 0.0), (0.1, 0.0), (0.35, 0.2),
                                         (0.4, 0.4), (0.6, 0.6), (0.79, 0.6)])
def test_mission_start_is_the_start_of_the_sensing_period(t_start, t0):
    assert mission_start(t_start, 0.2) == pytest.approx(t0, abs=1e-12)


def test_j4_formula():
    # NoT_TTC = 2 J3 / T: over 22 s at T = 0.1 s, 440 datagrams.
    J4, ttc = j4(220, 22.0, 0.1)
    assert ttc == 440 and J4 == pytest.approx(50.0)
    J4, ttc = j4(440, 22.0, 0.1)
    assert J4 == pytest.approx(100.0)


def test_sample_poses_takes_the_latest_pose_at_or_before_each_instant():
    times = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6000000001, 0.7])
    poses = np.column_stack([np.arange(8.0), np.zeros(8), np.zeros(8)])
    xy = sample_poses(times, poses, 0.2, 3)
    np.testing.assert_array_equal(xy[:, 0], [2.0, 4.0, 6.0])  # 0.6000000001 ~ 0.6
    # A trace off the grid: the latest before each instant.
    t2 = np.array([0.05, 0.25, 0.45, 0.65])
    xy2 = sample_poses(t2, poses[:4], 0.2, 3)
    np.testing.assert_array_equal(xy2[:, 0], [0.0, 1.0, 2.0])
    # With the mission start t0 = 0.2: instants 0.4, 0.6.
    xy3 = sample_poses(times, poses, 0.2, 2, t0=0.2)
    np.testing.assert_array_equal(xy3[:, 0], [4.0, 6.0])
    assert xy.shape == (3, 2)


def test_sample_poses_of_a_slower_trace_gives_the_same_instants():
    # A trace at T = 0.1 and one at NT = 0.2 of the same motion sample identically.
    t_fast = np.arange(0, 3.01, 0.1)
    t_slow = np.arange(0, 3.01, 0.2)
    f = lambda t: np.column_stack([t, t**2, 0 * t])  # noqa: E731
    np.testing.assert_allclose(sample_poses(t_fast, f(t_fast), 0.2, 15),
                               sample_poses(t_slow, f(t_slow), 0.2, 15), atol=1e-12)


def test_cost_indexes_on_a_hand_made_run():
    period, T = 0.2, 0.1
    # The robot drives along the first side (to x = 0.9 m), offset 5 mm above it, then up
    # the second side offset 5 mm to the right with one 30 mm excursion at t = 1.2 s.
    times = np.round(np.arange(0.0, 2.01, 0.1), 10)
    poses = []
    for t in times:
        if t <= 1.0:
            poses.append((min(t / 0.8, 1.0) * 0.9, 0.005, 0.0))
        else:
            poses.append((1.005 + (0.025 if abs(t - 1.2) < 1e-9 else 0.0), (t - 1.0), 1.57))
    poses = np.array(poses)
    # Path end reached at t = 1.9: l = ceil(1.9 / 0.2) = 10, J3 = 2.0.
    sc = np.round(np.arange(0.0, 2.5, 0.1), 10)  # the sensor sends every T, also after J3
    ca = np.round(np.arange(0.0, 2.5, 0.2), 10)  # the controller every NT
    c = cost_indexes(L_PATH, times, poses, 1.9, period, np.concatenate([sc, ca]), T, 2.5)
    assert c.l == 10 and c.J3 == pytest.approx(2.0)
    # Instants 0.2 .. 2.0: 5 mm at 0.2, 0.4, 0.6, 0.8, 1.0 (the first side, x < 1), then the
    # second side: 5 mm except 30 mm at 1.2.
    assert c.J1 == pytest.approx(5 * 5 + 4 * 5 + 30, abs=1e-6)
    assert c.J2 == pytest.approx(30.0, abs=1e-6)
    # Sends in [0, 2.0): 20 by the sensor and 10 by the controller of NoT_TTC = 40.
    assert c.NoT == 30 and c.NoT_TTC == 40
    assert c.J4 == pytest.approx(75.0)


def test_cost_indexes_with_a_late_mission_start():
    period, T = 0.2, 0.1
    times = np.round(np.arange(0.0, 3.01, 0.1), 10)
    poses = np.column_stack([0.5 * np.clip(times - 0.4, 0, None), np.full(times.size, 0.002),
                             np.zeros(times.size)])
    sends = np.round(np.arange(0.0, 3.0, 0.1), 10)  # one datagram per T in total
    # The first command was applied at 0.5 s -> t0 = 0.4; done at 1.3 -> l = ceil(0.9/0.2) = 5.
    c = cost_indexes(L_PATH, times, poses, 1.3, period, sends, T, 3.0, t_start=0.5)
    assert c.l == 5 and c.J3 == pytest.approx(1.0)
    # Poses sampled at 0.6, 0.8, ..., 1.4: all 2 mm from the first side.
    assert c.J1 == pytest.approx(5 * 2.0, abs=1e-6)
    # Sends counted in [0.4, 1.4): 10 of NoT_TTC = 20; those before t0 do not count.
    assert c.NoT == 10 and c.NoT_TTC == 20 and c.J4 == pytest.approx(50.0)


def test_cost_indexes_without_completion_cover_the_whole_run():
    times = np.array([0.0, 1.0])
    poses = np.array([(0.5, 0.0, 0.0), (0.5, 0.01, 0.0)])
    c = cost_indexes(L_PATH, times, poses, None, 0.2, np.array([]), 0.1, 3.0)
    assert c.l == 15 and c.J3 == pytest.approx(3.0)
    assert c.NoT == 0 and c.J4 == 0.0
    # 4 instants (0.2-0.8) on the first pose, 11 (1.0-3.0) on the second.
    assert c.J1 == pytest.approx(11 * 10.0, abs=1e-6)
