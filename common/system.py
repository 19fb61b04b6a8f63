"""Build the models and designs of a scenario once, for every shell to share.

Both the virtual-time runner and the wall-clock processes call
:func:`build_system`, so they run the same models, controller and filter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.config import Scenario
from common.models import (
    AugmentedModel,
    DisturbanceModel,
    MotorModel,
    augmented_model,
    disturbance_model,
    motor_model,
)
from common.path import Path, make_path

T_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class System:
    """A scenario's models at the fast period T: motor (5)-(6), disturbance (7), augmented
    model (8)-(10), the path, N (NT the sensing period) and the packet horizon h; plus the
    caches of the designs built on first use (the TVDRKF gains (18), the controller)."""

    scenario: Scenario
    T: float
    N: int
    T_ns: int
    motor: MotorModel
    disturbance: DisturbanceModel
    model: AugmentedModel
    path: Path
    h: int  # packet horizon in sensing periods (1 without packet-based control)
    # K(N-bar) and M(N-bar) of the TVDRKF, shared by every run of this system: the
    # Riccati solutions depend only on the models, not on the seed.
    gain_cache: dict = field(default_factory=dict, compare=False, repr=False)
    # The base station's controller design (base_station.dual_rate.system_design), built
    # on first use: the sensor node never needs it, nor python-control.
    design_cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def cfg(self) -> dict:
        """The scenario's effective configuration (defaults, user file, overrides)."""
        return self.scenario.cfg

    @property
    def pose0(self) -> tuple[float, float, float]:
        """The initial pose (x, y, theta): the path's start, aligned with its first segment."""
        x, y = self.path.start
        return float(x), float(y), self.path.heading_at_start()


def disturbance_W_for_rms(dist_cfg: dict, T: float) -> float:
    """Cov(w~) giving the configured stationary RMS of d (the Lyapunov solution is linear in W)."""
    unit = disturbance_model(dist_cfg["Ad"], dist_cfg["Bd"], dist_cfg["Cd"], 1.0, T)
    return (dist_cfg["rms"] / unit.stationary_rms()) ** 2


def build_system(scenario: Scenario) -> System:
    """The models (5)-(10) and the path of a scenario, at T = timing.T. No controller or
    filter design here: the base station builds those on first use (python-control)."""
    cfg = scenario.cfg
    T = cfg["timing"]["T"]
    N = cfg["timing"]["N"]
    T_ns = round(T * T_NS_PER_S)
    if abs(T_ns / T_NS_PER_S - T) > 1e-12:
        raise ValueError(f"timing.T = {T} is not a whole number of nanoseconds")
    motor = motor_model(cfg["plant"]["K"], cfg["plant"]["tau"], T)
    dc = cfg["disturbance"]
    W = disturbance_W_for_rms(dc, T)
    dist = disturbance_model(dc["Ad"], dc["Bd"], dc["Cd"], W, T)
    model = augmented_model(motor, dist)
    path = make_path(cfg["path"]["kind"], cfg["path"]["size"], laps=cfg["run"]["laps"])
    h = cfg["packet"]["h"] if scenario.filter else 1
    return System(
        scenario=scenario,
        T=T,
        N=N,
        T_ns=T_ns,
        motor=motor,
        disturbance=dist,
        model=model,
        path=path,
        h=h,
    )


def measurement_cov(system: System) -> np.ndarray:
    """V = Cov(v) for the filter: the configured encoder noise (a floor keeps it invertible)."""
    std = max(system.cfg["noise"]["std"], 1e-4)
    return std**2 * np.eye(2)
