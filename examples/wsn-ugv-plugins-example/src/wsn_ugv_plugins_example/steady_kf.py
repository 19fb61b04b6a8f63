"""A plain steady-state Kalman filter: a :class:`common.plugins.Estimator`.

One gain for every measurement, whatever the time since the last one: the stationary
Kalman gain of the augmented model (10) lifted over the nominal sensing period NT,
from the discrete algebraic Riccati equation (scipy's ``solve_discrete_are``). The
paper's TVDRKF instead uses K(N-bar) for the actual interval N-bar (16)-(19); the two
agree when every sample arrives (N-bar = N), and differ under event triggering and
dropouts, which is what this filter is for: a baseline.

Config::

    [estimator]
    kind = "steady_kf"
    [estimator.params]
    W_scale = 4.0      # the filter's Cov(w~) over the model's
    q_motor = 1.0e-5   # white process noise on each motor state per T
    periods = 1        # the design interval, in sensing periods NT
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import scipy.linalg


class SteadyStateKF:
    """x(k|k) = x(k|k-N-bar) + K [y_k - C x(k|k-N-bar)], K fixed (designed for ``Nbar``)."""

    #: The schema and defaults of ``[estimator.params]``.
    PARAMS: ClassVar[dict[str, Any]] = {"W_scale": 4.0, "q_motor": 1.0e-5, "periods": 1}

    def __init__(self, model: Any, V: np.ndarray, W: float, q_motor: float,  # noqa: ANN401
                 Nbar: int) -> None:
        if Nbar < 1:
            raise ValueError(f"the design interval must be >= 1 fast period (got {Nbar})")
        self.model = model
        A, C, n = model.A, model.C, model.n
        nw = C.shape[0]
        Q = W * (model.Bw @ model.Bw.T)
        Q[:nw, :nw] += q_motor * np.eye(nw)
        # Process noise accumulated over Nbar fast steps: sum A^i Q A^i'.
        Q_N = np.zeros((n, n))
        P = np.eye(n)
        for _ in range(Nbar):
            Q_N += P @ Q @ P.T
            P = A @ P
        A_N = np.linalg.matrix_power(A, Nbar)
        V = np.atleast_2d(np.asarray(V, dtype=float))
        # The filter DARE is the control DARE of the dual system (A', C').
        M = scipy.linalg.solve_discrete_are(A_N.T, C.T, Q_N, V)
        self.prior = M
        self.K = M @ C.T @ np.linalg.inv(C @ M @ C.T + V)

    @classmethod
    def from_config(cls, system: Any, params: dict[str, Any]) -> SteadyStateKF:  # noqa: ANN401
        """For the scenario's model and encoder noise, with ``[estimator.params]``."""
        if params["periods"] < 1:
            raise ValueError(f"estimator.params.periods must be >= 1 (got {params['periods']})")
        std = max(system.cfg["noise"]["std"], 1e-4)
        return cls(
            system.model,
            std**2 * np.eye(2),
            W=system.model.W * params["W_scale"],
            q_motor=params["q_motor"],
            Nbar=params["periods"] * system.N,
        )

    def gain(self, Nbar: int) -> np.ndarray:
        """The one gain, whatever N-bar."""
        return self.K

    def correct(
        self, x_prior: np.ndarray, y: np.ndarray, Nbar: int, mask: np.ndarray | None = None
    ) -> np.ndarray:
        """The correction with the fixed gain; ``mask`` limits it to some states."""
        dx = self.K @ (np.asarray(y, dtype=float) - self.model.C @ x_prior)
        if mask is not None:
            dx = dx * mask
        return x_prior + dx

    def predict(
        self, x: np.ndarray, u: np.ndarray, d_scale: np.ndarray | None = None
    ) -> np.ndarray:
        """Open-loop states over the fast inputs ``u`` (L x 2): (L+1) x n."""
        A, B = self.model.A, self.model.B
        nw = self.model.C.shape[0]
        u = np.asarray(u, dtype=float)
        out = np.empty((u.shape[0] + 1, x.shape[0]))
        out[0] = x
        for i in range(u.shape[0]):
            Ai = A
            if d_scale is not None and d_scale[i] != 1.0:
                # The watchdog scales the whole drive, the disturbance's share included.
                Ai = A.copy()
                Ai[:nw, nw:] *= d_scale[i]
            out[i + 1] = Ai @ out[i] + B @ u[i]
        return out

    def output(self, x: np.ndarray) -> np.ndarray:
        """The estimated wheel speeds C x."""
        return self.model.C @ x

    def disturbance(self, x: np.ndarray) -> np.ndarray:
        """The estimated disturbance C-bar x, V."""
        return self.model.Cbar @ np.asarray(x).T
