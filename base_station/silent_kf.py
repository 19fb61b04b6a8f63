"""The TVDRKF that also reads silence: the set-valued information of a sample the
sensor's trigger (13) did not send (docs/paper-map.md, "the silent slots").

A silent y_j satisfies ||y_j - y-bar||^2 <= sigma_s ||y_j||^2 + delta_s, y-bar the last
sent y (12): a set-valued measurement (Sijs and Lazar, Automatica 48(5), 2012), folded
in as they do with a Gaussian of the set's moments: y-bar = C x_j + v_j + e_j,
e_j ~ N(0, s r^2 / (d + 2) I), the covariance of a uniform disc of radius r (d = 2).
The station gives y-bar only when the sequence numbers show that the samples between
two measurements were silent, not lost (a loss gives no information: the TVDRKF's
(20) and (17)); a late measurement that fills a gap re-runs the corrections and brings
the silence in then. The gains of an interval of m periods are the periodic fixed
point of the Riccati recursion over its pattern (m - 1 silent pseudo-measurements,
then one real), the counterpart of the TVDRKF's stationary K(N-bar) (18).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from base_station.tvdrkf import TVDRKF

if TYPE_CHECKING:
    from common.models import AugmentedModel
    from common.system import System

#: Riccati iterations over the pattern before giving up on convergence.
_MAX_ITER = 2000
_TOL = 1e-12


class SilentSlotKF(TVDRKF):
    """The TVDRKF (16)-(21) plus a Gaussian-approximated correction at every silent sample.

    ``delta``, ``sigma``: the sensor trigger's (13) constants (the config's [trigger]);
    ``set_scale``: the factor on the covariance r^2 / 4 of the silent set (1 = the uniform
    disc's). The paper's trigger is assumed (``sensor_trigger.kind = "petc"``).

    Entry point ``silent_kf`` of ``wsn_ugv.estimators``; ``[estimator.params]``
    ``set_scale``.
    """

    PARAMS: ClassVar[dict[str, Any]] = {"set_scale": 1.0}

    @classmethod
    def from_config(cls, system: System, params: dict[str, Any]) -> SilentSlotKF:
        """The scenario's TVDRKF design values ([filter]) and trigger constants ([trigger])."""
        from common.system import measurement_cov

        if system.cfg["sensor_trigger"]["kind"] != "petc":
            raise ValueError(
                "silent_kf reads the silence of the paper's trigger (13): "
                f"sensor_trigger.kind must be 'petc' (got {system.cfg['sensor_trigger']['kind']!r})"
            )
        scale = params["set_scale"]
        if isinstance(scale, bool) or not isinstance(scale, int | float) or not scale > 0:
            raise ValueError(f"estimator.params.set_scale must be a number > 0 (got {scale!r})")
        fc, tr = system.cfg["filter"], system.cfg["trigger"]
        return cls(
            system.model,
            measurement_cov(system),
            W=system.model.W * fc["W_scale"],
            q_motor=fc["q_motor"],
            delta=tr["delta_s"],
            sigma=tr["sigma_s"],
            set_scale=float(scale),
        )

    def __init__(
        self,
        model: AugmentedModel,
        V: np.ndarray,
        W: float | None = None,
        q_motor: float = 0.0,
        cache: dict | None = None,
        delta: float = 0.0,
        sigma: float = 0.0,
        set_scale: float = 1.0,
    ) -> None:
        super().__init__(model, V, W, q_motor, cache)
        if not (delta >= 0 and sigma >= 0 and set_scale > 0):
            raise ValueError(f"need delta, sigma >= 0 and set_scale > 0 (got {delta}, {sigma}, "
                             f"{set_scale})")
        self.delta = float(delta)
        self.sigma = float(sigma)
        self.set_scale = float(set_scale)
        self._patterns: dict[tuple[int, int, float], tuple[np.ndarray, np.ndarray]] = {}

    def set_cov(self, y_bar: np.ndarray) -> np.ndarray:
        """R_s: the Gaussian stand-in for the silent set around ``y_bar`` (uniform disc of
        radius^2 delta + sigma ||y-bar||^2, covariance r^2 / (d + 2) I, times set_scale)."""
        y_bar = np.asarray(y_bar, dtype=float)
        d = y_bar.shape[0]
        r2 = self.delta + self.sigma * float(y_bar @ y_bar)
        return self.set_scale * r2 / (d + 2) * np.eye(d)

    def pattern(self, N: int, m: int, r2: float) -> tuple[np.ndarray, np.ndarray]:
        """The periodic fixed point over an interval of m periods of N fast steps whose
        m - 1 first samples are silent (set radius^2 r2): the gains (m x n x 2, the last
        for the real measurement) and the a-posteriori covariances after each (m x n x n)."""
        key = (int(N), int(m), round(float(r2), 12))
        hit = self._patterns.get(key)
        if hit is not None:
            return hit
        if m < 1 or N < 1:
            raise ValueError(f"need m >= 1 and N >= 1 (got m={m}, N={N})")
        A_N = np.linalg.matrix_power(self.model.A, N)
        We = self.lifted_We(N)
        C, V = self.model.C, self.V
        d = C.shape[0]
        Rs = V + self.set_scale * r2 / (d + 2) * np.eye(d)
        n = self.model.n
        P = np.eye(n)
        gains = np.zeros((m, n, d))
        posts = np.zeros((m, n, n))
        for _ in range(_MAX_ITER):
            start = P
            for j in range(m):
                M = A_N @ P @ A_N.T + We
                R = Rs if j < m - 1 else V
                K = M @ C.T @ np.linalg.inv(C @ M @ C.T + R)
                P = (np.eye(n) - K @ C) @ M
                P = 0.5 * (P + P.T)
                gains[j], posts[j] = K, P
            if np.max(np.abs(P - start)) <= _TOL * max(1.0, float(np.max(np.abs(P)))):
                break
        self._patterns[key] = (gains.copy(), posts.copy())
        return self._patterns[key]

    def correct_gap(
        self,
        x0: np.ndarray,
        u: np.ndarray,
        d_scale: np.ndarray | None,
        y: np.ndarray,
        N: int,
        y_bar: np.ndarray | None,
        mask: np.ndarray | None = None,
    ) -> np.ndarray:
        """The states x(k+l|...) over the interval from the last commit x0 to the arriving
        measurement ``y`` ((L+1) x n, L = len(u) = m N), corrected at every silent sample
        (every N-th step before the last) with the pseudo-measurement y-bar, and at the end
        with ``y``. ``y_bar`` None: nothing is known of the samples between (a loss), the
        TVDRKF's (20) and (17). ``mask`` as for :meth:`correct` (every correction)."""
        u = np.asarray(u, dtype=float)
        L = u.shape[0]
        if L % N:
            raise ValueError(f"the interval ({L} fast steps) is not whole periods of N = {N}")
        m = L // N
        if y_bar is None or m <= 1:
            xs = self.predict(x0, u, d_scale)
            xs[-1] = self.correct(xs[-1], y, L, mask)
            return xs
        y_bar = np.asarray(y_bar, dtype=float)
        r2 = self.delta + self.sigma * float(y_bar @ y_bar)
        gains, _ = self.pattern(N, m, r2)
        C = self.model.C
        out = np.empty((L + 1, x0.shape[0]))
        x = np.asarray(x0, dtype=float)
        out[0] = x
        for j in range(m):
            lo, hi = j * N, (j + 1) * N
            seg = self.predict(x, u[lo:hi], None if d_scale is None else d_scale[lo:hi])
            out[lo + 1 : hi + 1] = seg[1:]
            target = y_bar if j < m - 1 else np.asarray(y, dtype=float)
            dx = gains[j] @ (target - C @ seg[-1])
            if mask is not None:
                dx = dx * mask
            x = seg[-1] + dx
            out[hi] = x
        return out
