"""Estimation and planning of the base station (section 2.2 (iii)-(vi); Fig. 4, 5).

:class:`Planner` is the computation the station does for a measurement, as functions of
the last commit and of what the station rebuilt (:mod:`base_station.inputs`); it keeps no
state between measurements, so the station alone decides what is committed and recorded:

* :meth:`Planner.correct`: steps 1-4, TVDRKF prediction (20) over the gap with the applied
  inputs and correction (17) with K(N-bar) (:meth:`Planner.filter_gap`), then odometry
  (31)-(34), Pure Pursuit (29)-(35) and the controller replayed over the gap from the last
  commit with the better estimates; the new commit at k;
* :meth:`Planner.plan`: step 5, h sensing periods of N actions from the commit, with
  disturbance compensation by the predicted d-hat (21);
* :meth:`Planner.direct`: without the filter, y used directly, one period;
* :meth:`Planner.track`: the controller's anti-windup tracking of what was really played.
"""

from __future__ import annotations

import numpy as np

from base_station.dual_rate import ControllerState
from base_station.intermediates import (
    Aim,
    Answer,
    AppliedInputs,
    Committed,
    Correction,
    Direct,
    FirstPeriod,
    Period,
    Plan,
    Sample,
    StepInfo,
)
from base_station.pure_pursuit import Pose, PurePursuit, odometry_step
from common.plugins import Controller, Estimator, SilentAwareEstimator
from common.system import System

__all__ = ["Planner", "step_info"]


