"""Time-varying dual-rate Kalman filter (TVDRKF), section 3.3, eqs. (16)-(21).

The filter works on the augmented model (10) at the fast period T. A correction
happens only when a measurement reaches the base station; between corrections
the state is predicted open loop with the inputs that the actuator applied.

* multiplicity (16): m = k - k_ls, N-bar = m N;
* correction (17) with the gain K(N-bar) of (18)-(19);
* prediction (20) over hN fast steps;
* outputs and disturbance (21): y-hat = C x-hat, d-hat = C-bar x-hat (the paper
  prints C for both; the disturbance needs C-bar, see docs/paper-map.md).

K(N-bar) is the fixed point of the recursion (18) for a constant N-bar, i.e. the
stationary Kalman gain of the system lifted over N-bar fast periods, obtained with
python-control's ``dlqe`` and cached per N-bar.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    # Not at run time: the configuration loads this class (the default estimator's
    # schema) in every process, before any model is built.
    from common.models import AugmentedModel
    from common.system import System


class TVDRKF:
    """Eqs. (16)-(21) for the two-wheel augmented model.

    ``V`` is the measurement-noise covariance (2x2). ``W`` is the filter's design
    value of Cov(w~) (it may differ from the true one: a tuning knob).
    ``q_motor`` adds white process noise on each motor state, which covers what
    the model does not (saturation, unmodelled inputs).

    The paper's :class:`common.plugins.Estimator`, entry point ``tvdrkf`` of
    ``wsn_ugv.estimators``; its design values are in the config's ``[filter]``.
    """

    #: No ``[estimator.params]``: W_scale and q_motor are in [filter].
    PARAMS: ClassVar[dict[str, Any]] = {}

    @classmethod
    def from_config(cls, system: System, params: dict[str, Any]) -> TVDRKF:
        """The scenario's TVDRKF (:func:`system_filter`)."""
        return system_filter(system)

    def __init__(
        self,
        model: AugmentedModel,
        V: np.ndarray,
        W: float | None = None,
        q_motor: float = 0.0,
        cache: dict | None = None,
    ) -> None:
        self.model = model
        self.V = np.atleast_2d(np.asarray(V, dtype=float))
        if self.V.shape != (model.C.shape[0],) * 2:
            raise ValueError(f"V must be {model.C.shape[0]}x{model.C.shape[0]}")
        self.W = model.W if W is None else float(W)
        self.q_motor = float(q_motor)
        # A shared cache must be keyed on everything the gains depend on.
        key = (
            self.W,
            self.q_motor,
            self.V.tobytes(),
            model.A.tobytes(),
            model.Bw.tobytes(),
            model.C.tobytes(),
        )
        store = {} if cache is None else cache.setdefault(key, {})
        self._gains: dict[int, np.ndarray] = store.setdefault("K", {})
        self._covs: dict[int, np.ndarray] = store.setdefault("M", {})
        # The prediction's stacked maps per horizon length (see predict), shared like the
        # gains; they depend on A and B only.
        lifts = {} if cache is None else cache.setdefault(("predict", model.A.tobytes(),
                                                            model.B.tobytes()), {})
        self._lifts: dict[int, np.ndarray] = lifts

    def lifted_We(self, Nbar: int) -> np.ndarray:
        """W_e of (19) for the filter's W, plus the motor process noise over N-bar steps."""
        A = self.model.A
        n = self.model.n
        Q = self.W * (self.model.Bw @ self.model.Bw.T)
        nw = self.model.C.shape[0]
        Q[:nw, :nw] += self.q_motor * np.eye(nw)
        We = np.zeros((n, n))
        P = np.eye(n)
        for _ in range(Nbar):
            We += P @ Q @ P.T
            P = A @ P
        return We

    def gain(self, Nbar: int) -> np.ndarray:
        """K(N-bar) of (18): stationary filter gain for measurements every N-bar fast periods."""
        if isinstance(Nbar, bool) or int(Nbar) != Nbar:
            raise ValueError(f"N-bar must be a whole number of fast periods (got {Nbar!r})")
        Nbar = int(Nbar)
        K = self._gains.get(Nbar)
        if K is None:
            if Nbar < 1:
                raise ValueError(f"N-bar must be >= 1 (got {Nbar})")
            A_N = np.linalg.matrix_power(self.model.A, Nbar)
            We = self.lifted_We(Nbar)
            n = self.model.n
            C = self.model.C
            # dlqe solves the Riccati equation (18) at its fixed point; M is the a-priori
            # covariance. Imported here: the configuration loads this class (the default
            # estimator's schema) in every process, and the robot's must not pay for
            # python-control's imports.
            import control as ct

            _, M, _ = ct.dlqe(A_N, np.eye(n), C, We, self.V)
            M = np.asarray(M)
            K = M @ C.T @ np.linalg.inv(C @ M @ C.T + self.V)
            self._gains[Nbar] = K
            self._covs[Nbar] = M
        return K

    def prior_cov(self, Nbar: int) -> np.ndarray:
        """M of (18) (a-priori covariance) for N-bar."""
        self.gain(Nbar)
        return self._covs[int(Nbar)]

    def correct(
        self, x_prior: np.ndarray, y: np.ndarray, Nbar: int, mask: np.ndarray | None = None
    ) -> np.ndarray:
        """Eq. (17): x(k|k) = x(k|k-N-bar) + K(N-bar) [y_k - C x(k|k-N-bar)].

        ``mask`` (0/1 per state) restricts the update to some states; the base
        station uses it when it cannot tell which inputs were applied, so that an
        input error is not mistaken for disturbance.
        """
        K = self.gain(Nbar)
        innov = np.asarray(y, dtype=float) - self.model.C @ x_prior
        dx = K @ innov
        if mask is not None:
            dx = dx * mask
        return x_prior + dx

    def predict(
        self, x: np.ndarray, u: np.ndarray, d_scale: np.ndarray | None = None
    ) -> np.ndarray:
        """Eq. (20): states x(k+l|k), l = 0..L, for the fast-rate inputs u (L x 2).

        ``d_scale`` (one factor per step, 1 = as modelled) scales how much of the disturbance
        reaches the motors: the actuator's safety watchdog ramps the whole drive down and
        brakes (sensor_node/watchdog.py), so under it the motors see ``scale * d``.
        """
        A, B = self.model.A, self.model.B
        u = np.asarray(u, dtype=float)
        L = u.shape[0]
        if d_scale is None:
            # All L states at once, x(k+l) = A^l x + sum_c A^(l-1-c) B u_c, from the
            # stacked map of :meth:`_lift` (one product instead of 2 L: the recursion's
            # sum in another order, the last bits differ).
            M = self._lift(L)
            return (M @ np.concatenate((x, u.reshape(-1)))).reshape(L + 1, -1)
        out = np.empty((L + 1, x.shape[0]))
        out[0] = x
        nw = self.model.C.shape[0]
        for i in range(u.shape[0]):
            Ai = A
            if d_scale[i] != 1.0:
                Ai = A.copy()
                Ai[:nw, nw:] *= d_scale[i]
            out[i + 1] = Ai @ out[i] + B @ u[i]
        return out

    def _lift(self, L: int) -> np.ndarray:
        """The map from [x; u_0; ...; u_(L-1)] to [x; x(k+1); ...; x(k+L)] of eq. (20):
        block rows [I, 0] and [A^l, G_l] with G_l[c] = A^(l-1-c) B for c < l; cached per L."""
        hit = self._lifts.get(L)
        if hit is not None:
            return hit
        A, B = self.model.A, self.model.B
        n, m = B.shape
        powers = [np.eye(n)]
        for _ in range(L):
            powers.append(A @ powers[-1])
        AB = [p @ B for p in powers[:L]]
        M = np.zeros(((L + 1) * n, n + L * m))
        for i in range(L + 1):
            M[i * n : (i + 1) * n, :n] = powers[i]
            for c in range(i):
                M[i * n : (i + 1) * n, n + c * m : n + (c + 1) * m] = AB[i - 1 - c]
        M.setflags(write=False)
        self._lifts[L] = M
        return M

    def output(self, x: np.ndarray) -> np.ndarray:
        """Eq. (21), first line: the estimated wheel speeds C x."""
        return self.model.C @ x

    def disturbance(self, x: np.ndarray) -> np.ndarray:
        """Eq. (21), second line (with C-bar): the estimated disturbance, volts."""
        return self.model.Cbar @ np.asarray(x).T


def system_filter(system: System) -> TVDRKF:
    """The TVDRKF of a scenario's system with its configured design values, sharing the
    system's gain cache: the one place the station and the design report build it."""
    from common.system import measurement_cov

    fc = system.cfg["filter"]
    return TVDRKF(
        system.model,
        measurement_cov(system),
        W=system.model.W * fc["W_scale"],
        q_motor=fc["q_motor"],
        cache=system.gain_cache,
    )
