"""Model-based dual-rate PI controller of section 3.5 (Fig. 5), derived with python-control.

Design (all from G_p(s) of (44) and the continuous PI of (45)):

* ``Gr_NT``, ``Gr_T`` -- the single-rate controllers (46)-(47): the PI (45)
  discretized by forward Euler (s -> (z-1)/h) at NT and T. Forward Euler is the
  only standard method that reproduces the published numerators (6z+4, 6z-1).
* ``M(s)`` -- the desired closed loop, C(s)G_p(s) / (1 + C(s)G_p(s)).
* ``G1`` -- eq. (37): 1 / (1 - M(z^N)), M discretized by ZOH at NT.
* ``G2`` -- eq. (39) (ripple-free): G_R(z) / (1 + G_R(z) G_p(z)), or eq. (38)
  (model matching): M(z) / G_p(z). The published (49) is (38), not the (39) that
  the text names, and its denominator has a transposed digit; see docs/paper-map.md.

The controller runs the structure of Fig. 5: the slow subcontroller G1 at NT on
e = y_ref - y-hat, the hold (36) repeating u1 N times, the fast subcontroller G2
at T. Single-rate control is the special case G1 = G_r, G2 = 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.models import MotorModel
from common.system import System

# python-control (and the SciPy and Matplotlib it imports: over a second of CPU) is imported
# where a design is derived, not with this module: a process that refuses its arguments, its
# key or its checkpoint answers before paying for it.
TYPE_CHECKING = False
if TYPE_CHECKING:
    import control as ct


@dataclass(frozen=True)
class ControllerDesign:
    """All controller transfer functions, normalized (monic denominator)."""

    C_s: ct.TransferFunction
    M_s: ct.TransferFunction
    Gr_NT: ct.TransferFunction
    Gr_T: ct.TransferFunction
    G1: ct.TransferFunction
    G2: ct.TransferFunction
    G2_eq38: ct.TransferFunction
    G2_eq39: ct.TransferFunction
    g2_design: str


def _monic(sys: ct.TransferFunction) -> ct.TransferFunction:
    """Cancel common factors and scale so the denominator's leading coefficient is 1."""
    import control as ct

    sys = ct.minreal(sys, tol=1e-9, verbose=False)
    num = np.atleast_1d(np.squeeze(sys.num[0][0]))
    den = np.atleast_1d(np.squeeze(sys.den[0][0]))
    return ct.tf(num / den[0], den / den[0], sys.dt)


def tf_coeffs(sys: ct.TransferFunction) -> dict[str, list[float]]:
    """Numerator and denominator in descending powers of z, denominator monic."""
    s = _monic(sys)
    return {
        "num": [float(c) for c in np.atleast_1d(np.squeeze(s.num[0][0]))],
        "den": [float(c) for c in np.atleast_1d(np.squeeze(s.den[0][0]))],
    }


def motor_tf(motor: MotorModel) -> ct.TransferFunction:
    """G_p(s) = K / (tau s + 1), eq. (44)."""
    import control as ct

    return ct.tf([motor.K], [motor.tau, 1.0])


def system_design(system: System) -> ControllerDesign:
    """The controller design of a scenario's system, derived once and kept with it."""
    hit = system.design_cache.get("controller")
    if hit is None:
        c = system.cfg["controller"]
        hit = design_controller(system.motor, c["Kp"], c["Ti"], system.N, c["g2_design"])
        system.design_cache["controller"] = hit
    return hit


