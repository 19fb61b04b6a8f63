"""Plant, disturbance and augmented models of section 3.1, built with python-control.

Everything here is derived from the continuous-time motor model (44) and the
disturbance matrices (50)-(51); nothing is typed in from the paper's discrete
results.

* :func:`motor_model` -- G_p(s) of (44) and its ZOH discretization at T, (5)-(6).
* :func:`disturbance_model` -- the disturbance generator (7) with (50)-(51).
* :func:`augmented_model` -- the augmented system (8)-(10), for two wheel motors
  that share one disturbance signal (section 2.2, item (v)).
* :func:`lifted` -- the lifted representation (11) over N-bar fast periods, and
  the lifted process-noise covariance W_e of (19).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control as ct
import numpy as np


@dataclass(frozen=True)
class MotorModel:
    """One DC wheel motor: G_p(s) = K / (tau s + 1), eq. (44), output rad/s, input V.

    The state-space realisation is scaled so that C_p = 1, i.e. the state *is*
    the wheel speed; this keeps the measurement equation (5) trivially readable.
    """

    K: float
    tau: float
    T: float
    Gp_s: ct.TransferFunction
    ss_c: ct.StateSpace
    ss_T: ct.StateSpace

    @property
    def Ap(self) -> float:
        return float(self.ss_T.A[0, 0])

    @property
    def Bp(self) -> float:
        return float(self.ss_T.B[0, 0])

    @property
    def Cp(self) -> float:
        return float(self.ss_T.C[0, 0])

    @property
    def Gp_z(self) -> ct.TransferFunction:
        """Eq. (6): the ZOH discretization of (44) at period T."""
        return ct.tf(self.ss_T)

    def substep(self, dt: float) -> tuple[float, float]:
        """Exact ZOH transition (a, b) over dt < T, for integrating the pose on a fine step."""
        d = ct.c2d(self.ss_c, dt, method="zoh")
        return float(d.A[0, 0]), float(d.B[0, 0])


def motor_model(K: float, tau: float, T: float) -> MotorModel:
    """Build eq. (44) and discretize it at T under ZOH, eqs. (5)-(6)."""
    if not (np.isfinite(K) and np.isfinite(tau) and tau > 0 and T > 0):
        raise ValueError(
            f"motor model needs finite K, tau > 0 and T > 0 (got K={K}, tau={tau}, T={T})"
        )
    Gp_s = ct.tf([K], [tau, 1.0])
    ss_c = ct.tf2ss(Gp_s)
    # Similarity transform x' = C x makes C' = 1 (the state is the wheel speed).
    ss_c = ct.similarity_transform(ss_c, np.atleast_2d(ss_c.C[0, 0]))
    ss_T = ct.c2d(ss_c, T, method="zoh")
    return MotorModel(K=K, tau=tau, T=T, Gp_s=Gp_s, ss_c=ss_c, ss_T=ss_T)


@dataclass(frozen=True)
class DisturbanceModel:
    """Eq. (7): x_d(k+1) = A_d x_d(k) + B_d w~(k), d(k) = C_d x_d(k), at period T.

    ``ss`` is the realisation as given by (50)-(51). ``ss_scaled`` is the same
    system after the similarity transform x_d' = |C_d| x_d: with C_d = [0, 1e5]
    the published state lives around 1e-5, which makes Riccati iterations badly
    conditioned; the scaled state is in volts and gives identical estimates of d.
    """

    ss: ct.StateSpace
    ss_scaled: ct.StateSpace
    W: float  # variance of the broadband noise w~

    @property
    def Ad(self) -> np.ndarray:
        return np.asarray(self.ss_scaled.A)

    @property
    def Bd(self) -> np.ndarray:
        return np.asarray(self.ss_scaled.B)

    @property
    def Cd(self) -> np.ndarray:
        return np.asarray(self.ss_scaled.C)

    def stationary_cov(self) -> np.ndarray:
        """Stationary covariance of the scaled state (discrete Lyapunov equation)."""
        return np.asarray(ct.dlyap(self.Ad, self.W * self.Bd @ self.Bd.T))

    def stationary_rms(self) -> float:
        """RMS of d under the stationary distribution, in volts."""
        P = self.stationary_cov()
        return float(np.sqrt((self.Cd @ P @ self.Cd.T)[0, 0]))


def disturbance_model(Ad: list, Bd: list, Cd: list, W: float, T: float) -> DisturbanceModel:
    """Build eq. (7) from the matrices (50)-(51) and the noise variance W = Cov(w~)."""
    A = np.asarray(Ad, dtype=float)
    B = np.asarray(Bd, dtype=float).reshape(-1, 1)
    C = np.asarray(Cd, dtype=float).reshape(1, -1)
    if A.shape != (B.shape[0], B.shape[0]) or C.shape[1] != A.shape[0]:
        raise ValueError(
            f"disturbance matrices do not fit: Ad {A.shape}, Bd {B.shape}, Cd {C.shape}"
        )
    if not W >= 0:
        raise ValueError(f"disturbance noise variance W must be >= 0 (got {W})")
    if max(abs(np.linalg.eigvals(A))) >= 1.0:
        raise ValueError("disturbance model A_d must be stable (spectral radius < 1)")
    ss = ct.ss(A, B, C, 0, T)
    scale = float(np.linalg.norm(C))
    ss_scaled = ct.similarity_transform(ss, scale * np.eye(A.shape[0]))
    return DisturbanceModel(ss=ss, ss_scaled=ss_scaled, W=float(W))


@dataclass(frozen=True)
class AugmentedModel:
    """Eqs. (8)-(10) for two wheel motors (right, left) sharing one disturbance.

    State x = [x_p,r, x_p,l, x_d]; inputs u = [u_r, u_l]; outputs y = [w_r, w_l].
    A = [[A_p, 0, B_p C_d], [0, A_p, B_p C_d], [0, 0, A_d]], B = blockdiag(B_p, B_p) over 0,
    B_w = [0; 0; B_d], C = [C_p, 0, 0; 0, C_p, 0], C-bar = [0, 0, C_d]. With one wheel
    this is exactly (8).
    """

    A: np.ndarray
    B: np.ndarray
    Bw: np.ndarray
    C: np.ndarray
    Cbar: np.ndarray
    W: float
    T: float
    _lifted_cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def lifted(self, Nbar: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eq. (11) over Nbar fast periods; see :func:`lifted`."""
        return lifted(self, Nbar)