class Planner:
    """Odometry, Pure Pursuit, the controller and (with ``kf``) the estimator of one station,
    with the configuration's constants. The gains K(N-bar) for N-bar up to the horizon are
    computed here, at start-up, so the receive path has no latency spike on the first long
    gap."""

    def __init__(self, system: System, kf: Estimator | None, controller: Controller) -> None:
        cfg = system.cfg
        self.system = system
        self.kf = kf
        # An estimator that reads the silent samples (common.plugins.SilentAwareEstimator)
        # is handed each interval whole; the paper's gets (20) and (17).
        self.reads_silence = isinstance(kf, SilentAwareEstimator)
        self.controller = controller
        self.N = system.N
        self.h = system.h
        self.T = system.T
        self.u_max = cfg["plant"]["u_max"]
        self.r = cfg["robot"]["wheel_radius"]
        self.l = cfg["robot"]["axle_length"]
        pp = cfg["pure_pursuit"]
        self.pursuit = PurePursuit(
            system.path,
            pp["lad"],
            pp["v_ref"],
            self.r,
            self.l,
            pp["goal_tolerance"],
            pp["search_slack"],
            turn_when_behind=pp["turn_when_behind"],
        )
        odo = pp["odometry_step"]
        if odo not in ("T", "NT"):
            raise ValueError(f"pure_pursuit.odometry_step must be 'T' or 'NT' (got {odo!r})")
        self.fast_odometry = odo == "T"
        cc = cfg["controller"]
        self.brake = cfg["packet"]["brake"]
        self.track_band = cc["track_band"]
        self.windup_bound = cc["windup_bound"]
        if kf is not None:
            for m in range(1, self.h + 1):
                kf.gain(m * self.N)
            A, Cbar = kf.model.A, kf.model.Cbar[0]
            rows = [Cbar]
            for _ in range(self.h * self.N - 1):
                rows.append(rows[-1] @ A)
            self._d_rows = np.array(rows)

    # -- one period ------------------------------------------------------------------
    def initial(self) -> Committed:
        """The commit before the first sample: the robot at the path start, at rest."""
        x0, y0, th0 = self.system.pose0
        return Committed(
            k=-1,
            pose=Pose(x0, y0, th0),
            progress=0.0,
            ctrl=self.controller.initial_state(),
            x=None,
            done=False,
        )

    def advance(
        self,
        k: int,
        y_hat: np.ndarray,
        pose: Pose,
        progress: float,
        ctrl: ControllerState,
        done: bool,
        fast_speeds: np.ndarray | None = None,
    ) -> Period:
        """One sensing period at sample k: odometry, Pure Pursuit, controller (Fig. 4, 5)."""
        if k > 0:
            if fast_speeds is not None and self.fast_odometry:
                # Fast-rate odometry: (32)-(34) at T with the filter's T-rate speeds.
                for w in fast_speeds:
                    pose = odometry_step(pose, w[0], w[1], self.r, self.l, self.T)
            else:
                pose = odometry_step(pose, y_hat[0], y_hat[1], self.r, self.l, self.T * self.N)
        if done:
            out = None
            y_ref = np.zeros(2)
        else:
            out = self.pursuit.step(pose, progress)
            progress = out.progress
            done = out.done
            y_ref = np.array([out.w_r_ref, out.w_l_ref])
        actions, ctrl = self.controller.step(ctrl, y_ref - y_hat)
        return Period(pose, progress, ctrl, actions, Aim(out, y_ref), done)

    # -- without the filter --------------------------------------------------------------
    def direct(self, prev: Committed | None, k: int, y: np.ndarray, last_y: np.ndarray) -> Direct:
        """No filter: y-hat = y, the N actions of this period only, no replay. ``last_y``:
        the speeds of the previous measurement (held over lost ones)."""
        prev = prev or self.initial()
        pose = prev.pose
        if prev.k >= 0 and k - prev.k > 1:
            # Measurements were lost: the odometry still has to cover the elapsed
            # time, so it integrates the last speed over the missing periods (hold).
            for _ in range(k - prev.k - 1):
                pose = odometry_step(pose, last_y[0], last_y[1], self.r, self.l, self.T * self.N)
        pose, progress, ctrl, actions, aim, done = self.advance(
            k, y, pose, prev.progress, prev.ctrl, prev.done
        )
        plan = np.minimum(np.maximum(actions, -self.u_max), self.u_max)
        m = k - prev.k if prev.k >= 0 else 0
        return Direct(
            Answer(plan, plan[0], step_info(m, y, 0.0, aim, False)),
            Committed(k, pose, progress, ctrl, None, done),
            Sample(k, pose, done),
        )

    # -- with the filter -----------------------------------------------------------------
    def filter_gap(
        self,
        x: np.ndarray,
        applied: AppliedInputs,
        y: np.ndarray,
        Nbar: int,
        silent_ref: np.ndarray | None = None,
    ) -> np.ndarray:
        """The TVDRKF over a gap of N-bar slots from x(k_ls|k_ls): the states at every slot,
        predicted with the applied inputs by (20) (under the watchdog, with its drive scale)
        and the last one corrected with y by (17), K(N-bar). An estimator that reads
        silence (:attr:`reads_silence`) gets the interval whole, with ``silent_ref``, y-bar
        (12) of the silent samples between (None: some were lost, no information)."""
        kf = self.kf
        assert kf is not None
        safe = bool((applied.scales < 1.0).any())
        mask = None
        if applied.gap or safe:
            # Unknown inputs must not be read as disturbance: correct only the motors.
            # Nor may the watchdog's ramp and brake, under which the disturbance does not
            # reach the wheels as the model says (sensor_node/watchdog.py).
            mask = np.zeros(kf.model.n)
            mask[:2] = 1.0
        scales = applied.scales if safe else None
        if self.reads_silence:
            # The samples between were silent, not lost, when the sequence numbers are
            # consecutive: their set-valued information (13) is corrected in too.
            return kf.correct_gap(x, applied.inputs, scales, y, self.N, silent_ref, mask)
        xs = kf.predict(x, applied.inputs, scales)
        xs[-1] = kf.correct(xs[-1], y, Nbar, mask)  # eq. (17)
        return xs

    def correct(
        self,
        prev: Committed | None,
        k: int,
        y: np.ndarray,
        applied: AppliedInputs | None,
        expected: np.ndarray,
        silent_ref: np.ndarray | None = None,
    ) -> Correction:
        """Steps 1-4: the TVDRKF from the commit ``prev`` to sample k, the replay, the commit.

        ``applied``: the actuator's inputs over the gap, slots k_ls N..kN-1 (None for the
        first measurement, ``prev`` None or without a filter state). ``expected``: what the
        actuator is expected to play at the plan's first slots (:meth:`first_period`).
        Returns the :class:`Correction`: m, gap, Pure Pursuit at k, the controller's N
        actions for period k, the plan's first period, the new commit, the samples made
        final and the gap's d-hat.
        """
        kf = self.kf
        assert kf is not None
        N = self.N
        gap = False
        samples: list[Sample] = []
        d_gap = None
        if prev is None or prev.x is None or applied is None:
            # First measurement: wheel states from y, disturbance unknown (zero mean).
            # The robot has not moved yet (the actuator applies 0 V before any packet).
            base = self.initial()
            x = np.zeros(kf.model.n)
            x[:2] = y
            m = 0
            d_first = 0
            pose, progress, ctrl, actions, aim, done = self.advance(
                0, y, base.pose, base.progress, base.ctrl, base.done
            )
        else:
            m = k - prev.k  # eq. (16)
            gap = applied.gap
            xs = self.filter_gap(prev.x, applied, y, m * N, silent_ref)
            x = xs[-1]
            d_gap = kf.disturbance(xs)[0]
            d_first = prev.k * N
            speeds = xs[:, :2]
            u_app, open_loop = applied.inputs, applied.open_loop
            pose, progress, ctrl, done = prev.pose, prev.progress, prev.ctrl, prev.done
            advance, track = self.advance, self.track
            for j in range(prev.k + 1, k + 1):
                i = (j - prev.k) * N
                if open_loop[i - 1]:
                    # The robot stood still with the loop open (the watchdog braked it, or no
                    # command has reached it yet): the controller must not integrate the error
                    # of a loop it does not close. It restarts from rest, as at the start.
                    ctrl = self.controller.initial_state()
                pose, progress, ctrl, actions, aim, done = advance(
                    j, speeds[i], pose, progress, ctrl, done, speeds[i - N + 1 : i + 1]
                )
                if j < k:
                    samples.append(Sample(j, pose, done))
                    # What period j really played is known: track it.
                    ctrl = track(ctrl, actions, d_gap[i : i + N, None], u_app[i : i + N])
        samples.append(Sample(k, pose, done))
        # Period k is tracked with what the plan for k assumes is played then (the
        # expected slots of an older packet, then its own), as the plan itself does:
        # the committed controller stays the one of the plan that will be played. (With
        # what was really played, known from the next report, J1 is ~5 % worse past NT.)
        start = self.first_period(x, actions, expected)
        ctrl = self.track(ctrl, actions, start.d_pred[:N, None], start.first)
        committed = Committed(k, pose, progress, ctrl.copy(), x.copy(), done)
        return Correction(m, gap, aim, actions, start, committed, samples, d_first, d_gap)

    def first_period(
        self, x: np.ndarray, actions: np.ndarray, expected: np.ndarray
    ) -> FirstPeriod:
        """d-hat over the plan's slots, and the N actions the plan for k plays first (its
        first ``len(expected)`` slots what the actuator is expected to play until the
        packet arrives)."""
        N = self.N
        # The disturbance states evolve on their own, so d-hat needs no inputs:
        # d_pred[i] = C-bar A^i x, one product with rows precomputed at start-up.
        d_pred = self._d_rows @ x
        first = np.minimum(np.maximum(actions - d_pred[:N, None], -self.u_max), self.u_max)
        D = len(expected)
        if D:
            first[:D] = expected
        return FirstPeriod(d_pred, first)

    def plan(
        self, c: Committed, actions: np.ndarray, start: FirstPeriod, expected: np.ndarray
    ) -> Plan:
        """Step 5: h sensing periods of N actions from the commit ``c``, (20) forward.

        ``actions`` are the controller's for period k, ``start`` what :meth:`first_period`
        gave for them at the commit. Returns the :class:`Plan` (the hN actions, u-hat_k for
        the trigger (15), d-hat at kN). ``expected``: with plan_start = "arrival", the first
        D slots are what the actuator is expected to play until the packet arrives, and the
        plan proper starts from the state predicted with them.
        """
        kf = self.kf
        assert kf is not None and c.x is not None
        N, h = self.N, self.h
        k = c.k
        d_pred, first = start
        D = len(expected)
        plan = np.empty((h * N, 2))
        plan[:N] = first
        u_max = self.u_max
        u_first = np.minimum(np.maximum(actions[0] - d_pred[0], -u_max), u_max)
        pose, progress, ctrl, done = c.pose, c.progress, c.ctrl, c.done
        xp = c.x
        d_col = d_pred[:, None]
        predict, advance, track = kf.predict, self.advance, self.track
        for j in range(1, h):
            lo, hi = j * N, (j + 1) * N
            if j >= h - self.brake:
                # The plan ends at rest: only the disturbance compensation, so that the
                # wheels stop within a few motor time constants and a buffer that runs
                # dry holds the robot still instead of driving it on.
                plan[lo:] = np.minimum(np.maximum(-d_col[lo:], -u_max), u_max)
                break
            xs_f = predict(xp, plan[lo - N : lo])
            xp = xs_f[-1]
            pose, progress, ctrl, acts, _, done = advance(
                k + j, xp[:2], pose, progress, ctrl, done, xs_f[1:, :2]
            )
            seg = plan[lo:hi]
            np.subtract(acts, d_col[lo:hi], out=seg)
            np.maximum(seg, -u_max, out=seg)
            np.minimum(seg, u_max, out=seg)
            if lo < D:
                plan[lo : min(hi, D)] = expected[lo : min(hi, D)]
            ctrl = track(ctrl, acts, d_col[lo:hi], seg)
        return Plan(plan, u_first, float(d_pred[0]))

    def track(
        self, ctrl: ControllerState, actions: np.ndarray, d: np.ndarray, played: np.ndarray
    ) -> ControllerState:
        """The controller's state after a period whose actions (N x 2, before the
        disturbance compensation d) were replaced by ``played`` at the actuator.

        The difference between what was played and what this controller would have
        played (another packet's actions while the new one travels or was lost, 0 V
        before the first) is tracked beyond controller.track_band volts: the small
        differences between consecutive plans within the paper's assumptions leave the
        paper's loop as it is. Clipping at u_max is left to wind up to
        controller.windup_bound (the paper's loop keeps that wind-up and is tuned with
        it) and tracked beyond it.
        """
        # The usual case, nothing to track, decided on plain floats: numpy's per-call
        # overhead dwarfs the arithmetic on a few entries (the same operations, in the
        # same order, as the array expressions below).
        u_max, band, bound = self.u_max, self.track_band, self.windup_bound
        acts, play = actions.tolist(), played.tolist()
        # d is one column (one value per slot) as the callers pass it, or anything that
        # broadcasts to the actions.
        col = d.shape == (len(acts), 1)
        dd = d.tolist() if col else np.broadcast_to(d, actions.shape).tolist()
        for (a0, a1), (p0, p1), dr in zip(acts, play, dd, strict=True):
            d0, d1 = (dr[0], dr[0]) if col else dr
            w0, w1 = a0 - d0, a1 - d1
            if (
                abs(p0 - min(max(w0, -u_max), u_max)) > band
                or abs(p1 - min(max(w1, -u_max), u_max)) > band
                or abs(w0) > bound
                or abs(w1) > bound
            ):
                break
        else:
            return ctrl
        want = actions - d
        # What was played against what this controller would have played: only the
        # excess over controller.track_band is tracked.
        other = played - np.minimum(np.maximum(want, -u_max), u_max)
        excess = np.abs(other) - band
        big = np.abs(want) - bound
        miss = np.sign(other) * np.maximum(excess, 0.0)
        # Clipping: wind-up is allowed up to controller.windup_bound.
        miss -= np.sign(want) * np.maximum(big, 0.0)
        return self.controller.track(ctrl, miss)


def step_info(m: int, y_hat: np.ndarray, d_hat: float, aim: Aim, gap: bool) -> StepInfo:
    """The values of a step's event, as plain floats."""
    out, y_ref = aim
    target = (
        (float("nan"), float("nan"))
        if out is None
        else (float(out.target[0]), float(out.target[1]))
    )
    return StepInfo(
        m, (float(y_hat[0]), float(y_hat[1])), float(d_hat), target,
        (float(y_ref[0]), float(y_ref[1])), gap,
    )
