"""The base station's named results: what each part of :class:`base_station.station.BaseStation`
hands the next (the commit, odometry and Pure Pursuit over a period, the correction, the
rebuilt inputs, the plan and the values of its event), instead of positional tuples.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from base_station.dual_rate import ControllerState
from base_station.pure_pursuit import Pose, PursuitOutput

__all__ = [
    "Aim", "Answer", "AppliedInputs", "Committed", "Correction", "Direct", "FirstPeriod",
    "Period", "Plan", "Sample", "StationStats", "StepInfo",
]


@dataclass
class StationStats:
    """Counters of the station: measurements received, stale, implausible, packets sent, and
    the gaps where the applied inputs could not be rebuilt."""

    received: int = 0
    stale: int = 0
    implausible: int = 0  # sample index too far ahead to be real (see plausible)
    sent: int = 0
    input_gaps: int = 0
    watchdog_gaps: int = 0  # measurements whose gap had slots under the actuator's watchdog
    old_epoch: int = 0  # measurements of an earlier sensor boot epoch, ignored
    resyncs: int = 0  # new sensor boot epochs: the mission restarted from a fresh state
    out_of_order: int = 0  # older than the newest processed, folded in by a re-run
    superseded: int = 0  # queued behind a newer one in one batch (a backlog): not answered


@dataclass
class Committed:
    """What is final at sample k: the odometry pose, Pure Pursuit progress, controller state."""

    k: int
    pose: Pose
    progress: float
    ctrl: ControllerState
    x: np.ndarray | None  # filter state x(k|k) (fast slot kN)
    done: bool


class Sample(NamedTuple):
    """A sample made final by a commit (its odometry is recorded).

    Attributes
    ----------
    k : int
        The sample index.
    pose : Pose
        The odometry pose (31)-(34) at k.
    done : bool
        The path end is reached by k.
    """

    k: int
    pose: Pose
    done: bool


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
    """One sensing period at sample k (:meth:`base_station.planning.Planner.advance`):
    odometry, Pure Pursuit and the controller (Fig. 4, 5).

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
    """The plan's first period at a commit (:meth:`base_station.planning.Planner.first_period`).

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
    """Steps 1-4 at sample k (:meth:`base_station.planning.Planner.correct`).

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
    committed : Committed
        The new commit at k.
    samples : list of Sample
        The samples made final, k_ls + 1..k in order (the replay's, then k's).
    d_first : int
        The first slot of ``d_gap``: k_ls N.
    d_gap : numpy.ndarray or None
        d-hat (21) at the slots k_ls N..kN as estimated now (None at the first measurement).
    """

    m: int
    gap: bool
    aim: Aim
    actions: np.ndarray
    start: FirstPeriod
    committed: Committed
    samples: list[Sample]
    d_first: int
    d_gap: np.ndarray | None


class AppliedInputs(NamedTuple):
    """The actuator's inputs over slots s0..s1-1, rebuilt from the reports
    (:meth:`base_station.inputs.ActuatorLedger.applied`).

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
    """The plan made for a measurement (``BaseStation._step_filter``, ``_step_direct``).

    Attributes
    ----------
    actions : numpy.ndarray
        The hN actions (hN x 2) of the control packet.
    u_first : numpy.ndarray
        u-hat_k for the trigger (15).
    info : StepInfo
        The values the step's event records.
    """

    actions: np.ndarray
    u_first: np.ndarray
    info: StepInfo


class Plan(NamedTuple):
    """Step 5 from a commit (:meth:`base_station.planning.Planner.plan`).

    Attributes
    ----------
    actions : numpy.ndarray
        The hN actions (hN x 2) of the control packet.
    u_first : numpy.ndarray
        u-hat_k for the trigger (15).
    d_hat : float
        d-hat at kN.
    """

    actions: np.ndarray
    u_first: np.ndarray
    d_hat: float


class Direct(NamedTuple):
    """A measurement without the filter (:meth:`base_station.planning.Planner.direct`).

    Attributes
    ----------
    answer : Answer
        The plan (one period) and its event's values.
    committed : Committed
        The new commit at k.
    sample : Sample
        Sample k, made final.
    """

    answer: Answer
    committed: Committed
    sample: Sample