def design_controller(
    motor: MotorModel, Kp: float, Ti: float, N: int, g2_design: str = "eq39"
) -> ControllerDesign:
    """Derive (46)-(49) from G_p(s) and the PI (45): u = Kp (e + 1/Ti int e)."""
    import control as ct

    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise ValueError(f"N must be an integer >= 1 (got {N!r})")
    if Kp <= 0 or Ti <= 0:
        raise ValueError(f"PI gains must be positive (Kp={Kp}, Ti={Ti})")
    if g2_design not in ("eq38", "eq39"):
        raise ValueError(f"g2_design must be 'eq38' or 'eq39' (got {g2_design!r})")
    T = motor.T
    C_s = ct.tf([Kp * Ti, Kp], [Ti, 0.0])
    Gp_s = motor_tf(motor)
    M_s = _monic(ct.feedback(C_s * Gp_s, 1))
    Gr_NT = _monic(ct.sample_system(C_s, N * T, method="euler"))
    Gr_T = _monic(ct.sample_system(C_s, T, method="euler"))
    Gp_z = ct.sample_system(Gp_s, T, method="zoh")
    M_zN = ct.sample_system(M_s, N * T, method="zoh")
    M_z = ct.sample_system(M_s, T, method="zoh")
    G1 = _monic(1 / (1 - M_zN))
    G2_eq38 = _monic(M_z / Gp_z)
    G2_eq39 = _monic(Gr_T / (1 + Gr_T * Gp_z))
    G2 = G2_eq39 if g2_design == "eq39" else G2_eq38
    return ControllerDesign(
        C_s=C_s,
        M_s=M_s,
        Gr_NT=Gr_NT,
        Gr_T=Gr_T,
        G1=G1,
        G2=G2,
        G2_eq38=G2_eq38,
        G2_eq39=G2_eq39,
        g2_design=g2_design,
    )


