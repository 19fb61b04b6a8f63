"""The base station's checkpoint: its whole state as bytes and back (docs/design.md
"Failure semantics").

Format version 2 (msgpack, a map of the fields in :data:`FIELDS`): the filter state,
odometry, path progress, controller, trigger, the packets and switches the reconstruction
may still need, the sensor epoch served, seq, counters and the per-sample results (odometry,
d-hat) that the summaries use, the replay window of the measurements and the time reference
of :meth:`BaseStation.plausible` (on the sensor's clock, so it means the same after a reboot
of this host or on another one). Arrays are exact ([shape, little-endian float64 bytes]).
Not the per-measurement trace (``steps``, streamed by the shell), nor the station's own
boot epoch (a restored station is a new boot). The shell wraps these bytes in its own file,
with a MAC (``base_station.shell.checkpoint_bytes``).

On load every field is checked for its type and range before any is used: bytes that are
not a checkpoint of a station of this configuration and robot raise ValueError with what is
wrong, never another exception.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, fields
from typing import Protocol

import msgpack
import numpy as np

from base_station.dual_rate import ControllerState
from base_station.inputs import ActuatorLedger, Switches
from base_station.intermediates import Committed, StationStats
from base_station.pure_pursuit import Pose
from common.auth import AUTH_REASONS, AuthDecoder
from common.plugins import Controller, ControllerTrigger, Estimator
from common.system import System
from common.wire import REASONS, Decoder, Measurement, decode, encode

__all__ = ["FIELDS", "KIND", "VERSION", "Checkpointed", "fingerprint", "load", "parse", "snapshot"]


class Checkpointed(Protocol):
    """What a checkpoint is taken of and loaded into: a :class:`base_station.station.
    BaseStation` (its state, and the parts of its build that the checks need)."""

    system: System
    robot: str
    N: int
    history_len: int
    kf: Estimator | None
    controller: Controller
    trigger: ControllerTrigger
    decoder: Decoder | AuthDecoder
    inputs: ActuatorLedger
    sensor_epoch: int | None
    seq: int
    committed: Committed | None
    odometry: dict[int, tuple[float, float, float]]
    d_hat: dict[int, float]
    done_k: int | None
    stats: StationStats
    _history: list[tuple[Measurement, Committed | None]]
    _d_hat_streamed: int
    _t0_ns: int | None
    _t0_lead: tuple[int, int] | None
    _last_y: np.ndarray
    _k_max: int

KIND = "wsn-ugv/base-station"
# 2: the replay window, and the time reference on the sensor's clock (t0_ns), not ours.
VERSION = 2

FIELDS = frozenset({
    "kind", "v", "config", "robot", "sensor_epoch", "seq", "committed", "play_delay",
    "history", "sent", "switches", "u_bar", "odometry", "d_hat", "d_hat_streamed",
    "done_k", "t0_ns", "t0_lead", "window", "last_y", "stats", "rejected", "accepted",
})


def fingerprint(system: System) -> str:
    """A digest of the scenario's whole configuration: a checkpoint only restores into
    a station of the same configuration."""
    text = json.dumps(system.cfg, sort_keys=True) + "|" + system.scenario.name
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def snapshot(station: Checkpointed) -> bytes:
    """The state of ``station`` as checkpoint bytes (the module docstring)."""
    s = station
    led = s.inputs
    pd = led.play_delay
    state = {
        "kind": KIND,
        "v": VERSION,
        "config": fingerprint(s.system),
        "robot": s.robot,
        "sensor_epoch": s.sensor_epoch,
        "seq": s.seq,
        "committed": _commit_state(s.committed),
        # Past NT: the play delays seen, and the measurements a late one would re-run.
        "play_delay": [list(pd.samples), pd.last_kp],
        "history": [[encode(m), _commit_state(b)] for m, b in s._history],
        "sent": [[k, _arr(v)] for k, v in led.sent.items()],
        "switches": [list(led.switches.slots), list(led.switches.kps)],
        "u_bar": _arr(s.trigger.u_bar),
        "odometry": [[k, list(v)] for k, v in s.odometry.items()],
        "d_hat": [[k, v] for k, v in s.d_hat.items()],
        "d_hat_streamed": s._d_hat_streamed,
        "done_k": s.done_k,
        "t0_ns": s._t0_ns,
        "t0_lead": None if s._t0_lead is None else list(s._t0_lead),
        "window": s.decoder.window.state() if isinstance(s.decoder, AuthDecoder) else None,
        "last_y": _arr(s._last_y),
        "stats": asdict(s.stats),
        "rejected": dict(s.decoder.rejected),
        "accepted": s.decoder.accepted,
    }
    return msgpack.packb(state, use_bin_type=True)


def parse(data: bytes) -> dict:
    """The fields of checkpoint bytes, of this kind and version; ValueError otherwise."""
    try:
        st = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:
        raise ValueError(f"not a base-station checkpoint: {exc}") from None
    if not isinstance(st, dict) or st.get("kind") != KIND:
        raise ValueError("not a base-station checkpoint")
    if st.get("v") != VERSION:
        raise ValueError(f"checkpoint version {st.get('v')!r}, expected {VERSION}")
    return st


def load(station: Checkpointed, st: dict) -> None:
    """The fields of :func:`parse` into a fresh ``station`` of the same configuration and
    robot; ValueError (with what is wrong) otherwise."""
    if st.get("config") != fingerprint(station.system):
        raise ValueError(
            "the checkpoint was made with another configuration or scenario "
            f"(fingerprint {st.get('config')}, this one {fingerprint(station.system)})"
        )
    if st.get("robot") != station.robot:
        raise ValueError(
            f"the checkpoint is robot {st.get('robot')!r}'s, not {station.robot!r}'s"
        )
    try:
        _load(station, st)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise ValueError(f"corrupt base-station checkpoint: {exc}") from None


def _load(s: Checkpointed, st: dict) -> None:
    """Every field checked for its type and range before any is used (ValueError)."""
    if set(st) != FIELDS:
        extra, missing = set(st) - FIELDS, FIELDS - set(st)
        raise ValueError(
            f"fields: unknown {sorted(map(str, extra))}, missing {sorted(missing)}"
        )
    k_max = s._k_max
    N = s.N
    led = s.inputs
    s.sensor_epoch = _opt(st["sensor_epoch"], _int, "sensor_epoch", 0, _I63)
    s.seq = _int(st["seq"], "seq", 0, _I63)
    s.committed = _commit_load(s, st["committed"], "committed")
    seen, last_kp = _list(st["play_delay"], "play_delay", 2, 2)
    seen = [_int(v, "play_delay samples", 0, k_max * N)
            for v in _list(seen, "play_delay samples", 0, led.play_delay.window)]
    led.play_delay.restore(seen, _int(last_kp, "play_delay last_kp", -1, k_max))
    hist = []
    for i, item in enumerate(_list(st["history"], "history", 0, max(s.history_len, 0))):
        data, b = _list(item, f"history[{i}]", 2, 2)
        if type(data) is not bytes:
            raise ValueError(f"history[{i}]: not a message")
        m = decode(data, Measurement)
        assert isinstance(m, Measurement)
        hist.append((m, _commit_load(s, b, f"history[{i}] commit")))
    s._history = hist
    sent = {}
    u_max = s.system.cfg["plant"]["u_max"]
    for i, item in enumerate(_list(st["sent"], "sent", 0, None)):
        kp, arr = _list(item, f"sent[{i}]", 2, 2)
        sent[_int(kp, f"sent[{i}] k", 0, k_max)] = _unarr(
            arr, f"sent[{i}]", (None, 2), bound=u_max * (1 + 1e-9)
        )
    led.sent = sent
    slots, kps = _list(st["switches"], "switches", 2, 2)
    slots = [_int(v, "switch slot", 0, k_max * N) for v in _list(slots, "slots", 0, None)]
    kps = [_int(v, "switch kp", 0, k_max) for v in _list(kps, "kps", len(slots), len(slots))]
    if slots != sorted(slots) or len(set(slots)) != len(slots):
        raise ValueError("switches: slots not strictly increasing")
    led.switches = Switches(slots, kps)
    s.trigger.u_bar = _opt(st["u_bar"], _unarr, "u_bar", (2,))
    s.odometry = {}
    for i, item in enumerate(_list(st["odometry"], "odometry", 0, None)):
        k, pose = _list(item, f"odometry[{i}]", 2, 2)
        s.odometry[_int(k, f"odometry[{i}] k", 0, k_max)] = tuple(
            _float(v, f"odometry[{i}]") for v in _list(pose, f"odometry[{i}] pose", 3, 3)
        )
    s.d_hat = {}
    for i, item in enumerate(_list(st["d_hat"], "d_hat", 0, None)):
        sl, v = _list(item, f"d_hat[{i}]", 2, 2)
        s.d_hat[_int(sl, f"d_hat[{i}] slot", 0, k_max * N)] = _float(v, "d_hat")
    s._d_hat_streamed = _int(st["d_hat_streamed"], "d_hat_streamed", 0, k_max * N)
    s.done_k = _opt(st["done_k"], _int, "done_k", 0, k_max)
    s._t0_ns = _opt(st["t0_ns"], _int, "t0_ns", -_I63, _I63)
    lead = st["t0_lead"]
    if lead is not None:
        c, lk = _list(lead, "t0_lead", 2, 2)
        lead = (_int(c, "t0_lead", -_I63, _I63), _int(lk, "t0_lead k", 0, k_max))
    s._t0_lead = lead
    if isinstance(s.decoder, AuthDecoder):
        if st["window"] is None:
            raise ValueError("no replay window (a checkpoint of a station without a key)")
        s.decoder.window.load(st["window"])
    elif st["window"] is not None:
        raise ValueError("a replay window, but this station has no key")
    s._last_y = _unarr(st["last_y"], "last_y", (2,))
    stats = st["stats"]
    if not isinstance(stats, dict):
        raise ValueError("stats: not a map")
    known = {f.name for f in fields(StationStats)}
    if set(stats) != known:
        raise ValueError(f"stats: fields {sorted(map(str, stats))}, expected {sorted(known)}")
    s.stats = StationStats(**{k: _int(v, f"stats.{k}", 0, _I63) for k, v in stats.items()})
    rejected = st["rejected"]
    if not isinstance(rejected, dict) or not set(rejected) <= REASONS | AUTH_REASONS:
        raise ValueError("rejected: not a map of rejection reasons")
    s.decoder.rejected.update(
        {r: _int(v, f"rejected.{r}", 0, _I63) for r, v in rejected.items()}
    )
    s.decoder.accepted = _int(st["accepted"], "accepted", 0, _I63)


def _commit_state(c: Committed | None) -> dict | None:
    """A commit as plain data for a checkpoint (arrays exact)."""
    if c is None:
        return None
    return {
        "k": c.k,
        "pose": [c.pose.x, c.pose.y, c.pose.theta],
        "progress": c.progress,
        "g1": _arr(c.ctrl.g1),
        "g2": _arr(c.ctrl.g2),
        "x": _arr(c.x),
        "done": c.done,
    }


def _commit_load(s: Checkpointed, c: object, what: str) -> Committed | None:
    if c is None:
        return None
    if not isinstance(c, dict) or set(c) != {"k", "pose", "progress", "g1", "g2", "x", "done"}:
        raise ValueError(f"{what}: not a commit")
    zero = s.controller.initial_state()
    n = None if s.kf is None else s.kf.model.n
    x = c["x"]
    if (x is None) != (n is None):
        raise ValueError(f"{what}: filter state {'missing' if x is None else 'unexpected'}")
    done = c["done"]
    if type(done) is not bool:
        raise ValueError(f"{what}: done is not a bool")
    return Committed(
        k=_int(c["k"], f"{what} k", 0, s._k_max),
        pose=Pose(*(_float(v, f"{what} pose") for v in _list(c["pose"], what, 3, 3))),
        progress=_float(c["progress"], f"{what} progress", 0.0),
        ctrl=ControllerState(
            _unarr(c["g1"], f"{what} g1", zero.g1.shape),
            _unarr(c["g2"], f"{what} g2", zero.g2.shape),
        ),
        x=None if x is None else _unarr(x, f"{what} x", (n,)),
        done=done,
    )


_I63 = 2**63


def _int(v: object, what: str, lo: int, hi: int) -> int:
    """``v`` if it is an int in [lo, hi]; ValueError otherwise."""
    if type(v) is not int or not lo <= v <= hi:
        raise ValueError(f"{what}: {v!r:.40} is not an int in [{lo}, {hi}]")
    return v


def _float(v: object, what: str, lo: float = -math.inf) -> float:
    """``v`` if it is a finite float (or int) >= lo; ValueError otherwise."""
    if type(v) not in (float, int) or not math.isfinite(v) or v < lo:
        raise ValueError(f"{what}: {v!r:.40} is not a finite number >= {lo}")
    return float(v)


def _list(v: object, what: str, lo: int, hi: int | None) -> list:
    if not isinstance(v, list) or len(v) < lo or (hi is not None and len(v) > hi):
        raise ValueError(f"{what}: not a list of {lo}..{hi if hi is not None else ''} items")
    return v


def _opt(v: object, check: Callable, what: str, *args: object) -> object:
    return None if v is None else check(v, what, *args)


def _arr(a: np.ndarray | None) -> list | None:
    """A float64 array as [shape, little-endian bytes] (exact), for msgpack."""
    if a is None:
        return None
    a = np.asarray(a, dtype="<f8")
    return [list(a.shape), a.tobytes()]


def _unarr(
    v: object, what: str = "array", shape: tuple[int | None, ...] | None = None,
    bound: float | None = None,
) -> np.ndarray:
    """The array of :func:`_arr` output; ValueError unless finite, of ``shape`` (None: any
    length on that axis) and, with ``bound``, within +-bound."""
    sh, raw = _list(v, what, 2, 2)
    sh = _list(sh, f"{what} shape", 1, 3)
    if any(type(d) is not int or d < 0 for d in sh) or type(raw) is not bytes:
        raise ValueError(f"{what}: not an array")
    if shape is not None and (
        len(sh) != len(shape)
        or any(w is not None and d != w for d, w in zip(sh, shape, strict=True))
    ):
        raise ValueError(f"{what}: shape {sh}, expected {list(shape)}")
    if len(raw) != 8 * math.prod(sh):
        raise ValueError(f"{what}: {len(raw)} bytes for shape {sh}")
    a = np.frombuffer(raw, dtype="<f8").reshape(sh).astype(np.float64)
    if not np.isfinite(a).all() or (bound is not None and np.abs(a).max(initial=0) > bound):
        raise ValueError(f"{what}: values not finite or out of range")
    return a
