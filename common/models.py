"""Plant, disturbance and augmented models of section 3.1, with NumPy and SciPy's linalg.

Everything here is derived from the continuous-time motor model (44) and the
disturbance matrices (50)-(51); nothing is typed in from the paper's discrete
results. python-control is kept out of this floor (it takes 1.3 s to import);
the designs that need it live in ``base_station``.

* :func:`motor_model` -- G_p(s) of (44) and its ZOH discretization at T, (5)-(6).
* :func:`disturbance_model` -- the disturbance generator (7) with (50)-(51).
* :func:`augmented_model` -- the augmented system (8)-(10), for two wheel motors
  that share one disturbance signal (section 2.2, item (v)).
* :func:`lifted` -- the lifted representation (11) over N-bar fast periods, and
  the lifted process-noise covariance W_e of (19).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class MotorModel:
    """One DC wheel motor: G_p(s) = K / (tau s + 1), eq. (44), output rad/s, input V.

    The realisation is scaled so that C_p = 1, i.e. the state *is* the wheel speed;
    ``Ac``, ``Bc`` are the continuous-time matrices and ``Ap``, ``Bp``, ``Cp`` the ZOH
    discretization at T, eq. (5). Transfer functions (``Gp_s``) are built on demand by
    the designs in ``base_station``, which import python-control; this floor does not.
    """

    K: float
    tau: float
    T: float
    Ac: float
    Bc: float
    Ap: float
    Bp: float
    Cp: float = 1.0

    def substep(self, dt: float) -> tuple[float, float]:
        """Exact ZOH transition (a, b) over dt < T, for integrating the pose on a fine step."""
        return _substep(self.Ac, self.Bc, dt)


@functools.lru_cache(maxsize=64)
def _substep(Ac: float, Bc: float, dt: float) -> tuple[float, float]:
    # Cached: every run's plant asks for the same one (a matrix exponential each).
    a, b = _zoh(np.array([[Ac]]), np.array([[Bc]]), dt)
    return float(a[0, 0]), float(b[0, 0])


def _zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretization by the matrix exponential of [[A, B], [0, 0]] dt.

    The same arithmetic as python-control's ``c2d(..., "zoh")`` (which calls SciPy's
    ``cont2discrete``), so the results agree bit for bit; tests/common/test_models.py
    checks it against python-control.
    """
    n, m = A.shape[0], B.shape[1]
    em = np.vstack((np.hstack((A, B)), np.hstack((np.zeros((m, n)), np.zeros((m, m))))))
    ms = scipy.linalg.expm(dt * em)[:n, :]
    return ms[:, :n], ms[:, n:]


def _similarity(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, S: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x' = S x: (S A S^-1, S B, C S^-1), as python-control's ``similarity_transform``."""

    def rsolve(M: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.linalg.solve(M.T, y.T).T

    return rsolve(S, S @ A), S @ B, rsolve(S, C)


def motor_model(K: float, tau: float, T: float) -> MotorModel:
    """Build eq. (44) and discretize it at T under ZOH, eqs. (5)-(6)."""
    if not (np.isfinite(K) and np.isfinite(tau) and tau > 0 and T > 0):
        raise ValueError(
            f"motor model needs finite K, tau > 0 and T > 0 (got K={K}, tau={tau}, T={T})"
        )
    # The controllable canonical form of K / (tau s + 1) (as SciPy's tf2ss gives it):
    # A = -1/tau, B = 1, C = K/tau; then x' = C x makes C' = 1 (the state is the speed).
    num, den = K / tau, 1.0 / tau
    A, B, C = np.array([[-den]]), np.eye(1), np.array([[num]])
    A, B, C = _similarity(A, B, C, np.atleast_2d(C[0, 0]))
    Ad, Bd = _zoh(A, B, T)
    return MotorModel(
        K=K, tau=tau, T=T, Ac=float(A[0, 0]), Bc=float(B[0, 0]),
        Ap=float(Ad[0, 0]), Bp=float(Bd[0, 0]), Cp=float(C[0, 0]),
    )


@dataclass(frozen=True)
class DisturbanceModel:
    """Eq. (7): x_d(k+1) = A_d x_d(k) + B_d w~(k), d(k) = C_d x_d(k), at period T.

    ``A``, ``B``, ``C`` are the realisation as given by (50)-(51). ``Ad``, ``Bd``,
    ``Cd`` are the same system after the similarity transform x_d' = |C_d| x_d: with
    C_d = [0, 1e5] the published state lives around 1e-5, which makes Riccati
    iterations badly conditioned; the scaled state is in volts and gives identical
    estimates of d.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    W: float  # variance of the broadband noise w~
    T: float
    _cov_cache: dict = field(default_factory=dict, compare=False, repr=False)

    def stationary_cov(self) -> np.ndarray:
        """Stationary covariance of the scaled state (discrete Lyapunov equation)."""
        # Solved once per model (every run's plant draws its initial state from it).
        P = self._cov_cache.get("P")
        if P is None:
            P = np.asarray(
                scipy.linalg.solve_discrete_lyapunov(self.Ad, self.W * self.Bd @ self.Bd.T)
            )
            P.setflags(write=False)
            self._cov_cache["P"] = P
        return P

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
    scale = float(np.linalg.norm(C))
    As, Bs, Cs = _similarity(A, B, C, scale * np.eye(A.shape[0]))
    return DisturbanceModel(A=A, B=B, C=C, Ad=As, Bd=Bs, Cd=Cs, W=float(W), T=float(T))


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
        """The state dimension of (10) (4 with two wheels and a second-order disturbance)."""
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