def augmented_model(motor: MotorModel, dist: DisturbanceModel, n_wheels: int = 2) -> AugmentedModel:
    """Assemble (8)-(10) from the discretized motor and disturbance models."""
    Ap, Bp, Cp = motor.Ap, motor.Bp, motor.Cp
    Ad, Bd, Cd = dist.Ad, dist.Bd, dist.Cd
    nd = Ad.shape[0]
    n = n_wheels + nd
    A = np.zeros((n, n))
    B = np.zeros((n, n_wheels))
    C = np.zeros((n_wheels, n))
    for i in range(n_wheels):
        A[i, i] = Ap
        A[i, n_wheels:] = Bp * Cd[0]
        B[i, i] = Bp
        C[i, i] = Cp
    A[n_wheels:, n_wheels:] = Ad
    Bw = np.zeros((n, 1))
    Bw[n_wheels:, :] = Bd
    Cbar = np.zeros((1, n))
    Cbar[0, n_wheels:] = Cd[0]
    return AugmentedModel(A=A, B=B, Bw=Bw, C=C, Cbar=Cbar, W=dist.W, T=motor.T)


def lifted(model: AugmentedModel, Nbar: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lifted representation (11) over ``Nbar`` fast periods.

    Returns ``(A^Nbar, Gamma, W_e)`` where ``Gamma[c] = A^(Nbar-1-c) B`` (so the
    input contribution is ``sum_c Gamma[c] u_(k+c)``) and ``W_e`` is the covariance
    of the lifted process noise ``sum_c A^(Nbar-1-c) B_w w~_(k+c)``.

    Note on (19): the paper prints ``W_e = (sum_c A^.. B_w) W (sum_c A^.. B_w)^t``,
    which is the covariance only if w~ were the *same* sample over the whole
    interval. For white w~ (as section 3.3 assumes) the terms are independent and
    the covariances add: ``W_e = sum_c A^.. B_w W B_w^t A^..^t``. We use the
    latter; ``tests/common/test_models.py`` checks it against Monte Carlo.
    """
    Nbar = int(Nbar)
    hit = model._lifted_cache.get(Nbar)
    if hit is not None:
        return hit
    if Nbar < 1:
        raise ValueError(f"Nbar must be >= 1 (got {Nbar})")
    n = model.n
    powers = [np.eye(n)]
    for _ in range(Nbar):
        powers.append(model.A @ powers[-1])
    Gamma = np.stack([powers[Nbar - 1 - c] @ model.B for c in range(Nbar)])
    We = np.zeros((n, n))
    for c in range(Nbar):
        g = powers[Nbar - 1 - c] @ model.Bw
        We += model.W * (g @ g.T)
    out = (powers[Nbar], Gamma, We)
    model._lifted_cache[Nbar] = out
    return out


def paper_lifted_We(model: AugmentedModel, Nbar: int) -> np.ndarray:
    """The W_e of (19) exactly as printed (see the note in :func:`lifted`)."""
    n = model.n
    s = np.zeros((n, 1))
    P = np.eye(n)
    for _ in range(Nbar):
        s += P @ model.Bw
        P = model.A @ P
    return model.W * (s @ s.T)
