"""The robot on the sensor node: two DC wheel motors, disturbance, noise, true pose.

* Motors: eq. (5) per wheel at period T (the exact ZOH discretization of (44),
  which is exact here because the actuator holds each action over T).
* Disturbance: eq. (7), one signal d shared by both motors (section 2.2 (v)),
  entering through B_p like the input; its state starts from the stationary
  distribution so that every seed sees a disturbance of typical size.
* Measurement noise v_k: white Gaussian on each wheel speed (encoder quantisation).
* True pose: the differential-drive kinematics (22)-(25) integrated on a fine
  step, with the wheel speeds evolving exactly (first-order response) inside T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.models import DisturbanceModel, MotorModel


@dataclass(frozen=True)
class PlantSample:
    """Truth at one fast slot, for traces and costs."""

    t: float
    w: np.ndarray  # true wheel speeds (r, l), rad/s
    d: float  # disturbance, V
    pose: tuple[float, float, float]


class UGVPlant:
    """The true plant, stepped one fast period T at a time."""

    def __init__(
        self,
        motor: MotorModel,
        dist: DisturbanceModel,
        wheel_radius: float,
        axle_length: float,
        pose0: tuple[float, float, float],
        rng_noise: np.random.Generator,
        rng_disturbance: np.random.Generator,
        noise_std: float,
        disturbance: bool,
        substeps: int = 20,
    ) -> None:
        if substeps < 1:
            raise ValueError("substeps must be >= 1")
        self.motor = motor
        self.dist = dist
        self.r = wheel_radius
        self.l = axle_length
        # Separate streams: switching the noise off leaves the disturbance unchanged.
        self.rng_noise = rng_noise
        self.rng_dist = rng_disturbance
        self.noise_std = float(noise_std)
        self.disturbance_on = disturbance
        self.substeps = substeps
        self.a_sub, self.b_sub = motor.substep(motor.T / substeps)
        self._a_pow = self.a_sub ** np.arange(substeps + 1)
        # Substep j's mean speed (trapezoid) is c_j w_0 + (1 - c_j) w_ss: the same weights
        # carry over to the body velocities, which are linear in the wheel speeds.
        self._c = 0.5 * (self._a_pow[1:] + self._a_pow[:-1])
        self._a_n = float(self._a_pow[-1])
        self._k_ss = self.b_sub / (1.0 - self.a_sub)
        self._th = np.empty(substeps + 1)
        self.w = np.zeros(2)
        self.x, self.y, self.theta = (float(v) for v in pose0)
        self.t = 0.0
        self.slot = 0
        nd = dist.Ad.shape[0]
        if disturbance:
            P = dist.stationary_cov()
            self.xd = rng_disturbance.multivariate_normal(np.zeros(nd), P)
        else:
            self.xd = np.zeros(nd)
        self._sqrtW = math.sqrt(dist.W)

    @property
    def xd(self) -> np.ndarray:
        """The disturbance generator's state x_d of (7) (scaled, see DisturbanceModel)."""
        return self._xd

    @xd.setter
    def xd(self, v: np.ndarray) -> None:
        self._xd = v
        # d is read at every slot (the truth record) and every step: computed once per state.
        self._d = float(self.dist.Cd[0] @ v) if self.disturbance_on else 0.0

    @property
    def d(self) -> float:
        """The disturbance d_k = C_d x_d,k in volts (0 when switched off)."""
        return self._d

    def measure(self) -> np.ndarray:
        """y_k = C_p x_p,k + v_k, eq. (5)."""
        if self.noise_std > 0:
            return self.w + self.rng_noise.normal(0.0, self.noise_std, size=2)
        return self.w.copy()

    def step(self, u: np.ndarray, d_scale: float = 1.0) -> None:
        """Apply u (held over T) and advance one fast period.

        ``d_scale`` < 1 while the safety watchdog ramps the motor bridge's duty cycle down
        (sensor_node/watchdog.py): the input-referred disturbance (supply sag, friction
        changes) reaches the motor through the bridge too, so it is scaled with the drive;
        at 0 the motors are braked and nothing drives them.
        """
        d = self._d if d_scale == 1.0 else d_scale * self._d
        u_r, u_l = float(u[0]) + d, float(u[1]) + d
        n = self.substeps
        h = self.motor.T / n
        r, ax = self.r, self.l
        # Inside T the speeds follow the exact first-order response (ZOH input):
        # w_j = a^j w_0 + (1 - a^j) w_ss, j = 0..n; each substep integrates the trapezoid
        # mean of its end speeds, c_j w_0 + (1 - c_j) w_ss, whose body velocities (31) are
        # v_j = v_ss + c_j (v_0 - v_ss), the same for omega. Plain floats for the two
        # wheels, arrays over the substeps only.
        w0r, w0l = self.w.tolist()
        k = self._k_ss
        ssr, ssl = k * u_r, k * u_l
        v_ss, v_0 = r * (ssr + ssl) / 2.0, r * (w0r + w0l) / 2.0
        om_ss, om_0 = r * (ssr - ssl) / ax, r * (w0r - w0l) / ax
        c = self._c
        dth = (om_ss * h) + c * ((om_0 - om_ss) * h)
        if min(abs(om_ss), abs(om_0)) * h > 1e-8 and (om_ss > 0.0) == (om_0 > 0.0):
            # No substep turns by less than 1e-9 rad (c_j is in (0, 1], so every omega_j
            # lies between omega_0 and omega_ss): the exact arc everywhere,
            # dx = (v/om)(sin th1 - sin th0), as one product over the substeps.
            th = self._th
            th[0] = 0.0
            dth.cumsum(out=th[1:])
            th += self.theta
            sn, cs = np.sin(th), np.cos(th)
            q = ((v_ss * h) + c * ((v_0 - v_ss) * h)) / dth
            self.x += float(q @ (sn[1:] - sn[:-1]))
            self.y -= float(q @ (cs[1:] - cs[:-1]))
            self.theta = float(th[-1])
        else:
            v = v_ss + c * (v_0 - v_ss)
            th0 = self.theta + np.concatenate([[0.0], np.cumsum(dth)[:-1]])
            th1 = th0 + dth
            small = np.abs(dth) < 1e-9
            safe = np.where(small, 1.0, dth)
            # Exact arc: dx = (v/om)(sin th1 - sin th0); its small-angle limit is v h cos(mid).
            dx = np.where(
                small, v * h * np.cos(th0 + dth / 2), v * h * (np.sin(th1) - np.sin(th0)) / safe
            )
            dy = np.where(
                small, v * h * np.sin(th0 + dth / 2), -v * h * (np.cos(th1) - np.cos(th0)) / safe
            )
            self.x += float(np.sum(dx))
            self.y += float(np.sum(dy))
            self.theta = float(th1[-1])
        a_n = self._a_n
        self.w = np.array([a_n * w0r + (1.0 - a_n) * ssr, a_n * w0l + (1.0 - a_n) * ssl])
        if self.disturbance_on:
            w_tilde = self.rng_dist.normal(0.0, self._sqrtW)
            self.xd = self.dist.Ad @ self.xd + self.dist.Bd[:, 0] * w_tilde
        self.slot += 1
        self.t = self.slot * self.motor.T

    def sample(self) -> PlantSample:
        """The true state now (wheel speeds, d, pose), without noise: for the traces."""
        return PlantSample(self.t, self.w.copy(), self.d, (self.x, self.y, self.theta))
