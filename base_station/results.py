"""The base station's named results: what each step of :class:`base_station.station.BaseStation`
hands the next (odometry and Pure Pursuit over a period, the correction, the rebuilt inputs,
the plan and the values of its event), instead of positional tuples.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from base_station.dual_rate import ControllerState
from base_station.pure_pursuit import Pose, PursuitOutput

__all__ = ["Aim", "Answer", "AppliedInputs", "Correction", "FirstPeriod", "Period", "StepInfo"]


class Aim(NamedTuple):
    """Where Pure Pursuit (29)-(35) steers at one sample.

    Attributes
    ----------
    pursuit : PursuitOutput or None
        Its output (None once the path end is reached: the robot is held).
    y_ref : numpy.ndarray
        The reference wheel speeds (2,) for the controller.
    """

    pursuit: PursuitOutput | None
    y_ref: np.ndarray


class Period(NamedTuple):
    """One sensing period at sample k (:meth:`BaseStation._advance`): odometry, Pure
    Pursuit and the controller (Fig. 4, 5).

    Attributes
    ----------
    pose : Pose
        The odometry pose (31)-(34) at k.
    progress : float
        Pure Pursuit's progress along the path.
    ctrl : ControllerState
        The controller's state after the period.
    actions : numpy.ndarray
        The controller's N actions (N x 2), before the disturbance compensation.
    aim : Aim
        Pure Pursuit's output and the reference speeds.
    done : bool
        The path end is reached.
    """

    pose: Pose
    progress: float
    ctrl: ControllerState
    actions: np.ndarray
    aim: Aim
    done: bool


class FirstPeriod(NamedTuple):
    """The plan's first period at a commit (:meth:`BaseStation._first_period`).

    Attributes
    ----------
    d_pred : numpy.ndarray
        d-hat (21) over the plan's hN slots.
    first : numpy.ndarray
        The N actions (N x 2) the plan for k plays first.
    """

    d_pred: np.ndarray
    first: np.ndarray


class Correction(NamedTuple):
    """Steps 1-4 at sample k (:meth:`BaseStation._correct`).

    Attributes
    ----------
    m : int
        The multiplicity (16).
    gap : bool
        Some of the actuator's inputs over the gap could not be rebuilt.
    aim : Aim
        Pure Pursuit at k.
    actions : numpy.ndarray
        The controller's N actions for period k.
    start : FirstPeriod
        The plan's first period, which the plan starts with.
    """

    m: int
    gap: bool
    aim: Aim
    actions: np.ndarray
    start: FirstPeriod


class AppliedInputs(NamedTuple):
    """The actuator's inputs over slots s0..s1-1, rebuilt from the reports
    (:meth:`BaseStation._applied_inputs`).

    Attributes
    ----------
    inputs : numpy.ndarray
        The inputs (slots x 2), V.
    gap : bool
        Some slot's packet is unknown (truncated report, or a packet no longer kept).
    scales : numpy.ndarray
        The watchdog's drive scale per slot (< 1: it held that slot).
    open_loop : numpy.ndarray
        Per slot: no command of this station drove it for the watchdog's open-loop time.
    """

    inputs: np.ndarray
    gap: bool
    scales: np.ndarray
    open_loop: np.ndarray


class StepInfo(NamedTuple):
    """What a processed measurement adds to its :class:`common.events.StationStep`.

    Attributes
    ----------
    m : int
        The multiplicity (16).
    y_hat : tuple of float
        The estimated wheel speeds.
    d_hat : float
        d-hat at kN.
    target : tuple of float
        Pure Pursuit's look-ahead point (NaN once done).
    y_ref : tuple of float
        The reference wheel speeds.
    gap : bool
        An input gap.
    """

    m: int
    y_hat: tuple[float, float]
    d_hat: float
    target: tuple[float, float]
    y_ref: tuple[float, float]
    gap: bool


class Answer(NamedTuple):
    """The plan made for a measurement (:meth:`BaseStation._step_filter`, ``_step_direct``).

    Attributes
    ----------
    plan : numpy.ndarray
        The hN actions (hN x 2) of the control packet.
    u_first : numpy.ndarray
        u-hat_k for the trigger (15).
    info : StepInfo
        The values the step's event records.
    """

    plan: np.ndarray
    u_first: np.ndarray
    info: StepInfo
