"""A fake third-party distribution of plug-ins, made on disk for a test: some broken on
purpose (the registry must name them, never show a traceback), one working."""

from __future__ import annotations

from pathlib import Path

ENTRY_POINTS = """\
[wsn_ugv.sensor_triggers]
missing = fakeplug_missing_module:Trigger
noparams = fakeplug_mod:NoParams
nodecide = fakeplug_mod:NoDecide
raises = fakeplug_mod:Raises
crashes = fakeplug_crash:Trigger
noattr = fakeplug_mod:Nope

[wsn_ugv.controller_triggers]
always = fakeplug_mod:Always
never = fakeplug_mod:Never

[wsn_ugv.controllers]
proportional = fakeplug_mod:Proportional
"""

MODULE = '''
import numpy as np


class NoParams:
    @classmethod
    def from_config(cls, system, params):
        return cls()

    def decide(self, k, y, force=False):
        return True


class NoDecide:
    PARAMS = {}

    @classmethod
    def from_config(cls, system, params):
        return cls()


class Raises:
    PARAMS = {}

    @classmethod
    def from_config(cls, system, params):
        raise RuntimeError("boom")


class Always:
    """A controller trigger that sends every packet."""

    PARAMS = {}

    def __init__(self):
        self.u_bar = None

    @classmethod
    def from_config(cls, system, params):
        return cls()

    def decide(self, u_first, actuator_age):
        self.u_bar = np.asarray(u_first, dtype=float).copy()
        return True


class Proportional:
    """u = Kp e on each wheel, held over the N fast slots; no state, no anti-windup."""

    PARAMS = {"Kp": 5.0}

    def __init__(self, Kp, N):
        self.Kp, self.N = Kp, N

    @classmethod
    def from_config(cls, system, params):
        return cls(params["Kp"], system.N)

    def initial_state(self):
        from base_station.dual_rate import ControllerState

        return ControllerState(np.zeros((1, 2)), np.zeros((1, 2)))

    def step(self, state, e):
        return np.tile(self.Kp * np.asarray(e, dtype=float), (self.N, 1)), state.copy()

    def track(self, state, miss):
        return state


class Never(Always):
    """A controller trigger that never sends a packet."""

    def decide(self, u_first, actuator_age):
        return False
'''


def make(root: Path) -> Path:
    """Write the distribution ``fakeplug`` 0.1 into ``root`` (to go on sys.path)."""
    info = root / "fakeplug-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    (root / "fakeplug_mod.py").write_text(MODULE)
    (root / "fakeplug_crash.py").write_text('raise RuntimeError("no GPU here")\n')
    return root
