"""Faults: ``kill:PROC@T`` / ``restart:PROC@T`` specs and what they did to a run.

Shared by ``wsn-ugv demo --fault SPEC`` (the wall clock: SIGKILL and a new process) and the
virtual-time runner (:class:`wsn_ugv.app.sim.VirtualRunner`, ``faults=``), so both spell,
check and measure faults the same way. See docs/design.md, "Failure semantics".

A SPEC is a comma-separated list of ``kill:PROC@T`` and ``restart:PROC@T``, PROC one of
``sensor``, ``base``, ``netem``, T seconds from the start of the run (the sensor node's slot 0),
e.g. ``kill:base@8,restart:base@9``. ``kill`` is SIGKILL (no clean-up, no summary); ``restart``
starts the process again (the base station with ``--resume``: from its checkpoint). Each
process starts alive, so its faults must alternate kill, restart, kill, ...

:func:`fault_effects` reads a run's per-slot timeline (every boot of the sensor node) and the
base station's measurement arrivals, and says per fault: when the robot came to rest after
the commands stopped, how many safe stops the outage cost, and how long after a restart fresh
commands and measurements flowed again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.errors import UsageError

PROCS = ("sensor", "base", "netem")
KINDS = ("kill", "restart")
#: "At rest": both true wheel speeds below this, rad/s (the watchdog's stop criterion).
REST_SPEED = 0.05


class FaultSpecError(UsageError):
    """A --fault SPEC that cannot be run; the message says which item and why."""


@dataclass(frozen=True)
class Fault:
    """One fault: ``what`` (kill | restart) happens to ``proc`` at ``t`` s from the start."""

    what: str
    proc: str
    t: float

    def __str__(self) -> str:
        return f"{self.what}:{self.proc}@{self.t:g}"


def parse_faults(spec: str) -> list[Fault]:
    """The faults of a SPEC, in time order (stable for equal times); FaultSpecError if bad."""
    if not isinstance(spec, str) or not spec.strip():
        raise FaultSpecError("empty fault spec (expected e.g. kill:base@8,restart:base@9)")
    out: list[Fault] = []
    for item in spec.split(","):
        item = item.strip()
        head, at, tail = item.partition("@")
        what, colon, proc = head.partition(":")
        if not (at and colon):
            raise FaultSpecError(f"{item!r}: expected kill:PROC@T or restart:PROC@T")
        if what not in KINDS:
            raise FaultSpecError(f"{item!r}: {what!r} is not one of {', '.join(KINDS)}")
        if proc not in PROCS:
            raise FaultSpecError(f"{item!r}: {proc!r} is not one of {', '.join(PROCS)}")
        try:
            t = float(tail)
        except ValueError:
            raise FaultSpecError(f"{item!r}: T = {tail!r} is not a number of seconds") from None
        if not math.isfinite(t) or t < 0:
            raise FaultSpecError(f"{item!r}: T must be a finite number of seconds >= 0")
        out.append(Fault(what, proc, t))
    out.sort(key=lambda f: f.t)
    alive = dict.fromkeys(PROCS, True)
    for f in out:
        if f.what == "kill" and not alive[f.proc]:
            raise FaultSpecError(f"{f}: {f.proc} is already dead then (restart it first)")
        if f.what == "restart" and alive[f.proc]:
            raise FaultSpecError(f"{f}: {f.proc} is running then (kill it first)")
        alive[f.proc] = f.what == "restart"
    return out


@dataclass
class Timeline:
    """What :func:`fault_effects` reads, times in s from the start (the first slot 0).

    One row per actuation slot of every boot of the sensor node, in time order: ``t`` the
    slot's instant, ``boot`` the boot it belongs to (0, 1, ...), ``kp`` the packet in force
    (-1: none yet), ``w`` the true wheel speeds (S x 2) at the slot, ``safe`` whether the
    watchdog held the actuator; ``meas_t`` the arrival times of the measurements the base
    station processed (any of its runs); ``T`` the slot period.
    """

    t: np.ndarray
    boot: np.ndarray
    kp: np.ndarray
    w: np.ndarray
    safe: np.ndarray
    meas_t: np.ndarray
    T: float

    def fresh_times(self) -> np.ndarray:
        """When a fresh packet started playing (a switch of the packet in force)."""
        if len(self.t) == 0:
            return np.zeros(0)
        key_change = np.ones(len(self.t), dtype=bool)
        key_change[1:] = (self.kp[1:] != self.kp[:-1]) | (self.boot[1:] != self.boot[:-1])
        return self.t[key_change & (self.kp >= 0)]


def _first(a: np.ndarray, after: float, before: float = math.inf) -> float | None:
    sel = a[(a > after) & (a < before)]
    return float(sel[0]) if len(sel) else None


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None else round(float(x), nd)


def fault_effects(faults: list[Fault], tl: Timeline) -> list[dict[str, Any]]:
    """Per fault, its effects on the run (see the module docstring); times in s.

    * a kill of ``base`` or ``netem`` (the commands stop): ``last_command_before_s`` (how long
      before the kill the last fresh command started playing), ``at_rest_after_s`` (from the
      kill until both wheels were below 0.05 rad/s under the watchdog, 0 if it was at rest
      already; None if commands came back first), ``at_rest_after_last_command_s`` (the
      same from the last command: the watchdog's bound is h N T + 0.5 s), ``safe_stops`` and
      ``safe_stop_s`` from the last command until fresh commands flow again;
    * a restart: ``commands_resume_after_s`` (until a fresh command plays at the actuator; for
      the sensor node, the first command of its new boot), ``measurements_resume_after_s``
      (until the base station processes a measurement again);
    * a kill of ``sensor``: ``robot_lost`` (the emulated robot is gone with its process).
    """
    fresh = tl.fresh_times()
    starts = np.zeros(len(tl.t), dtype=bool)
    if len(tl.t):
        starts[0] = bool(tl.safe[0])
        starts[1:] = tl.safe[1:] & ~tl.safe[:-1]
    out: list[dict[str, Any]] = []
    for f in faults:
        eff: dict[str, Any] = {"what": f.what, "proc": f.proc, "at": f.t}
        nxt = _first(fresh, f.t)
        if f.what == "kill" and f.proc in ("base", "netem"):
            before = fresh[fresh <= f.t]
            last = float(before[-1]) if len(before) else None
            end = nxt if nxt is not None else math.inf
            # From the last command on (the robot may already be stopped when the outage
            # starts, e.g. by an earlier one) until fresh commands flow again.
            since = -math.inf if last is None else last
            win = (tl.t > since) & (tl.t < end)
            rest = win & tl.safe & np.all(np.abs(tl.w) < REST_SPEED, axis=1)
            t_rest = float(tl.t[rest][0]) if rest.any() else None
            eff.update(
                last_command_before_s=_r(None if last is None else f.t - last),
                at_rest_after_s=_r(None if t_rest is None else max(0.0, t_rest - f.t)),
                at_rest_after_last_command_s=_r(
                    None if t_rest is None or last is None else t_rest - last
                ),
                safe_stops=int(np.count_nonzero(starts & win)),
                safe_stop_s=_r(np.count_nonzero(tl.safe & win) * tl.T),
                commands_resume_at=_r(nxt),
            )
        elif f.what == "kill":  # sensor
            eff["robot_lost"] = True
        else:
            if f.proc == "sensor":
                later = tl.boot[tl.t > f.t]
                boot = int(later[0]) if len(later) else None
                sel = (tl.boot == boot) & (tl.kp >= 0) if boot is not None else np.zeros(0, bool)
                nxt = float(tl.t[sel][0]) if sel.any() else None
            meas = _first(tl.meas_t, f.t)
            eff.update(
                commands_resume_after_s=_r(None if nxt is None else nxt - f.t),
                measurements_resume_after_s=_r(None if meas is None else meas - f.t),
            )
        out.append(eff)
    return out
