"""Cost indexes J1-J4 of section 4, eqs. (40)-(43): the one module every mode uses.

Conventions (the paper leaves them open; docs/paper-map.md, findings 8-10):

* Poses are taken every ``period`` seconds (the paper's NT = 0.2 s, in every
  scenario, so that single-rate control at T is summed over the same instants),
  at t0 + k NT for k = 1..l. t0 is the start of the sensing period in which the
  robot received its first command (0 without a network; the wait is reported
  apart, t_start), and t0 + l NT is the first sampling instant at or after the
  path end was reached. J3 = l NT (42).
* The inner min over the reference points k' of (40)-(41) is the distance to the
  reference polyline, i.e. the limit of an infinitely dense kinematic reference:
  this keeps the sampling of the reference out of the index.
* Distances are in millimetres (the magnitudes of Table 1 suggest it).
* J4 (43): NoT counts datagrams *put on the network* in both directions (sensor
  to controller and controller to actuator) at t0 <= t < t0 + J3, whether or not the
  network then drops them: the energy is spent on transmission. NoT_TTC is what
  the time-triggered single-rate loop at T sends over the same time: one
  measurement and one control packet per T, i.e. 2 J3 / T. Scenario b is 100% by
  construction, and a and c (sampling at NT = 2T) are 50%.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.path import Path

MM_PER_M = 1000.0


@dataclass(frozen=True)
class Costs:
    """J1-J4 of one run, (40)-(43), with l (the periods summed) and the packet counts of J4."""

    J1: float  # mm, (40)
    J2: float  # mm, (41)
    J3: float  # s, (42)
    J4: float  # %, (43)
    l: int
    NoT: int
    NoT_TTC: int


def horizon(t_done: float, t0: float, period: float) -> int:
    """l: the number of periods from t0 needed to reach the final point."""
    return max(1, math.ceil((t_done - t0) / period - 1e-9))


def mission_start(t_start: float | None, period: float) -> float:
    """t0: the start of the sensing period in which the first command was applied."""
    if t_start is None:
        return 0.0
    return math.floor(t_start / period + 1e-9) * period


def path_errors(path: Path, xy: np.ndarray) -> np.ndarray:
    """min_k' || p_k - p_ref,k' || for each pose p_k, in mm."""
    if len(xy) == 0:
        return np.zeros(0)
    return path.distance(np.asarray(xy, dtype=float)) * MM_PER_M


def j1_j2(path: Path, xy: np.ndarray) -> tuple[float, float]:
    """(40) and (41) over the poses xy (l x 2, metres), in mm."""
    e = path_errors(path, xy)
    if len(e) == 0:
        return float("nan"), float("nan")
    return float(np.sum(e)), float(np.max(e))


def j4(not_eec: int, J3: float, T: float) -> tuple[float, int]:
    """(43): NoT_EEC / NoT_TTC * 100 %, NoT_TTC = 2 J3 / T."""
    not_ttc = 2 * round(J3 / T)
    return (100.0 * not_eec / not_ttc if not_ttc else float("nan")), not_ttc


def sample_poses(
    times: np.ndarray, poses: np.ndarray, period: float, l: int, t0: float = 0.0
) -> np.ndarray:
    """The poses at t = t0 + k period, k = 1..l, from a time-stamped pose trace.

    Each instant takes the latest pose at or before it, so a trace at T, NT or
    any multiple of the period gives the same instants.
    """
    times = np.asarray(times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    want = t0 + period * np.arange(1, l + 1)
    idx = np.searchsorted(times, want + 1e-9, side="right") - 1
    idx = np.clip(idx, 0, len(times) - 1)
    return poses[idx, :2]


def cost_indexes(
    path: Path,
    times: np.ndarray,
    poses: np.ndarray,
    t_done: float | None,
    period: float,
    send_times: np.ndarray,
    T: float,
    t_end: float,
    t_start: float | None = None,
) -> Costs:
    """J1-J4 for one run. Without completion, l covers the whole run (t_end)."""
    t0 = mission_start(t_start, period)
    l = horizon(t_done if t_done is not None else t_end, t0, period)
    xy = sample_poses(times, poses, period, l, t0)
    J1, J2 = j1_j2(path, xy)
    J3 = round(l * period, 9)
    st = np.asarray(send_times, dtype=float)
    not_eec = int(np.sum((st >= t0 - 1e-9) & (st < t0 + J3 - 1e-9)))
    J4, not_ttc = j4(not_eec, J3, T)
    return Costs(J1=J1, J2=J2, J3=J3, J4=J4, l=l, NoT=not_eec, NoT_TTC=not_ttc)
