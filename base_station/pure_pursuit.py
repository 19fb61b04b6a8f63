"""Pure Pursuit path tracking via odometry, section 3.4, eqs. (22)-(35).

:func:`odometry_step` is (31)-(34); :func:`curvature` is the control law (29);
:class:`PurePursuit` ties them to the reference path with a Look Ahead Distance
(LAD) and produces the wheel-speed references (35).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.path import Path


@dataclass(frozen=True)
class Pose:
    """A planar pose: position (m) and heading theta (rad), as the odometry (32)-(34) has it."""

    x: float
    y: float
    theta: float

    def xy(self) -> np.ndarray:
        """The position as an array (x, y)."""
        return np.array([self.x, self.y])


def body_velocity(w_r: float, w_l: float, r: float, l: float) -> tuple[float, float]:
    """Eq. (31): (v_R, omega_R) from the wheel speeds, with R + l/2 ~ r the wheel radius."""
    v_r, v_l = w_r * r, w_l * r
    return (v_r + v_l) / 2.0, (v_r - v_l) / l


def odometry_step(pose: Pose, w_r: float, w_l: float, r: float, l: float, dt: float) -> Pose:
    """Eqs. (32)-(34), with the step dt (the paper's NT)."""
    # Plain floats (the speeds often come as numpy scalars, whose arithmetic is several
    # times slower); the same operations as body_velocity, inline.
    v_r, v_l = float(w_r) * r, float(w_l) * r
    v, om = (v_r + v_l) / 2.0, (v_r - v_l) / l
    th = pose.theta + om * dt
    return Pose(pose.x + v * dt * math.cos(th), pose.y + v * dt * math.sin(th), th)


def curvature(pose: Pose, target: np.ndarray) -> float:
    """Eq. (29): k-bar = 2 [(y_ref - y) cos(theta) - (x_ref - x) sin(theta)] / L^2."""
    dx = float(target[0]) - pose.x
    dy = float(target[1]) - pose.y
    return _curvature(dx, dy, math.cos(pose.theta), math.sin(pose.theta))


def _curvature(dx: float, dy: float, c: float, s: float) -> float:
    """(29) for the target at (dx, dy) from the robot, heading cosine c and sine s."""
    L2 = dx * dx + dy * dy
    if L2 <= 1e-18:
        return 0.0
    return 2.0 * (dy * c - dx * s) / L2


def behind_curvature(pose: Pose, target: np.ndarray, k: float) -> float:
    """(29), unless the target is behind the robot: then the curvature of a target abeam
    at the same distance, towards the target's side.

    (29) is 2 sin(alpha) / L for a target at bearing alpha and distance L, so past
    alpha = 90 degrees it steers less the further behind the target is, and not at all
    when it is straight behind: a robot that overshot (a long silence, a dry buffer)
    would drive away from the path for good. Beyond the paper.
    """
    dx = float(target[0]) - pose.x
    dy = float(target[1]) - pose.y
    return _behind(dx, dy, math.cos(pose.theta), math.sin(pose.theta), k)


def _behind(dx: float, dy: float, c: float, s: float, k: float) -> float:
    """:func:`behind_curvature` for the target at (dx, dy), heading cosine c and sine s."""
    if dx * c + dy * s >= 0.0:
        return k
    lateral = dy * c - dx * s
    return math.copysign(2.0 / math.hypot(dx, dy), lateral)


@dataclass(frozen=True)
class PursuitOutput:
    """One Pure Pursuit step: the wheel-speed references (35), the progress along the path,
    the target point at LAD and whether the path end is reached."""

    w_r_ref: float
    w_l_ref: float
    progress: float
    target: np.ndarray
    done: bool


class PurePursuit:
    """The main loop of Fig. 4: odometry pose -> target at LAD -> k-bar -> (35).

    ``progress`` is the arc length of the path already covered; it only grows, and
    the nearest-point search looks at most ``lad + search_slack`` ahead, so the
    tracker never cuts a corner by locking onto a later side. The target point
    lies one LAD beyond the progress, on the extension of the last segment past
    the end, so the steering stays calm at the end; the robot is done, and the
    references become zero, once the progress is within ``goal_tolerance`` of the end.
    With ``turn_when_behind`` a target behind the robot is steered to as by
    :func:`behind_curvature`.
    """

    def __init__(
        self,
        path: Path,
        lad: float,
        v_ref: float,
        wheel_radius: float,
        axle_length: float,
        goal_tolerance: float,
        search_slack: float = 0.05,
        max_curvature: float | None = None,
        turn_when_behind: bool = False,
    ) -> None:
        for name, v in (
            ("lad", lad),
            ("v_ref", v_ref),
            ("wheel_radius", wheel_radius),
            ("axle_length", axle_length),
            ("goal_tolerance", goal_tolerance),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"pure pursuit: {name} must be > 0 (got {v})")
        self.path = path
        self.lad = lad
        self.v_ref = v_ref
        self.r = wheel_radius
        self.l = axle_length
        self.goal_tolerance = goal_tolerance
        self.search_slack = search_slack
        self.max_curvature = max_curvature
        self.turn_when_behind = turn_when_behind

    def step(self, pose: Pose, progress: float) -> PursuitOutput:
        """From the odometry pose: the target at one LAD, k-bar (29), omega (30) and the
        wheel references (35); zero references once within goal_tolerance of the end."""
        path = self.path
        s = path.project((pose.x, pose.y), progress, progress + self.lad + self.search_slack)
        s = max(s, progress)
        if s >= path.length - self.goal_tolerance:
            return PursuitOutput(0.0, 0.0, s, path.end.copy(), True)
        # The target as plain floats for (29) (the same arithmetic as point_at and
        # curvature, without numpy's per-call cost on two numbers).
        tx, ty = path.point_xy(s + self.lad)
        target = np.array([tx, ty])
        # (29), then behind_curvature's rule, with the heading's cosine and sine taken once.
        dx, dy = tx - pose.x, ty - pose.y
        c, sn = math.cos(pose.theta), math.sin(pose.theta)
        k = _curvature(dx, dy, c, sn)
        if self.turn_when_behind:
            k = _behind(dx, dy, c, sn, k)
        if self.max_curvature is not None:
            k = max(-self.max_curvature, min(self.max_curvature, k))
        omega = self.v_ref * k  # eq. (30)
        b = self.l / 2.0
        # Eq. (35), with b the half axle so that it agrees with (25).
        return PursuitOutput(
            (self.v_ref + omega * b) / self.r, (self.v_ref - omega * b) / self.r, s, target, False
        )
