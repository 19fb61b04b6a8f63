"""Pure Pursuit via odometry, section 3.4, eqs. (29)-(35), on hand-computed geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from base_station.pure_pursuit import (
    Pose,
    PurePursuit,
    behind_curvature,
    body_velocity,
    curvature,
    odometry_step,
)
from common.path import Path, make_path

R, L = 0.1, 0.2  # wheel radius, axle length


# -- (29) ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "target, k",
    [
        ((1.0, 1.0), 1.0),  # circle through the origin tangent to x: centre (0, 1), R = 1
        ((1.0, -1.0), -1.0),  # the same to the right
        ((2.0, 0.0), 0.0),  # straight ahead
        ((0.0, 2.0), 1.0),  # half a circle of radius 1 to the left
        ((-1.0, 1.0), 1.0),  # behind-left: centre (0, 1) again
        ((-1.0, -1.0), -1.0),  # behind-right
        ((0.0, 0.5), 4.0),  # diameter 0.5 -> radius 0.25
        ((3.0, 4.0), 2 * 4 / 25),  # 2 dy / L^2
    ],
)
def test_curvature_at_the_origin_heading_zero(target, k):
    assert curvature(Pose(0.0, 0.0, 0.0), np.array(target)) == pytest.approx(k, abs=1e-12)


def test_curvature_in_a_rotated_and_translated_frame():
    # Heading +90 deg: forward is +y, left is -x. A target 1 forward and 1 left -> k = 1.
    p = Pose(1.0, 2.0, math.pi / 2)
    assert curvature(p, np.array([0.0, 3.0])) == pytest.approx(1.0, abs=1e-12)
    assert curvature(p, np.array([2.0, 3.0])) == pytest.approx(-1.0, abs=1e-12)
    assert curvature(p, np.array([1.0, 5.0])) == pytest.approx(0.0, abs=1e-12)
    # Heading 180 deg: a target at (-1, -1) relative is 1 forward and 1 left.
    q = Pose(-2.0, 0.5, math.pi)
    assert curvature(q, np.array([-3.0, -0.5])) == pytest.approx(1.0, abs=1e-12)


def test_curvature_is_invariant_under_rigid_motion():
    rng = np.random.default_rng(0)
    for _ in range(50):
        fwd, left = rng.uniform(-2, 2, size=2)
        k0 = curvature(Pose(0.0, 0.0, 0.0), np.array([fwd, left]))
        th = rng.uniform(-math.pi, math.pi)
        x, y = rng.uniform(-5, 5, size=2)
        tgt = np.array([x + fwd * math.cos(th) - left * math.sin(th),
                        y + fwd * math.sin(th) + left * math.cos(th)])
        assert curvature(Pose(x, y, th), tgt) == pytest.approx(k0, rel=1e-9, abs=1e-9)


def test_curvature_of_a_target_on_the_robot_is_zero():
    assert curvature(Pose(1.0, 1.0, 0.3), np.array([1.0, 1.0])) == 0.0


# -- (31)-(34) ------------------------------------------------------------------------------
def test_body_velocity_by_hand():
    v, om = body_velocity(4.0, 2.0, R, L)
    assert v == pytest.approx(0.3)  # (0.4 + 0.2) / 2
    assert om == pytest.approx(1.0)  # (0.4 - 0.2) / 0.2


def test_odometry_straight_motion():
    p = odometry_step(Pose(1.0, 2.0, math.pi / 6), 3.0, 3.0, R, L, 0.2)
    # v = 0.3 m/s for 0.2 s along 30 deg.
    assert p.x == pytest.approx(1.0 + 0.06 * math.sqrt(3) / 2, abs=1e-12)
    assert p.y == pytest.approx(2.0 + 0.06 * 0.5, abs=1e-12)
    assert p.theta == pytest.approx(math.pi / 6, abs=1e-12)


def test_odometry_pure_rotation():
    p = odometry_step(Pose(1.0, 2.0, 0.5), 2.0, -2.0, R, L, 0.2)
    # v = 0, omega = (0.2 + 0.2) / 0.2 = 2 rad/s for 0.2 s.
    assert (p.x, p.y) == (1.0, 2.0)
    assert p.theta == pytest.approx(0.9, abs=1e-12)


def test_odometry_uses_the_new_heading_as_printed_in_32_33():
    p = odometry_step(Pose(0.0, 0.0, 0.0), 4.0, 2.0, R, L, 0.5)
    # v = 0.3, omega = 1: theta_k = 0.5 and the step is taken along theta_k.
    assert p.theta == pytest.approx(0.5)
    assert p.x == pytest.approx(0.15 * math.cos(0.5), abs=1e-12)
    assert p.y == pytest.approx(0.15 * math.sin(0.5), abs=1e-12)


# -- PurePursuit -----------------------------------------------------------------------------
def _pp(path, **kw):
    args = dict(lad=0.12, v_ref=0.08, wheel_radius=R, axle_length=L, goal_tolerance=0.02)
    args.update(kw)
    return PurePursuit(path, **args)


def test_straight_path_gives_equal_wheel_references():
    pp = _pp(Path.from_points([(0, 0), (10, 0)]))
    out = pp.step(Pose(1.0, 0.0, 0.0), 0.9)
    assert not out.done
    assert out.w_r_ref == pytest.approx(0.08 / R) and out.w_l_ref == pytest.approx(0.08 / R)
    assert out.progress == pytest.approx(1.0)
    np.testing.assert_allclose(out.target, [1.12, 0.0])


def test_references_realise_the_commanded_curvature():
    """(35) with b = l/2: the wheel references give v_ref and omega = v_ref k-bar."""
    pp = _pp(Path.from_points([(0, 0), (10, 0)]))
    pose = Pose(1.0, -0.05, 0.1)
    out = pp.step(pose, 0.9)
    k = curvature(pose, out.target)
    assert k > 0  # below the path heading slightly up: turn left
    v, om = body_velocity(out.w_r_ref, out.w_l_ref, R, L)
    assert v == pytest.approx(0.08, rel=1e-12)
    assert om == pytest.approx(0.08 * k, rel=1e-12)
    assert out.w_r_ref > out.w_l_ref


def test_progress_never_goes_back():
    pp = _pp(Path.from_points([(0, 0), (10, 0)]))
    out = pp.step(Pose(0.5, 0.0, 0.0), 2.0)  # the robot is behind its progress
    assert out.progress == pytest.approx(2.0)


def test_square_is_tracked_side_by_side_and_ends_done():
    path = make_path("square", 0.48)
    pp = _pp(path)
    pose = Pose(0.0, 0.0, 0.0)
    progress = 0.0
    dt = 0.2
    prog, dist = [], []
    out = None
    for _ in range(400):
        out = pp.step(pose, progress)
        prog.append(out.progress)
        if out.done:
            break
        progress = out.progress
        # An ideal robot that realises the references exactly.
        pose = odometry_step(pose, out.w_r_ref, out.w_l_ref, R, L, dt)
        dist.append(float(path.distance(pose.xy())[0]))
    assert out is not None and out.done
    assert out.w_r_ref == 0.0 and out.w_l_ref == 0.0
    assert out.progress >= path.length - 0.02
    steps = np.diff(prog)
    assert np.all(steps >= 0.0)
    # On a side the progress grows by what the robot drives in one period, v_ref NT; at a
    # corner the robot cuts it and the nearest point jumps by a few cm, never a whole side
    # (and the start/end point, the same spot, is not confused).
    assert np.median(steps) == pytest.approx(0.08 * dt, rel=0.01)
    assert np.max(steps) < 0.1
    for i in range(len(path.s) - 1):
        inside = [s for s in prog if path.s[i] < s < path.s[i + 1]]
        assert len(inside) >= 3, f"side {i} skipped"
    assert max(dist) < 0.03  # corners are cut by a few cm at most (LAD 0.12 m)
    # 1.92 m at 0.08 m/s is 24 s; the corners are cut, so it takes a little less.
    assert 20.0 < len(prog) * dt < 25.0


def test_done_returns_the_path_end():
    path = make_path("square", 0.48)
    out = _pp(path).step(Pose(-0.005, 0.0, 0.0), path.length - 0.03)
    assert out.done
    np.testing.assert_allclose(out.target, path.end)


def test_max_curvature_clips():
    pp = _pp(Path.from_points([(0, 0), (10, 0)]), max_curvature=1.0)
    out = pp.step(Pose(1.0, -0.5, 0.0), 0.9)
    _, om = body_velocity(out.w_r_ref, out.w_l_ref, R, L)
    assert om == pytest.approx(0.08 * 1.0)


@pytest.mark.parametrize("kw", [dict(lad=0.0), dict(v_ref=-0.1), dict(wheel_radius=math.nan),
                                dict(axle_length=0.0), dict(goal_tolerance=0.0),
                                dict(lad=math.inf)])
def test_invalid_parameters_raise(kw):
    with pytest.raises(ValueError):
        _pp(Path.from_points([(0, 0), (1, 0)]), **kw)


# -- a target behind the robot (beyond the paper) -------------------------------------------
@pytest.mark.parametrize(
    "target, k",
    [
        ((-1.0, 0.0), 2.0),  # straight behind: (29) gives 0; turn (left) with 2 / L
        ((-1.0, 1.0), 2.0 / math.sqrt(2)),  # behind-left: 2 / L, not 2 sin(135 deg) / L
        ((-1.0, -1.0), -2.0 / math.sqrt(2)),  # behind-right: to the right
        ((1.0, 1.0), 1.0),  # ahead: (29) unchanged
        ((0.0, 2.0), 1.0),  # abeam: unchanged
    ],
)
def test_behind_curvature_turns_towards_a_target_behind(target, k):
    pose = Pose(0.0, 0.0, 0.0)
    k29 = curvature(pose, np.array(target))
    assert behind_curvature(pose, np.array(target), k29) == pytest.approx(k, abs=1e-12)


def test_a_robot_facing_away_turns_back_only_with_turn_when_behind():
    path = Path.from_points([(0.0, 0.0), (1.0, 0.0)])
    pose = Pose(0.3, 0.0, math.pi)  # on the path, facing its start
    for behind, turning in ((False, False), (True, True)):
        pp = PurePursuit(path, 0.12, 0.08, R, L, 0.02, turn_when_behind=behind)
        out = pp.step(pose, 0.3)
        assert (abs(out.w_r_ref - out.w_l_ref) > 1.0) is turning