class DiscreteFilter:
    """A SISO discrete transfer function run sample by sample, for ``n_ch`` channels.

    The state-space realisation comes from python-control; the state is kept as a
    plain array so that it can be copied and restored cheaply (the base station
    replays and plans ahead from committed states).
    """

    def __init__(self, sys: ct.TransferFunction | float, n_ch: int = 2) -> None:
        if isinstance(sys, (int, float)):
            self.A = np.zeros((0, 0))
            self.B = np.zeros((0, 1))
            self.C = np.zeros((1, 0))
            self.D = float(sys)
        else:
            import control as ct

            ss = ct.tf2ss(sys)
            self.A = np.asarray(ss.A, dtype=float)
            self.B = np.asarray(ss.B, dtype=float)
            self.C = np.asarray(ss.C, dtype=float)
            self.D = float(np.asarray(ss.D)[0, 0])
        self.n_ch = n_ch

    def zero_state(self) -> np.ndarray:
        """The rest state, one column per channel."""
        return np.zeros((self.A.shape[0], self.n_ch))

    def step(self, state: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One sample: returns (output, next_state) for the channel vector e."""
        y = self.C @ state + self.D * e
        nxt = self.A @ state + self.B @ e[None, :]
        return y[0], nxt


@dataclass
class ControllerState:
    """Internal states of G1 and G2 (both wheels), copied by value."""

    g1: np.ndarray
    g2: np.ndarray

    def copy(self) -> ControllerState:
        """An independent copy (the station replays and plans from committed states)."""
        return ControllerState(self.g1.copy(), self.g2.copy())


class DualRateController:
    """The structure of Fig. 5 for both wheels: G1 at NT, hold (36), G2 at T.

    ``step(state, e)`` consumes one NT-period error vector (right, left) and
    returns the N fast-rate actions (N x 2) and the next state. It does not add
    the disturbance compensation: the base station does, with d-hat per T slot.

    One NT period of G1 -> hold -> G2 is linear in (state, e), so it is folded
    into one matrix product; ``step_reference`` runs the three blocks one sample
    at a time and the tests check that both agree.
    """

    def __init__(
        self, G1: ct.TransferFunction | float, G2: ct.TransferFunction | float, N: int
    ) -> None:
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
            raise ValueError(f"N must be an integer >= 1 (got {N!r})")
        self.N = int(N)
        self._g1 = DiscreteFilter(G1)
        self._g2 = DiscreteFilter(G2)
        self._n1 = self._g1.A.shape[0]
        self._n2 = self._g2.A.shape[0]
        self._fold()

    def _fold(self) -> None:
        # Columns: unit impulses in each state entry and in e (per channel the maps
        # are identical, so one channel suffices).
        n1, n2 = self._n1, self._n2
        dim = n1 + n2 + 1
        self._Phi = np.zeros((n1 + n2, dim))
        self._Psi = np.zeros((self.N, dim))
        for j in range(dim):
            v = np.zeros(dim)
            v[j] = 1.0
            st = ControllerState(v[:n1, None].copy(), v[n1 : n1 + n2, None].copy())
            out, nxt = self.step_reference(st, v[dim - 1 :], n_ch=1)
            self._Phi[:, j] = np.concatenate([nxt.g1[:, 0], nxt.g2[:, 0]])
            self._Psi[:, j] = out[:, 0]
        self._L = tracking_gain(self._Phi[:, : n1 + n2], self._Psi[:, : n1 + n2])
        # step() takes both maps in one product.
        self._PhiPsi = np.vstack([self._Phi, self._Psi])

    def track(self, nxt: ControllerState, miss: np.ndarray) -> ControllerState:
        """The state after a period whose N actions were changed by ``miss`` (N x n_ch).

        ``nxt`` is the state that :meth:`step` returned for the period, ``miss`` the
        actions played minus those computed. The correction L miss makes the state an
        observer of the controller that produced what was played (observer-based
        anti-windup): an older packet's actions while the new one travels, 0 V before the
        first packet, a clipped action. Without it G1's integrator winds up on errors it
        never acted on and drives the actions to the rails (docs/design.md).
        """
        corr = self._L @ np.asarray(miss, dtype=float)
        return ControllerState(nxt.g1 + corr[: self._n1], nxt.g2 + corr[self._n1 :])

    def initial_state(self) -> ControllerState:
        """G1 and G2 at rest."""
        return ControllerState(self._g1.zero_state(), self._g2.zero_state())

    def step_reference(
        self, state: ControllerState, e: np.ndarray, n_ch: int = 2
    ) -> tuple[np.ndarray, ControllerState]:
        """G1, hold, G2 sample by sample (the definition; ``step`` is its folded form)."""
        u1, g1 = self._g1.step(state.g1, np.asarray(e, dtype=float))
        g2 = state.g2
        out = np.empty((self.N, n_ch))
        # The hold (36) repeats u1 over the N fast slots of the period.
        for i in range(self.N):
            out[i], g2 = self._g2.step(g2, u1)
        return out, ControllerState(g1, g2)

    def step(self, state: ControllerState, e: np.ndarray) -> tuple[np.ndarray, ControllerState]:
        """One NT period of Fig. 5 -- G1, the hold (36), G2 N times -- as one matrix product:
        the N x 2 fast-rate actions and the next state (equal to :meth:`step_reference`)."""
        n1, n = self._n1, self._n1 + self._n2
        z = np.empty((n + 1, state.g1.shape[1]))
        z[:n1] = state.g1
        z[n1:n] = state.g2
        z[n] = e
        r = self._PhiPsi @ z
        return r[n:], ControllerState(r[:n1], r[n1:n])


def tracking_gain(Phi: np.ndarray, Psi: np.ndarray, r: float = 1.0) -> np.ndarray:
    """L of :meth:`DualRateController.track`, for one channel.

    Over one period the controller's state moves as x+ = Phi x (+ terms in e) and its N
    actions are Psi x (+ terms in e). x+ = Phi x + L (u_played - Psi x) is an observer of
    the controller that played u_played; L is the steady Kalman predictor gain of
    (Phi, Psi) for unit state noise and action noise r (python-control ``dlqe``), so
    that Phi - L Psi is stable (its poles are within 0.4 for the paper's design).
    """
    n, m = Phi.shape[0], Psi.shape[0]
    if n == 0:
        return np.zeros((0, m))
    import control as ct

    Lf, _, _ = ct.dlqe(Phi, np.eye(n), Psi, np.eye(n), r * np.eye(m))
    return Phi @ np.asarray(Lf)


def make_controller(design: ControllerDesign, mode: str, N: int) -> DualRateController:
    """Controller for a scenario mode: 'single_rate' (G_r at the sensing period) or 'dual_rate'."""
    if mode == "dual_rate":
        return DualRateController(design.G1, design.G2, N)
    if mode == "single_rate":
        # G_r at the sensing period NT (with N = 1 this is (47), else (46)), held N slots.
        return DualRateController(design.Gr_NT, 1.0, N)
    raise ValueError(f"unknown control mode {mode!r}")
