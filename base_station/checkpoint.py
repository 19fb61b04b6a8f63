"""The base station's checkpoint, the file and its contents, in one place (docs/design.md
"Failure semantics").

Format version 3, one version for the whole file::

    msgpack {"kind": KIND, "v": 3, "t_ns": int | None, "state": {field: value, ...}}

followed, with the pre-shared key, by the MAC of :func:`common.auth.seal_file` (a changed
byte, a file written without a key or with another one is refused before anything is
decoded). ``t_ns`` is when it was written (informational; None for an in-memory
:meth:`BaseStation.snapshot`). ``state`` holds exactly the fields of :class:`StationState`,
the one list of what a checkpoint keeps, each encoded as :func:`to_plain` says.

Reading (:func:`read`) takes every version this code has written: 3, and 2 (the shell's
envelope ``wsn-ugv/base-process`` around the station's own ``wsn-ugv/base-station`` bytes,
each with its own ``v = 2``, sealed the same way; or those station bytes alone, as
``BaseStation.snapshot`` returned them), migrated to 3 (:func:`_from_v2`). A newer version is
refused with what to do. On load (:func:`from_plain`) every field is checked for its type and
range before any is used: bytes that are not a checkpoint of a station of this configuration
and robot raise CheckpointError (a ValueError) with what is wrong, never another exception.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import NamedTuple, Protocol

import msgpack
import numpy as np

from base_station.dual_rate import ControllerState
from base_station.inputs import ActuatorLedger, Switches
from base_station.intermediates import Committed, StationStats
from base_station.pure_pursuit import Pose
from common.auth import AUTH_REASONS, AuthDecoder, checkpoint_key, open_file, seal_file
from common.errors import CheckpointError
from common.plugins import Controller, Estimator
from common.system import System
from common.wire import REASONS, Decoder, Measurement, decode, encode

__all__ = [
    "FIELDS", "KIND", "V2_FIELDS", "VERSION", "Checkpoint", "Restorable", "StationState",
    "check_fits", "fingerprint", "from_plain", "read", "to_plain", "write",
]

KIND = "wsn-ugv/base-station"
# 3: one envelope and one version for the file (2 had the shell's envelope, v2, around the
#    station's bytes, v2); 2: the replay window, and t0_ns on the sensor's clock.
VERSION = 3


@dataclass(frozen=True)
class StationState:
    """Everything a base station carries from one boot to the next: what
    :meth:`BaseStation.state` returns and :meth:`BaseStation.load_state` takes, and the
    ``state`` of a checkpoint file, field for field (this class is the list).

    Not in it: the per-measurement trace (``steps``, streamed by the shell) and the station's
    own boot epoch (a restored station is a new boot); what is built from the configuration
    (the System, planner, filter and controller models).

    Attributes
    ----------
    config : str
        :func:`fingerprint` of the configuration the state belongs to.
    robot : str
        The robot served.
    sensor_epoch : int or None
        The sensor boot epoch served (None: no measurement yet).
    seq : int
        The sequence number of the next control packet.
    committed : Committed or None
        The last commit: odometry pose (31)-(34), path progress, controller state (36)-(39)
        and filter state x(k|k) (17).
    play_delay : tuple of (tuple of int, int)
        The sample-to-play delays seen in the switch logs and the newest packet counted.
    history : tuple of (Measurement, Committed or None)
        The last processed measurements, each with the commit it started from (to fold in
        a late one).
    sent : dict of int to numpy.ndarray
        The packets sent that a reconstruction may still need: sample k -> hN x 2 actions.
    switches : Switches
        The actuator's switches the reports named.
    u_bar : numpy.ndarray or None
        The controller trigger's u-bar (14): the first action of the last packet sent.
    odometry : dict of int to (float, float, float)
        The final odometry pose of each sample kept.
    d_hat : dict of int to float
        d-hat (21) at each fast slot kept.
    d_hat_streamed : int
        Slots below this went to the sinks as final.
    done_k : int or None
        The sample at which the path end was reached.
    t0_ns : int or None
        The time reference of :meth:`BaseStation.plausible`, on the sensor's clock.
    t0_lead : (int, int) or None
        ``(t_ns - k NT, k)`` of the last measurement refused for t0.
    window : dict or None
        The replay window of the measurements (:meth:`common.auth.ReplayWindow.state`);
        None for a station without a key.
    last_y : numpy.ndarray
        The last measurement y (the scenarios without the filter).
    stats : StationStats
        The station's counters.
    rejected : dict of str to int
        The decoder's refusals by reason.
    accepted : int
        The measurements the decoder accepted.
    """

    config: str
    robot: str
    sensor_epoch: int | None
    seq: int
    committed: Committed | None
    play_delay: tuple[tuple[int, ...], int]
    history: tuple[tuple[Measurement, Committed | None], ...]
    sent: dict[int, np.ndarray]
    switches: Switches
    u_bar: np.ndarray | None
    odometry: dict[int, tuple[float, float, float]]
    d_hat: dict[int, float]
    d_hat_streamed: int
    done_k: int | None
    t0_ns: int | None
    t0_lead: tuple[int, int] | None
    window: dict[str, int | None] | None
    last_y: np.ndarray
    stats: StationStats
    rejected: dict[str, int]
    accepted: int


#: The fields of a checkpoint's ``state``, in the order written.
FIELDS: tuple[str, ...] = tuple(f.name for f in fields(StationState))

_ENVELOPE = frozenset({"kind", "v", "t_ns", "state"})


class Restorable(Protocol):
    """What :func:`from_plain` checks a state against: the public build of a
    :class:`base_station.station.BaseStation` (configuration, robot, limits)."""

    system: System
    robot: str
    N: int
    history_len: int
    kf: Estimator | None
    controller: Controller
    decoder: Decoder | AuthDecoder
    inputs: ActuatorLedger

    @property
    def k_max(self) -> int:
        """The largest sample index a checkpoint of this station may hold."""
        ...


class Checkpoint(NamedTuple):
    """A checkpoint file read (:func:`read`): its ``state`` as plain data in the current
    version's layout (not yet checked: :func:`from_plain`), when it was written (``t_ns``) and
    the ``version`` it was written in."""

    state: dict
    t_ns: int | None
    version: int


def fingerprint(system: System) -> str:
    """A digest of the scenario's whole configuration: a checkpoint only restores into a
    station of the same configuration.

    Parameters
    ----------
    system : System
        The built scenario.

    Returns
    -------
    str
        16 hex digits of SHA-256 over the configuration and the scenario's name.
    """
    text = json.dumps(system.cfg, sort_keys=True) + "|" + system.scenario.name
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- the file --------------------------------------------------------------------------------


def write(state: StationState, t_ns: int | None = None, key: bytes | None = None) -> bytes:
    """The checkpoint file of ``state`` (the module docstring).

    Parameters
    ----------
    state : StationState
        What :meth:`BaseStation.state` returned.
    t_ns : int or None
        When, on the writer's clock (informational).
    key : bytes or None
        The pre-shared key: the file is sealed with the checkpoint key derived from it
        (:func:`common.auth.seal_file`). None: unsealed (``--insecure``, in memory).

    Returns
    -------
    bytes
        The file's contents.
    """
    data = msgpack.packb(
        {"kind": KIND, "v": VERSION, "t_ns": t_ns, "state": to_plain(state)}, use_bin_type=True
    )
    return data if key is None else seal_file(checkpoint_key(key), data)


def read(raw: bytes, key: bytes | None = None) -> Checkpoint:
    """The contents of a checkpoint file of any version this code reads, migrated to
    :data:`VERSION`; ValueError (one line, what is wrong and, for a version, what to do).

    Parameters
    ----------
    raw : bytes
        The file's contents.
    key : bytes or None
        The pre-shared key: the MAC is checked first (:func:`common.auth.open_file`), before
        anything is decoded. None: the file must be unsealed.

    Returns
    -------
    Checkpoint
        The state as plain data (for :func:`from_plain`), the writer's time and the version.
    """
    if key is not None:
        raw = open_file(checkpoint_key(key), raw)
    ck = _unpack(raw, "not a base-station checkpoint")
    kind, v = ck.get("kind"), ck.get("v")
    if kind not in (KIND, _V2_FILE_KIND):
        raise CheckpointError("not a base-station checkpoint")
    if type(v) is int and v > VERSION:
        raise CheckpointError(
            f"checkpoint version {v} is newer than this wsn-ugv reads (2 to {VERSION}): resume "
            "it with the version that wrote it, or start afresh without --resume"
        )
    if v == 2:
        return _from_v2(ck)
    if v != VERSION or kind != KIND:
        raise CheckpointError(
            f"checkpoint version {v!r:.20} is not one this wsn-ugv reads (2 to {VERSION}): "
            "start afresh without --resume"
        )
    if set(ck) != _ENVELOPE or (ck["t_ns"] is not None and type(ck["t_ns"]) is not int):
        raise CheckpointError("not a base-station checkpoint (fields)")
    if not isinstance(ck["state"], dict):
        raise CheckpointError("not a base-station checkpoint (no station state)")
    return Checkpoint(ck["state"], ck["t_ns"], VERSION)


def _unpack(data: bytes, what: str) -> dict:
    try:
        ck = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:
        raise CheckpointError(f"{what}: {exc}") from None
    if not isinstance(ck, dict):
        raise CheckpointError(what)
    return ck


# -- version 2 -------------------------------------------------------------------------------

# Version 2, as its code wrote it (fixed: tests/data/base_checkpoint_v2.*): the shell's file
# {kind: _V2_FILE_KIND, v: 2, t_ns, station: bytes} around the station's bytes
# {kind: KIND, v: 2, and the fields below}.
_V2_FILE_KIND = "wsn-ugv/base-process"
_V2_FILE = frozenset({"kind", "v", "t_ns", "station"})
#: The fields of a version-2 station state, in the order its code wrote them.
V2_FIELDS: tuple[str, ...] = (
    "config", "robot", "sensor_epoch", "seq", "committed", "play_delay", "history", "sent",
    "switches", "u_bar", "odometry", "d_hat", "d_hat_streamed", "done_k", "t0_ns", "t0_lead",
    "window", "last_y", "stats", "rejected", "accepted",
)


def _from_v2(ck: dict) -> Checkpoint:
    """A version-2 file (or the station's bytes alone) in version 3: the two envelopes made
    one; each field is encoded in 3 as it was in 2."""
    t_ns = None
    if ck["kind"] == _V2_FILE_KIND:
        if set(ck) != _V2_FILE or type(ck["t_ns"]) is not int:
            raise CheckpointError("not a base-process checkpoint (fields)")
        if type(ck["station"]) is not bytes:
            raise CheckpointError("not a base-process checkpoint (no station state)")
        t_ns = ck["t_ns"]
        ck = _unpack(ck["station"], "not a base-station checkpoint")
        if ck.get("kind") != KIND or ck.get("v") != 2:
            raise CheckpointError(f"checkpoint version {ck.get('v')!r:.20} inside a version 2 file")
    body = {k: v for k, v in ck.items() if k not in ("kind", "v")}
    if set(body) != set(V2_FIELDS):
        raise CheckpointError(_fields_error(body, V2_FIELDS))
    return Checkpoint({name: body[name] for name in V2_FIELDS}, t_ns, 2)


def _fields_error(got: dict, want: tuple[str, ...]) -> str:
    extra, missing = set(got) - set(want), set(want) - set(got)
    return f"fields: unknown {sorted(map(str, extra))}, missing {sorted(missing)}"


# -- the state as plain data and back ----------------------------------------------------------


def to_plain(s: StationState) -> dict:
    """``s`` as msgpack-ready data: the ``state`` of a checkpoint file.

    Parameters
    ----------
    s : StationState
        A station's state.

    Returns
    -------
    dict
        One entry per field of :data:`FIELDS`, in that order.
    """
    return {
        "config": s.config,
        "robot": s.robot,
        "sensor_epoch": s.sensor_epoch,
        "seq": s.seq,
        "committed": _commit_state(s.committed),
        "play_delay": [list(s.play_delay[0]), s.play_delay[1]],
        "history": [[encode(m), _commit_state(b)] for m, b in s.history],
        "sent": [[k, _arr(v)] for k, v in s.sent.items()],
        "switches": [list(s.switches.slots), list(s.switches.kps)],
        "u_bar": _arr(s.u_bar),
        "odometry": [[k, list(v)] for k, v in s.odometry.items()],
        "d_hat": [[k, v] for k, v in s.d_hat.items()],
        "d_hat_streamed": s.d_hat_streamed,
        "done_k": s.done_k,
        "t0_ns": s.t0_ns,
        "t0_lead": None if s.t0_lead is None else list(s.t0_lead),
        "window": s.window,
        "last_y": _arr(s.last_y),
        "stats": asdict(s.stats),
        "rejected": dict(s.rejected),
        "accepted": s.accepted,
    }


def from_plain(st: dict, station: Restorable) -> StationState:
    """The state of :func:`read` checked against ``station`` (a fresh one of the same
    configuration and robot), every field for its type and range before any is used.

    Parameters
    ----------
    st : dict
        :attr:`Checkpoint.state`.
    station : Restorable
        The station it is to go into (its configuration, robot and limits).

    Returns
    -------
    StationState
        For :meth:`BaseStation.load_state`.

    Raises
    ------
    ValueError
        With what is wrong: another configuration or robot, a field missing, unknown, of
        the wrong type or out of range.
    """
    check_fits(st.get("config"), st.get("robot"), station)
    try:
        return _from_plain(st, station)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise CheckpointError(f"corrupt base-station checkpoint: {exc}") from None


def check_fits(config: object, robot: object, station: Restorable) -> None:
    """ValueError unless a state of ``config`` (a :func:`fingerprint`) and ``robot`` can go
    into ``station``."""
    if config != fingerprint(station.system):
        raise CheckpointError(
            "the checkpoint was made with another configuration or scenario "
            f"(fingerprint {config}, this one {fingerprint(station.system)})"
        )
    if robot != station.robot:
        raise CheckpointError(f"the checkpoint is robot {robot!r}'s, not {station.robot!r}'s")


def _from_plain(st: dict, s: Restorable) -> StationState:
    if set(st) != set(FIELDS):
        raise CheckpointError(_fields_error(st, FIELDS))
    k_max = s.k_max
    N = s.N
    seen, last_kp = _list(st["play_delay"], "play_delay", 2, 2)
    seen = tuple(_int(v, "play_delay samples", 0, k_max * N)
                 for v in _list(seen, "play_delay samples", 0, s.inputs.play_delay.window))
    play_delay = (seen, _int(last_kp, "play_delay last_kp", -1, k_max))
    hist = []
    for i, item in enumerate(_list(st["history"], "history", 0, max(s.history_len, 0))):
        data, b = _list(item, f"history[{i}]", 2, 2)
        if type(data) is not bytes:
            raise CheckpointError(f"history[{i}]: not a message")
        m = decode(data, Measurement)
        assert isinstance(m, Measurement)
        hist.append((m, _commit_load(s, b, f"history[{i}] commit")))
    sent = {}
    u_max = s.system.cfg["plant"]["u_max"]
    for i, item in enumerate(_list(st["sent"], "sent", 0, None)):
        kp, arr = _list(item, f"sent[{i}]", 2, 2)
        sent[_int(kp, f"sent[{i}] k", 0, k_max)] = _unarr(
            arr, f"sent[{i}]", (None, 2), bound=u_max * (1 + 1e-9)
        )
    slots, kps = _list(st["switches"], "switches", 2, 2)
    slots = [_int(v, "switch slot", 0, k_max * N) for v in _list(slots, "slots", 0, None)]
    kps = [_int(v, "switch kp", 0, k_max) for v in _list(kps, "kps", len(slots), len(slots))]
    if slots != sorted(slots) or len(set(slots)) != len(slots):
        raise CheckpointError("switches: slots not strictly increasing")
    odometry = {}
    for i, item in enumerate(_list(st["odometry"], "odometry", 0, None)):
        k, pose = _list(item, f"odometry[{i}]", 2, 2)
        odometry[_int(k, f"odometry[{i}] k", 0, k_max)] = tuple(
            _float(v, f"odometry[{i}]") for v in _list(pose, f"odometry[{i}] pose", 3, 3)
        )
    d_hat = {}
    for i, item in enumerate(_list(st["d_hat"], "d_hat", 0, None)):
        sl, v = _list(item, f"d_hat[{i}]", 2, 2)
        d_hat[_int(sl, f"d_hat[{i}] slot", 0, k_max * N)] = _float(v, "d_hat")
    lead = st["t0_lead"]
    if lead is not None:
        c, lk = _list(lead, "t0_lead", 2, 2)
        lead = (_int(c, "t0_lead", -_I63, _I63), _int(lk, "t0_lead k", 0, k_max))
    window = st["window"]
    if isinstance(s.decoder, AuthDecoder):
        if window is None:
            raise CheckpointError("no replay window (a checkpoint of a station without a key)")
        type(s.decoder.window)(s.decoder.window.size).load(window)  # checked, not loaded
        window = dict(window)
    elif window is not None:
        raise CheckpointError("a replay window, but this station has no key")
    stats = st["stats"]
    if not isinstance(stats, dict):
        raise CheckpointError("stats: not a map")
    known = {f.name for f in fields(StationStats)}
    if set(stats) != known:
        raise CheckpointError(f"stats: fields {sorted(map(str, stats))}, expected {sorted(known)}")
    rejected = st["rejected"]
    if not isinstance(rejected, dict) or not set(rejected) <= REASONS | AUTH_REASONS:
        raise CheckpointError("rejected: not a map of rejection reasons")
    return StationState(
        config=st["config"],
        robot=st["robot"],
        sensor_epoch=_opt(st["sensor_epoch"], _int, "sensor_epoch", 0, _I63),
        seq=_int(st["seq"], "seq", 0, _I63),
        committed=_commit_load(s, st["committed"], "committed"),
        play_delay=play_delay,
        history=tuple(hist),
        sent=sent,
        switches=Switches(slots, kps),
        u_bar=_opt(st["u_bar"], _unarr, "u_bar", (2,)),
        odometry=odometry,
        d_hat=d_hat,
        d_hat_streamed=_int(st["d_hat_streamed"], "d_hat_streamed", 0, k_max * N),
        done_k=_opt(st["done_k"], _int, "done_k", 0, k_max),
        t0_ns=_opt(st["t0_ns"], _int, "t0_ns", -_I63, _I63),
        t0_lead=lead,
        window=window,
        last_y=_unarr(st["last_y"], "last_y", (2,)),
        stats=StationStats(**{k: _int(v, f"stats.{k}", 0, _I63) for k, v in stats.items()}),
        rejected={r: _int(v, f"rejected.{r}", 0, _I63) for r, v in rejected.items()},
        accepted=_int(st["accepted"], "accepted", 0, _I63),
    )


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


def _commit_load(s: Restorable, c: object, what: str) -> Committed | None:
    if c is None:
        return None
    if not isinstance(c, dict) or set(c) != {"k", "pose", "progress", "g1", "g2", "x", "done"}:
        raise CheckpointError(f"{what}: not a commit")
    zero = s.controller.initial_state()
    n = None if s.kf is None else s.kf.model.n
    x = c["x"]
    if (x is None) != (n is None):
        raise CheckpointError(f"{what}: filter state {'missing' if x is None else 'unexpected'}")
    done = c["done"]
    if type(done) is not bool:
        raise CheckpointError(f"{what}: done is not a bool")
    return Committed(
        k=_int(c["k"], f"{what} k", 0, s.k_max),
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
        raise CheckpointError(f"{what}: {v!r:.40} is not an int in [{lo}, {hi}]")
    return v


def _float(v: object, what: str, lo: float = -math.inf) -> float:
    """``v`` if it is a finite float (or int) >= lo; ValueError otherwise."""
    if type(v) not in (float, int) or not math.isfinite(v) or v < lo:
        raise CheckpointError(f"{what}: {v!r:.40} is not a finite number >= {lo}")
    return float(v)


def _list(v: object, what: str, lo: int, hi: int | None) -> list:
    if not isinstance(v, list) or len(v) < lo or (hi is not None and len(v) > hi):
        raise CheckpointError(f"{what}: not a list of {lo}..{hi if hi is not None else ''} items")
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
        raise CheckpointError(f"{what}: not an array")
    if shape is not None and (
        len(sh) != len(shape)
        or any(w is not None and d != w for d, w in zip(sh, shape, strict=True))
    ):
        raise CheckpointError(f"{what}: shape {sh}, expected {list(shape)}")
    if len(raw) != 8 * math.prod(sh):
        raise CheckpointError(f"{what}: {len(raw)} bytes for shape {sh}")
    a = np.frombuffer(raw, dtype="<f8").reshape(sh).astype(np.float64)
    if not np.isfinite(a).all() or (bound is not None and np.abs(a).max(initial=0) > bound):
        raise CheckpointError(f"{what}: values not finite or out of range")
    return a
