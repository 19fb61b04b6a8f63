"""The base station as a sans-IO protocol object (Fig. 1, right; section 2.2 (i)-(vii)).

``receive_datagram(data, now_ns)`` takes a measurement datagram and returns the control
datagrams to send (zero or one); it never reads a clock or a socket.

On a measurement y_k with report (which packet the actuator played since when):

1. the multiplicity m = k - k_ls (16), N-bar = m N;
2. the inputs the actuator applied over the gap, rebuilt from the report and the packets sent;
3. TVDRKF prediction (20) over the gap with those inputs, then correction (17) with K(N-bar);
4. the odometry (31)-(34), Pure Pursuit (29)-(35) and the controller are replayed over
   the gap from the last committed sample with the better estimates, and committed at k;
5. the plan: for the h sensing periods k..k+h-1, Pure Pursuit on the predicted
   odometry, the dual-rate controller (Fig. 5), disturbance compensation with the
   predicted d-hat at every T slot, and TVDRKF prediction with the planned inputs;
6. the controller trigger (15) decides whether the packet of hN actions is sent.

Without the filter (a, b, c, c_net) y is used directly and packets hold one period.
docs/design.md: "Failure semantics" (watchdog, reboots, checkpoints); "Degradation past
NT" (plan start at the arrival, tracking of what was played, late measurements re-run).
"""

from __future__ import annotations

import bisect
import hashlib
import json
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import TypeAlias

import msgpack
import numpy as np

from base_station.dual_rate import ControllerState
from base_station.play_delay import PlayDelay
from base_station.pure_pursuit import Pose, PurePursuit, odometry_step
from base_station.results import (
    Aim,
    Answer,
    AppliedInputs,
    Correction,
    FirstPeriod,
    Period,
    StepInfo,
)
from common import plugins
from common.auth import AUTH_REASONS, AuthDecoder, ChannelAuth
from common.config import run_t_max
from common.events import (
    ControlSent,
    DHatFinal,
    EventQueue,
    InputsRebuilt,
    MissionRestarted,
    OdometryRecorded,
    Refused,
    StationStep,
)
from common.plugins import Controller, ControllerTrigger, Estimator, SilentAwareEstimator
from common.records import RecordLog, RefusalLog
from common.schedule import LOG_LEN, SafetyRule, applied_action, safe_action
from common.system import System
from common.wire import REASONS, ControlPacket, Decoder, Measurement, decode, encode

_log = logging.getLogger("wsn_ugv.base_station")


@dataclass
class Committed:
    """What is final at sample k: the odometry pose, Pure Pursuit progress, controller state."""

    k: int
    pose: Pose
    progress: float
    ctrl: ControllerState
    x: np.ndarray | None  # filter state x(k|k) (fast slot kN)
    done: bool


#: The events a :class:`BaseStation` emits (:meth:`BaseStation.next_event`).
StationEvent: TypeAlias = (
    StationStep | ControlSent | OdometryRecorded | DHatFinal | InputsRebuilt | MissionRestarted
    | Refused
)


@dataclass
class StationStats:
    """Counters of the station: measurements received, stale, implausible, packets sent, and
    the gaps where the applied inputs could not be rebuilt."""

    received: int = 0
    stale: int = 0
    implausible: int = 0  # sample index too far ahead to be real (see plausible)
    sent: int = 0
    input_gaps: int = 0
    watchdog_gaps: int = 0  # measurements whose gap had slots under the actuator's watchdog
    old_epoch: int = 0  # measurements of an earlier sensor boot epoch, ignored
    resyncs: int = 0  # new sensor boot epochs: the mission restarted from a fresh state
    out_of_order: int = 0  # older than the newest processed, folded in by a re-run
    superseded: int = 0  # queued behind a newer one in one batch (a backlog): not answered


@dataclass
class _Switches:
    """Known actuator switches: first slot -> packet kp, from the reports."""

    slots: list[int] = field(default_factory=list)
    kps: list[int] = field(default_factory=list)

    def add(self, kp: int, first: int) -> None:
        i = bisect.bisect_left(self.slots, first)
        if i < len(self.slots) and self.slots[i] == first:
            self.kps[i] = kp
        else:
            self.slots.insert(i, first)
            self.kps.insert(i, kp)

    def in_force(self, slot: int) -> int | None:
        i = bisect.bisect_right(self.slots, slot) - 1
        return self.kps[i] if i >= 0 else None

    def in_force_since(self, slot: int) -> tuple[int, int] | None:
        """The packet in force at ``slot`` and the slot it started playing at."""
        i = bisect.bisect_right(self.slots, slot) - 1
        return (self.kps[i], self.slots[i]) if i >= 0 else None

    def prune(self, before_slot: int) -> None:
        """Drop switches that can no longer matter (keep the one in force at before_slot)."""
        i = bisect.bisect_right(self.slots, before_slot) - 1
        if i > 0:
            del self.slots[:i]
            del self.kps[:i]


class BaseStation:
    """The controller's side of Fig. 1 as a sans-IO object: TVDRKF (16)-(21), odometry
    (31)-(34), Pure Pursuit (29)-(35), the dual-rate controller (36)-(39) of Fig. 5 and the
    controller trigger (15), for one robot. See the module docstring for the steps.

    ``epoch``: this station's boot epoch, on every control packet. ``key``: the pre-shared
    key (common.auth); with it every control packet is sealed and only authenticated, fresh
    measurements are acted on. None: the plain wire format.

    Events (:mod:`common.events`, :data:`StationEvent`), pulled with :meth:`next_event`
    after each call: every step, packet sent, odometry pose, final d-hat value, rebuild of
    the actuator's inputs, mission restart and refusal (with its reason). With ``keep`` only
    that many steps and sensing periods stay in memory (``steps``, a
    :class:`common.records.RecordLog`, ``odometry``, ``d_hat``, old ``sent`` packets), so a
    long run holds a fixed amount.

    Plug-ins (common/plugins.py): the estimator and the controller trigger are those the
    configuration's ``[estimator]`` and ``[controller_trigger]`` select, unless the caller
    gives ``estimator`` (an :class:`common.plugins.Estimator`) or ``controller_trigger``
    (a factory of :class:`common.plugins.ControllerTrigger`, called once per mission).
    """

    def __init__(
        self,
        system: System,
        robot: str = "ugv1",
        epoch: int = 0,
        key: bytes | None = None,
        keep: int | None = None,
        estimator: Estimator | None = None,
        controller_trigger: Callable[[], ControllerTrigger] | None = None,
    ) -> None:
        sc = system.scenario
        cfg = system.cfg
        self.system = system
        self.robot = robot
        self.epoch = int(epoch)  # this station's own boot epoch, on every control packet
        self.sensor_epoch: int | None = None  # the sensor boot epoch being served
        self.N = system.N
        self.h = system.h
        self.T = system.T
        self.use_filter = sc.filter
        self.u_max = cfg["plant"]["u_max"]
        self.dry_policy = cfg["packet"]["dry_policy"]
        self.r = cfg["robot"]["wheel_radius"]
        self.l = cfg["robot"]["axle_length"]
        pp = cfg["pure_pursuit"]
        self.pursuit = PurePursuit(
            system.path,
            pp["lad"],
            pp["v_ref"],
            self.r,
            self.l,
            pp["goal_tolerance"],
            pp["search_slack"],
            turn_when_behind=pp["turn_when_behind"],
        )
        # The plug-in [controller] selects (the paper's dual-rate PI by default).
        self.controller: Controller = plugins.build("controller", system)
        odo = pp["odometry_step"]
        if odo not in ("T", "NT"):
            raise ValueError(f"pure_pursuit.odometry_step must be 'T' or 'NT' (got {odo!r})")
        self.fast_odometry = odo == "T"
        # The plug-ins the config selects (the paper's TVDRKF and trigger (15) by default),
        # or the caller's.
        self.kf: Estimator | None = None
        if self.use_filter:
            self.kf = plugins.build("estimator", system) if estimator is None else estimator
        # An estimator that reads the silent samples (common.plugins.SilentAwareEstimator)
        # is handed each interval whole; the paper's gets (20) and (17).
        self._reads_silence = isinstance(self.kf, SilentAwareEstimator)
        self._controller_trigger = controller_trigger
        self.safety = SafetyRule.from_config(cfg, system.T, packet_based=sc.filter)
        self.auth = ChannelAuth(key, "base") if key is not None else None
        self.decoder = (
            AuthDecoder(self.auth, Measurement, robot=robot)
            if self.auth is not None
            else Decoder(Measurement, robot=robot)
        )
        self.seq = 0
        self.stats = StationStats()
        self._refusals = RefusalLog(_log)
        self.keep = keep
        self.steps: RecordLog[StationStep] = RecordLog(keep)
        self._events: EventQueue[StationEvent] = EventQueue()
        self._period_ns = system.N * system.T_ns
        self._k_max = math.ceil(run_t_max(cfg) / (system.N * system.T)) + self.h
        # No wheel of this plant turns faster than K (u_max + |d|) plus noise; 4 K u_max
        # leaves room for both and refuses a corrupted speed before it reaches the filter.
        self._w_max = 4.0 * cfg["plant"]["K"] * cfg["plant"]["u_max"]
        pk, cc = cfg["packet"], cfg["controller"]
        self.plan_start = pk["plan_start"]
        self.brake = pk["brake"]
        self.track_band = cc["track_band"]
        self.windup_bound = cc["windup_bound"]
        self.history_len = cfg["filter"]["history"]
        self._fresh_mission()
        # The cached gains K(N-bar) for N-bar up to the horizon are computed now, not
        # on the first long gap, so the receive path has no latency spike.
        if self.kf is not None:
            for m in range(1, self.h + 1):
                self.kf.gain(m * self.N)
            A, Cbar = self.kf.model.A, self.kf.model.Cbar[0]
            rows = [Cbar]
            for _ in range(self.h * self.N - 1):
                rows.append(rows[-1] @ A)
            self._d_rows = np.array(rows)

    def _fresh_mission(self) -> None:
        """The state of one mission (one sensor boot epoch), as at the start."""
        # A fresh trigger per mission: a caller's is rebuilt by its factory.
        made = self._controller_trigger
        self.trigger: ControllerTrigger = (
            plugins.build("controller_trigger", self.system) if made is None else made()
        )
        self.committed: Committed | None = None
        self.sent: dict[int, np.ndarray] = {}
        self.switches = _Switches()
        # Final odometry pose at every sample index (replayed samples included): J1, J2.
        self.odometry: dict[int, tuple[float, float, float]] = {}
        # d-hat at every fast slot, as finally estimated (for the disturbance plot/metric).
        # With keep, the newest keep sensing periods only; the sinks get every one: a slot's
        # value goes to them once it can no longer change (before the committed sample's
        # slot), the rest with flush_records() at the end of a run.
        self.d_hat: dict[int, float] = {}
        self._d_hat_streamed = 0  # slots below this went to the sinks
        self.done_k: int | None = None
        # The sensor clock's time of sample 0, as bounded by the measurements accepted: no
        # sample is taken before t0 + k NT, so min(t_ns - k NT) over them is >= the true t0.
        self._t0_ns: int | None = None
        # (t_ns - k NT, k) of the last measurement refused for t0: a second one on its
        # timeline shows that t0 is too tight (plausible).
        self._t0_lead: tuple[int, int] | None = None
        self._last_y = np.zeros(2)
        # Sample-to-play delays from the switch logs (the plan start past NT).
        self.play_delay = PlayDelay(self.system.cfg["packet"]["arrival_quantile"])
        # The last processed measurements in k order, each with the commit it started
        # from, to fold in one that arrives late (filter.history of them).
        self._history: list[tuple[Measurement, Committed | None]] = []

    # -- events -------------------------------------------------------------------
    def next_event(self) -> StationEvent | None:
        """The oldest event not yet pulled (:mod:`common.events`), or None."""
        return self._events.pop()

    @property
    def events_dropped(self) -> int:
        """Events lost because the queue filled before anyone pulled them."""
        return self._events.dropped

    def _refuse(self, reason: str, now_ns: int, detail: str) -> None:
        self._refusals.refused(reason, now_ns, detail)
        self._events.push(Refused(now_ns, reason, detail))

    def _send(self, pkt: ControlPacket | None, now_ns: int) -> list[bytes]:
        """The datagram of ``pkt`` (sealed with a key), announced as sent."""
        if pkt is None:
            return []
        data = encode(pkt)
        if self.auth is not None:
            data = self.auth.seal(data)
        self._events.push(ControlSent(now_ns, pkt.k, pkt.seq, len(data)))
        return [data]

    def resync(self, sensor_epoch: int) -> None:
        """The sensor node rebooted (a new boot epoch): the robot is a new one at the path
        start, so the mission restarts from a fresh state (filter, odometry, path progress,
        controller, trigger, packets and switches). Counters, traces and seq go on."""
        self._fresh_mission()
        self.sensor_epoch = int(sensor_epoch)
        self.stats.resyncs += 1

    # -- checkpoints ----------------------------------------------------------------
    CHECKPOINT_KIND = "wsn-ugv/base-station"
    # 2: the replay window, and the time reference on the sensor's clock (t0_ns), not ours.
    CHECKPOINT_VERSION = 2

    def config_fingerprint(self) -> str:
        """A digest of the scenario's whole configuration: a checkpoint only restores into
        a station of the same configuration."""
        text = json.dumps(self.system.cfg, sort_keys=True) + "|" + self.system.scenario.name
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def snapshot(self) -> bytes:
        """The whole state as bytes (msgpack): the filter state, odometry, path progress,
        controller, trigger, the packets and switches the reconstruction may still need, the
        sensor epoch served, seq, counters and the per-sample results (odometry, d-hat) that
        the summaries use, the replay window of the measurements and the time reference of
        :meth:`plausible` (on the sensor's clock, so it means the same after a reboot of this
        host or on another one). Not the per-measurement trace (``steps``, streamed by the
        shell), nor this station's own boot epoch (a restored station is a new boot)."""
        c = self.committed
        pd = self.play_delay
        state = {
            "kind": self.CHECKPOINT_KIND,
            "v": self.CHECKPOINT_VERSION,
            "config": self.config_fingerprint(),
            "robot": self.robot,
            "sensor_epoch": self.sensor_epoch,
            "seq": self.seq,
            "committed": _commit_state(c),
            # Past NT: the play delays seen, and the measurements a late one would re-run.
            "play_delay": [list(pd.samples), pd.last_kp],
            "history": [[encode(m), _commit_state(b)] for m, b in self._history],
            "sent": [[k, _arr(v)] for k, v in self.sent.items()],
            "switches": [list(self.switches.slots), list(self.switches.kps)],
            "u_bar": _arr(self.trigger.u_bar),
            "odometry": [[k, list(v)] for k, v in self.odometry.items()],
            "d_hat": [[k, v] for k, v in self.d_hat.items()],
            "d_hat_streamed": self._d_hat_streamed,
            "done_k": self.done_k,
            "t0_ns": self._t0_ns,
            "t0_lead": None if self._t0_lead is None else list(self._t0_lead),
            "window": self.decoder.window.state() if isinstance(self.decoder, AuthDecoder)
            else None,
            "last_y": _arr(self._last_y),
            "stats": asdict(self.stats),
            "rejected": dict(self.decoder.rejected),
            "accepted": self.decoder.accepted,
        }
        return msgpack.packb(state, use_bin_type=True)

    @classmethod
    def restore(
        cls,
        system: System,
        data: bytes,
        robot: str = "ugv1",
        epoch: int = 0,
        key: bytes | None = None,
        keep: int | None = None,
    ) -> BaseStation:
        """A station continuing from :meth:`snapshot` bytes, as a new boot ``epoch``.

        Raises ValueError (with what is wrong) for bytes that are not a checkpoint of a
        station of this configuration and robot.
        """
        try:
            st = msgpack.unpackb(data, raw=False, strict_map_key=True)
        except Exception as exc:
            raise ValueError(f"not a base-station checkpoint: {exc}") from None
        if not isinstance(st, dict) or st.get("kind") != cls.CHECKPOINT_KIND:
            raise ValueError("not a base-station checkpoint")
        if st.get("v") != cls.CHECKPOINT_VERSION:
            raise ValueError(
                f"checkpoint version {st.get('v')!r}, expected {cls.CHECKPOINT_VERSION}"
            )
        station = cls(system, robot, epoch, key, keep)
        if st.get("config") != station.config_fingerprint():
            raise ValueError(
                "the checkpoint was made with another configuration or scenario "
                f"(fingerprint {st.get('config')}, this one {station.config_fingerprint()})"
            )
        if st.get("robot") != robot:
            raise ValueError(f"the checkpoint is robot {st.get('robot')!r}'s, not {robot!r}'s")
        try:
            station._load(st)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise ValueError(f"corrupt base-station checkpoint: {exc}") from None
        return station

    _FIELDS = frozenset({
        "kind", "v", "config", "robot", "sensor_epoch", "seq", "committed", "play_delay",
        "history", "sent", "switches", "u_bar", "odometry", "d_hat", "d_hat_streamed",
        "done_k", "t0_ns", "t0_lead", "window", "last_y", "stats", "rejected", "accepted",
    })

    def _load(self, st: dict) -> None:
        """Every field checked for its type and range before any is used (ValueError)."""
        if set(st) != self._FIELDS:
            extra, missing = set(st) - self._FIELDS, self._FIELDS - set(st)
            raise ValueError(
                f"fields: unknown {sorted(map(str, extra))}, missing {sorted(missing)}"
            )
        k_max = self._k_max
        self.sensor_epoch = _opt(st["sensor_epoch"], _int, "sensor_epoch", 0, _I63)
        self.seq = _int(st["seq"], "seq", 0, _I63)
        self.committed = self._commit_load(st["committed"], "committed")
        seen, last_kp = _list(st["play_delay"], "play_delay", 2, 2)
        seen = [_int(v, "play_delay samples", 0, k_max * self.N)
                for v in _list(seen, "play_delay samples", 0, self.play_delay.window)]
        self.play_delay.restore(seen, _int(last_kp, "play_delay last_kp", -1, k_max))
        hist = []
        for i, item in enumerate(_list(st["history"], "history", 0, max(self.history_len, 0))):
            data, b = _list(item, f"history[{i}]", 2, 2)
            if type(data) is not bytes:
                raise ValueError(f"history[{i}]: not a message")
            m = decode(data, Measurement)
            assert isinstance(m, Measurement)
            hist.append((m, self._commit_load(b, f"history[{i}] commit")))
        self._history = hist
        sent = {}
        for i, item in enumerate(_list(st["sent"], "sent", 0, None)):
            kp, arr = _list(item, f"sent[{i}]", 2, 2)
            sent[_int(kp, f"sent[{i}] k", 0, k_max)] = _unarr(
                arr, f"sent[{i}]", (None, 2), bound=self.u_max * (1 + 1e-9)
            )
        self.sent = sent
        slots, kps = _list(st["switches"], "switches", 2, 2)
        slots = [_int(v, "switch slot", 0, k_max * self.N) for v in _list(slots, "slots", 0, None)]
        kps = [_int(v, "switch kp", 0, k_max) for v in _list(kps, "kps", len(slots), len(slots))]
        if slots != sorted(slots) or len(set(slots)) != len(slots):
            raise ValueError("switches: slots not strictly increasing")
        self.switches = _Switches(slots, kps)
        self.trigger.u_bar = _opt(st["u_bar"], _unarr, "u_bar", (2,))
        self.odometry = {}
        for i, item in enumerate(_list(st["odometry"], "odometry", 0, None)):
            k, pose = _list(item, f"odometry[{i}]", 2, 2)
            self.odometry[_int(k, f"odometry[{i}] k", 0, k_max)] = tuple(
                _float(v, f"odometry[{i}]") for v in _list(pose, f"odometry[{i}] pose", 3, 3)
            )
        self.d_hat = {}
        for i, item in enumerate(_list(st["d_hat"], "d_hat", 0, None)):
            s, v = _list(item, f"d_hat[{i}]", 2, 2)
            self.d_hat[_int(s, f"d_hat[{i}] slot", 0, k_max * self.N)] = _float(v, "d_hat")
        self._d_hat_streamed = _int(st["d_hat_streamed"], "d_hat_streamed", 0, k_max * self.N)
        self.done_k = _opt(st["done_k"], _int, "done_k", 0, k_max)
        self._t0_ns = _opt(st["t0_ns"], _int, "t0_ns", -_I63, _I63)
        lead = st["t0_lead"]
        if lead is not None:
            c, lk = _list(lead, "t0_lead", 2, 2)
            lead = (_int(c, "t0_lead", -_I63, _I63), _int(lk, "t0_lead k", 0, k_max))
        self._t0_lead = lead
        if isinstance(self.decoder, AuthDecoder):
            if st["window"] is None:
                raise ValueError("no replay window (a checkpoint of a station without a key)")
            self.decoder.window.load(st["window"])
        elif st["window"] is not None:
            raise ValueError("a replay window, but this station has no key")
        self._last_y = _unarr(st["last_y"], "last_y", (2,))
        stats = st["stats"]
        if not isinstance(stats, dict):
            raise ValueError("stats: not a map")
        known = {f.name for f in fields(StationStats)}
        if set(stats) != known:
            raise ValueError(f"stats: fields {sorted(map(str, stats))}, expected {sorted(known)}")
        self.stats = StationStats(**{k: _int(v, f"stats.{k}", 0, _I63) for k, v in stats.items()})
        rejected = st["rejected"]
        if not isinstance(rejected, dict) or not set(rejected) <= REASONS | AUTH_REASONS:
            raise ValueError("rejected: not a map of rejection reasons")
        self.decoder.rejected.update(
            {r: _int(v, f"rejected.{r}", 0, _I63) for r, v in rejected.items()}
        )
        self.decoder.accepted = _int(st["accepted"], "accepted", 0, _I63)

    def _commit_load(self, c: object, what: str) -> Committed | None:
        if c is None:
            return None
        if not isinstance(c, dict) or set(c) != {"k", "pose", "progress", "g1", "g2", "x", "done"}:
            raise ValueError(f"{what}: not a commit")
        zero = self.controller.initial_state()
        n = None if self.kf is None else self.kf.model.n
        x = c["x"]
        if (x is None) != (n is None):
            raise ValueError(f"{what}: filter state {'missing' if x is None else 'unexpected'}")
        done = c["done"]
        if type(done) is not bool:
            raise ValueError(f"{what}: done is not a bool")
        return Committed(
            k=_int(c["k"], f"{what} k", 0, self._k_max),
            pose=Pose(*(_float(v, f"{what} pose") for v in _list(c["pose"], what, 3, 3))),
            progress=_float(c["progress"], f"{what} progress", 0.0),
            ctrl=ControllerState(
                _unarr(c["g1"], f"{what} g1", zero.g1.shape),
                _unarr(c["g2"], f"{what} g2", zero.g2.shape),
            ),
            x=None if x is None else _unarr(x, f"{what} x", (n,)),
            done=done,
        )

    # -- the receive path --------------------------------------------------------
    def receive_datagram(self, data: bytes, now_ns: int) -> list[bytes]:
        """A datagram arrived at ``now_ns``: the control datagrams to send (zero or one).
        Undecodable ones are counted and dropped; a measurement goes to
        :meth:`handle_measurement`."""
        msg = self.decoder.decode(data, now_ns)
        if msg is None:
            self._events.push(Refused(now_ns, self.decoder.last_rejected or "malformed"))
            return []
        assert isinstance(msg, Measurement)
        return self._send(self.handle_measurement(msg, now_ns), now_ns)

    def receive_batch(self, datagrams: list[tuple[bytes, int]]) -> list[bytes]:
        """Datagrams that were queued together, as ``(data, arrival_ns)`` (a backlog: this
        process was stalled or busy): every one goes through the decoder (MAC, replay window,
        counted), but only the newest measurement is answered; the older ones are counted as
        ``superseded``. Answering each would send a burst of plans for samples up to the
        stall's length old. The control datagrams to send (zero or one)."""
        newest: tuple[Measurement, int] | None = None
        for data, t in datagrams:
            msg = self.decoder.decode(data, t)
            if msg is None:
                self._events.push(Refused(t, self.decoder.last_rejected or "malformed"))
                continue
            assert isinstance(msg, Measurement)
            if newest is None or (msg.epoch, msg.k) > (newest[0].epoch, newest[0].k):
                if newest is not None:
                    self._supersede(newest[0], t)
                newest = (msg, t)
            else:
                self._supersede(msg, t)
        if newest is None:
            return []
        return self._send(self.handle_measurement(*newest), newest[1])

    def _supersede(self, msg: Measurement, now_ns: int) -> None:
        self.stats.superseded += 1
        self._events.push(Refused(now_ns, "superseded", f"sample {msg.k} behind a newer one"))

    def refused(self) -> dict[str, int]:
        """Every datagram or measurement refused so far, by reason: the decoder's (malformed,
        MAC, replay) and the station's own (``implausible``, ``old_epoch``, ``stale``,
        ``superseded``); what the summaries and the live view show."""
        out = {r: n for r, n in self.decoder.rejected.items() if n}
        st = self.stats
        out.update(implausible=st.implausible, old_epoch=st.old_epoch, stale=st.stale,
                   superseded=st.superseded)
        return out

    def plausible(self, msg: Measurement, now_ns: int) -> bool:
        """Whether sample k can have been taken by its own timestamp.

        The wire format admits any k < 2**63; one forged or corrupted k far ahead would
        otherwise make the station rebuild millions of slots and then treat every real
        measurement as stale. Sample k is taken at t0 + kNT on the sensor's clock or later,
        so k may be at most h + 2 periods (delay and jitter slack) past ``(t_ns - t0) / NT``,
        with t0 bounded by the smallest ``t_ns - kNT`` of this sensor boot's measurements
        accepted so far; no run outlasts run.t_max. Both times are the sensor node's, inside
        the MAC: no arrival time or clock of this host is involved, so the bound means the
        same after a restart or on another host, and a replayed or delayed measurement
        accepted first can only loosen it. One taken late (a stalled sensor) can make it too
        tight; live traffic corrects that: a second refused measurement, of a later sample,
        on the same timeline as the first (t_ns - kNT within the slack) is accepted and
        lowers t0 (a corrupted k does not land on a timeline twice).
        A wheel speed beyond 4 K u_max (the plant (44) at full supply turns at K u_max) is
        a corrupted field, not a measurement: it would wreck the filter's estimate.
        """
        k = msg.k
        if k > self._k_max:
            return False
        if max(abs(msg.w[0]), abs(msg.w[1])) > self._w_max:
            return False
        t0 = self._t0_ns
        P = self._period_ns
        slack = (self.h + 2) * P
        if t0 is None or k * P <= msg.t_ns - t0 + slack:
            return True
        cand = msg.t_ns - k * P
        lead = self._t0_lead
        if lead is not None and k > lead[1] and abs(cand - lead[0]) <= slack:
            self._t0_lead = None
            self._t0_ns = min(cand, lead[0])
            return True
        self._t0_lead = (cand, k)
        return False

    def handle_measurement(self, msg: Measurement, now_ns: int) -> ControlPacket | None:
        """Steps 1-6 of the module docstring for y_k: multiplicity (16), correction (17) with
        K(N-bar) (18)-(19), replay, the plan over hN slots with the prediction (20) and
        d-hat (21), and the trigger (15). The packet to send, or None (stale, implausible
        or not triggered)."""
        self.stats.received += 1
        if self.sensor_epoch is None:
            self.sensor_epoch = msg.epoch
        elif msg.epoch != self.sensor_epoch:
            if msg.epoch < self.sensor_epoch:
                # Sent before the sensor node rebooted (delayed in the network): that robot
                # is gone, nothing to learn, nothing to answer.
                self.stats.old_epoch += 1
                self._refuse("old_epoch", now_ns, f"sample {msg.k} of sensor epoch "
                                       f"{msg.epoch} < {self.sensor_epoch}")
                return None
            if msg.k > self._k_max:
                self.stats.implausible += 1
                self._refuse("implausible", now_ns, f"sample {msg.k} > {self._k_max}")
                return None
            # Within this one measurement: answered from a fresh state, never from the old one.
            self.resync(msg.epoch)
            self._events.push(MissionRestarted(now_ns, msg.epoch))
        k = msg.k
        late = self.committed is not None and k <= self.committed.k
        rerun_at = self._rerun_from(k) if late else None
        if late and rerun_at is None:
            # Older than what is already committed and than the history (or a duplicate,
            # or no filter): nothing to learn.
            self.stats.stale += 1
            self._refuse("stale", now_ns, f"sample {k} <= committed {self.committed.k}")
            return None
        if not self.plausible(msg, now_ns):
            self.stats.implausible += 1
            self._refuse(
                "implausible", now_ns, f"sample {k} at sensor time {msg.t_ns} (t0 {self._t0_ns}),"
                f" speeds {msg.w}"
            )
            return None
        t0 = msg.t_ns - k * self._period_ns
        if self._t0_ns is None or t0 < self._t0_ns:
            self._t0_ns = t0
        N = self.N
        for kp, first in msg.log:
            # A switch can only be to a packet answering an earlier sample, played
            # from a slot after that sample and before this one.
            if kp <= k and kp * N <= first <= k * N:
                self.switches.add(kp, first)
                self.play_delay.observe(kp, first, N)
        y = np.asarray(msg.w, dtype=float)
        if late:
            # Packet disorder: re-run the corrections from the commit before k with this
            # measurement in its place. The next plan starts from the better estimate;
            # none is sent now (the packet for the newest sample is already out).
            self._rerun(msg, rerun_at)
            self.stats.out_of_order += 1
            self._prune(k)
            return None
        if self.use_filter:
            plan, u_first, info = self._step_filter(k, y, msg)
        else:
            plan, u_first, info = self._step_direct(k, y)
        c = self.committed
        assert c is not None
        actuator_kp = self.switches.in_force(k * self.N)
        age = None if actuator_kp is None else k - actuator_kp
        # A time-triggered scenario sends every packet, whatever the plug-in says.
        send = self.trigger.decide(u_first, age) or not self.system.scenario.event_triggered
        pkt = None
        if send:
            self.sent[k] = plan
            pkt = ControlPacket.from_array(
                self.robot, self.seq, k, now_ns, plan, self.N, self.epoch, self.sensor_epoch
            )
            self.seq += 1
            self.stats.sent += 1
        self._prune(k)
        rec = StationStep(
            k=k,
            t_ns=now_ns,
            m=info.m,
            y=(float(y[0]), float(y[1])),
            y_hat=info.y_hat,
            d_hat=info.d_hat,
            pose=(c.pose.x, c.pose.y, c.pose.theta),
            target=info.target,
            y_ref=info.y_ref,
            u_first=(float(u_first[0]), float(u_first[1])),
            sent=send,
            input_gap=info.gap,
            done=c.done,
            epoch=self.sensor_epoch,
        )
        self.steps.append(rec)
        self._events.push(rec)
        self._stream_d_hat(c.k * self.N)
        return pkt

    # -- records -------------------------------------------------------------------
    def _stream_d_hat(self, upto: int) -> None:
        """The d-hat of slots < upto is final (an event each); forget old ones when bounded."""
        push, d_hat = self._events.push, self.d_hat
        for s in range(self._d_hat_streamed, upto):
            v = d_hat.get(s)
            if v is not None:
                push(DHatFinal(s, v))
        self._d_hat_streamed = max(self._d_hat_streamed, upto)
        if self.keep is not None:
            # Both dicts hold whole sensing periods up to the committed one; past
            # `keep` periods back nothing is rewritten, so it can go.
            old_k = upto // self.N - self.keep
            for k in [k for k in self.odometry if k < old_k]:
                del self.odometry[k]
            for s in [s for s in self.d_hat if s < old_k * self.N]:
                del self.d_hat[s]

    def flush_records(self) -> None:
        """At the end of a run: the d-hat values not yet final are (an event each)."""
        if self.d_hat:
            self._stream_d_hat(max(self.d_hat) + 1)

    # -- helpers -------------------------------------------------------------------
    def _advance(
        self,
        k: int,
        y_hat: np.ndarray,
        pose: Pose,
        progress: float,
        ctrl: ControllerState,
        done: bool,
        fast_speeds: np.ndarray | None = None,
    ) -> Period:
        """One sensing period at sample k: odometry, Pure Pursuit, controller (Fig. 4, 5)."""
        if k > 0:
            if fast_speeds is not None and self.fast_odometry:
                # Fast-rate odometry: (32)-(34) at T with the filter's T-rate speeds.
                for w in fast_speeds:
                    pose = odometry_step(pose, w[0], w[1], self.r, self.l, self.T)
            else:
                pose = odometry_step(pose, y_hat[0], y_hat[1], self.r, self.l, self.T * self.N)
        if done:
            out = None
            y_ref = np.zeros(2)
        else:
            out = self.pursuit.step(pose, progress)
            progress = out.progress
            done = out.done
            y_ref = np.array([out.w_r_ref, out.w_l_ref])
        actions, ctrl = self.controller.step(ctrl, y_ref - y_hat)
        return Period(pose, progress, ctrl, actions, Aim(out, y_ref), done)

    def _initial(self) -> Committed:
        x0, y0, th0 = self.system.pose0
        return Committed(
            k=-1,
            pose=Pose(x0, y0, th0),
            progress=0.0,
            ctrl=self.controller.initial_state(),
            x=None,
            done=False,
        )

    def _record(self, k: int, pose: Pose, done: bool) -> None:
        """Sample k is final: its odometry pose, and the path end if first reached here."""
        p = (pose.x, pose.y, pose.theta)
        self.odometry[k] = p
        self._events.push(OdometryRecorded(k, p))
        if done and self.done_k is None:
            self.done_k = k

    def _step_direct(self, k: int, y: np.ndarray) -> Answer:
        """No filter: y-hat = y, the N actions of this period only, no replay."""
        prev = self.committed or self._initial()
        pose = prev.pose
        if prev.k >= 0 and k - prev.k > 1:
            # Measurements were lost: the odometry still has to cover the elapsed
            # time, so it integrates the last speed over the missing periods (hold).
            last = self._last_y
            for _ in range(k - prev.k - 1):
                pose = odometry_step(pose, last[0], last[1], self.r, self.l, self.T * self.N)
        pose, progress, ctrl, actions, aim, done = self._advance(
            k, y, pose, prev.progress, prev.ctrl, prev.done
        )
        self._last_y = y
        plan = np.minimum(np.maximum(actions, -self.u_max), self.u_max)
        self.committed = Committed(k, pose, progress, ctrl, None, done)
        self._record(k, pose, done)
        return Answer(plan, plan[0], _info(k - prev.k if prev.k >= 0 else 0, y, 0.0, aim, False))

    def _applied_inputs(
        self, s0: int, s1: int, truncated: bool
    ) -> AppliedInputs:
        """The actuator's inputs at slots s0..s1-1, rebuilt from the reports.

        Returns :class:`AppliedInputs` (inputs, gap, scale, open_loop). ``gap`` is True when
        some slot's packet is unknown: the report was truncated (its log is bounded) or names
        a packet this station no longer has. Such slots use the station's best guess, the
        newest packet it sent for an earlier sample. Slots before any known switch had no
        packet: 0 V.
        ``scale[i]`` < 1: the actuator's safety watchdog held slot s0 + i with that drive
        scale (the same rule as the actuator's, from the packet in force and the slot it
        started at). ``open_loop[i]``: no command of this station drove that slot for the
        watchdog's open-loop time (the watchdog held it, or no packet has played yet for that
        long).
        """
        n = s1 - s0
        out = np.zeros((n, 2))
        gap = truncated
        scales = np.ones(n)
        rule = self.safety
        for i, s in enumerate(range(s0, s1)):
            sw = self.switches.in_force_since(s)
            kp, first = sw if sw is not None else (None, None)
            if kp is not None and kp not in self.sent:
                gap = True
                older = [q for q in self.sent if q * self.N < s]
                kp = max(older) if older else None
            acts = self.sent.get(kp) if kp is not None else None
            out[i], _, _, scales[i] = safe_action(
                acts, kp, first, s, self.N, self.dry_policy, rule
            )
        open_loop = scales < 1.0
        if not self.switches.slots or self.switches.slots[0] >= s1:
            # No packet has played yet: from slot open_slots on, the loop has been open as long
            # as the watchdog allows.
            open_loop |= np.arange(s0, s1) >= rule.open_slots
        return AppliedInputs(out, gap, scales, open_loop)

    def _step_filter(
        self, k: int, y: np.ndarray, msg: Measurement
    ) -> Answer:
        before = self.committed
        cor = self._correct(k, y, msg)
        self._remember(msg, before)
        plan, u_first, d0 = self._plan(cor.actions, cor.start.d_pred, cor.start.first)
        assert self.kf is not None and self.committed is not None
        y_hat = self.kf.output(self.committed.x)
        return Answer(plan, u_first, _info(cor.m, y_hat, d0, cor.aim, cor.gap))

    def _correct(
        self, k: int, y: np.ndarray, msg: Measurement, count: bool = True
    ) -> Correction:
        """Steps 1-4: the TVDRKF from the last commit to sample k, the replay, the commit.

        Returns the :class:`Correction`: m, gap, Pure Pursuit at k, the controller's N
        actions for period k, and :meth:`_first_period` at the commit (the plan's start).
        ``count`` is False when a late measurement makes this re-run a
        correction already counted.
        """
        kf = self.kf
        assert kf is not None
        N = self.N
        prev = self.committed
        gap = False
        if prev is None or prev.x is None:
            # First measurement: wheel states from y, disturbance unknown (zero mean).
            # The robot has not moved yet (the actuator applies 0 V before any packet).
            base = self._initial()
            x = np.zeros(kf.model.n)
            x[:2] = y
            m = 0
            pose, progress, ctrl, actions, aim, done = self._advance(
                0, y, base.pose, base.progress, base.ctrl, base.done
            )
        else:
            m = k - prev.k  # eq. (16)
            Nbar = m * N
            # A full log whose oldest switch is after the gap's start may have lost some.
            truncated = len(msg.log) >= LOG_LEN and msg.log[0][1] > prev.k * N
            u_app, gap, scales, open_loop = self._applied_inputs(prev.k * N, k * N, truncated)
            self._events.push(InputsRebuilt(prev.k * N, u_app, gap))
            safe = bool((scales < 1.0).any())
            mask = None
            if gap or safe:
                # Unknown inputs must not be read as disturbance: correct only the motors.
                # Nor may the watchdog's ramp and brake, under which the disturbance does not
                # reach the wheels as the model says (sensor_node/watchdog.py).
                mask = np.zeros(kf.model.n)
                mask[:2] = 1.0
                if gap and count:
                    self.stats.input_gaps += 1
                if safe and count:
                    self.stats.watchdog_gaps += 1
            if self._reads_silence:
                # The samples between were silent, not lost, when the sequence numbers are
                # consecutive: their set-valued information (13) is corrected in too.
                xs = kf.correct_gap(
                    prev.x, u_app, scales if safe else None, y, N, self._silent_ref(msg), mask
                )
                x = xs[-1]
            else:
                # Eq. (20) with the applied inputs (and, under the watchdog, its drive scale).
                xs = kf.predict(prev.x, u_app, scales if safe else None)
                x = kf.correct(xs[-1], y, Nbar, mask)  # eq. (17)
                xs[-1] = x
            d_gap = kf.disturbance(xs)
            for i in range(Nbar + 1):
                self.d_hat[prev.k * N + i] = float(d_gap[0, i])
            speeds = xs[:, :2]
            pose, progress, ctrl, done = prev.pose, prev.progress, prev.ctrl, prev.done
            for j in range(prev.k + 1, k + 1):
                i = (j - prev.k) * N
                if open_loop[i - 1]:
                    # The robot stood still with the loop open (the watchdog braked it, or no
                    # command has reached it yet): the controller must not integrate the error
                    # of a loop it does not close. It restarts from rest, as at the start.
                    ctrl = self.controller.initial_state()
                pose, progress, ctrl, actions, aim, done = self._advance(
                    j, speeds[i], pose, progress, ctrl, done, speeds[i - N + 1 : i + 1]
                )
                if j < k:
                    self._record(j, pose, done)
                    # What period j really played is known: track it.
                    ctrl = self._track(ctrl, actions, d_gap[0, i : i + N, None], u_app[i : i + N])
        self._record(k, pose, done)
        # Period k is tracked with what the plan for k assumes is played then (the
        # expected slots of an older packet, then its own), as the plan itself does:
        # the committed controller stays the one of the plan that will be played. (With
        # what was really played, known from the next report, J1 is ~5 % worse past NT.)
        start = self._first_period(k, x, actions)
        ctrl = self._track(ctrl, actions, start.d_pred[:N, None], start.first)
        self.committed = Committed(k, pose, progress, ctrl.copy(), x.copy(), done)
        return Correction(m, gap, aim, actions, start)

    def _first_period(
        self, k: int, x: np.ndarray, actions: np.ndarray
    ) -> FirstPeriod:
        """d-hat over the plan's slots, and the N actions the plan for k plays first."""
        N = self.N
        # The disturbance states evolve on their own, so d-hat needs no inputs:
        # d_pred[i] = C-bar A^i x, one product with rows precomputed at start-up.
        d_pred = self._d_rows @ x
        first = np.minimum(np.maximum(actions - d_pred[:N, None], -self.u_max), self.u_max)
        D = min(self._start_slots(), N)
        if D:
            first[:D] = self._expected(k, D)
        return FirstPeriod(d_pred, first)

    def _start_slots(self) -> int:
        """D: the slots the plan leaves to the packet the actuator plays until it arrives."""
        mode = self.plan_start
        if mode == "never" or (mode == "auto" and not self.past_nt()):
            return 0
        return min(self.play_delay.slots(), (self.h - 1) * self.N)

    def past_nt(self) -> bool:
        """Whether packets now take longer than one sensing period to start playing (the
        play-delay estimate exceeds N slots): the paper's tau_max < NT no longer holds."""
        return self.play_delay.slots() > self.N

    def _plan(
        self, actions: np.ndarray, d_pred: np.ndarray, first: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Step 5: h sensing periods of N actions from the commit, (20) forward.

        ``actions`` are the controller's for period k, ``d_pred`` and ``first`` what
        :meth:`_first_period` gave for them at the commit. Returns (plan, u-hat_k for the
        trigger (15), d-hat at kN). With plan_start = "arrival" the first D slots are what
        the actuator is expected to play until the packet arrives, and the plan proper
        starts from the state predicted with them.
        """
        kf = self.kf
        c = self.committed
        assert kf is not None and c is not None and c.x is not None
        N, h = self.N, self.h
        k = c.k
        D = self._start_slots()
        expected = self._expected(k, D)
        plan = np.empty((h * N, 2))
        plan[:N] = first
        u_max = self.u_max
        u_first = np.minimum(np.maximum(actions[0] - d_pred[0], -u_max), u_max)
        pose, progress, ctrl, done = c.pose, c.progress, c.ctrl, c.done
        xp = c.x
        d_col = d_pred[:, None]
        predict, advance, track = kf.predict, self._advance, self._track
        for j in range(1, h):
            lo, hi = j * N, (j + 1) * N
            if j >= h - self.brake:
                # The plan ends at rest: only the disturbance compensation, so that the
                # wheels stop within a few motor time constants and a buffer that runs
                # dry holds the robot still instead of driving it on.
                plan[lo:] = np.minimum(np.maximum(-d_col[lo:], -u_max), u_max)
                break
            xs_f = predict(xp, plan[lo - N : lo])
            xp = xs_f[-1]
            pose, progress, ctrl, acts, _, done = advance(
                k + j, xp[:2], pose, progress, ctrl, done, xs_f[1:, :2]
            )
            seg = plan[lo:hi]
            np.subtract(acts, d_col[lo:hi], out=seg)
            np.maximum(seg, -u_max, out=seg)
            np.minimum(seg, u_max, out=seg)
            if lo < D:
                plan[lo : min(hi, D)] = expected[lo : min(hi, D)]
            ctrl = track(ctrl, acts, d_col[lo:hi], seg)
        return plan, u_first, float(d_pred[0])

    def _track(
        self, ctrl: ControllerState, actions: np.ndarray, d: np.ndarray, played: np.ndarray
    ) -> ControllerState:
        """The controller's state after a period whose actions (N x 2, before the
        disturbance compensation d) were replaced by ``played`` at the actuator.

        The difference between what was played and what this controller would have
        played (another packet's actions while the new one travels or was lost, 0 V
        before the first) is tracked beyond controller.track_band volts: the small
        differences between consecutive plans within the paper's assumptions leave the
        paper's loop as it is. Clipping at u_max is left to wind up to
        controller.windup_bound (the paper's loop keeps that wind-up and is tuned with
        it) and tracked beyond it.
        """
        # The usual case, nothing to track, decided on plain floats: numpy's per-call
        # overhead dwarfs the arithmetic on a few entries (the same operations, in the
        # same order, as the array expressions below).
        u_max, band, bound = self.u_max, self.track_band, self.windup_bound
        acts, play = actions.tolist(), played.tolist()
        # d is one column (one value per slot) as the callers pass it, or anything that
        # broadcasts to the actions.
        col = d.shape == (len(acts), 1)
        dd = d.tolist() if col else np.broadcast_to(d, actions.shape).tolist()
        for (a0, a1), (p0, p1), dr in zip(acts, play, dd, strict=True):
            d0, d1 = (dr[0], dr[0]) if col else dr
            w0, w1 = a0 - d0, a1 - d1
            if (
                abs(p0 - min(max(w0, -u_max), u_max)) > band
                or abs(p1 - min(max(w1, -u_max), u_max)) > band
                or abs(w0) > bound
                or abs(w1) > bound
            ):
                break
        else:
            return ctrl
        want = actions - d
        # What was played against what this controller would have played: only the
        # excess over controller.track_band is tracked.
        other = played - np.minimum(np.maximum(want, -u_max), u_max)
        excess = np.abs(other) - band
        big = np.abs(want) - bound
        miss = np.sign(other) * np.maximum(excess, 0.0)
        # Clipping: wind-up is allowed up to controller.windup_bound.
        miss -= np.sign(want) * np.maximum(big, 0.0)
        return self.controller.track(ctrl, miss)

    def _expected(self, k: int, D: int) -> np.ndarray:
        """What the actuator is expected to play at slots kN..kN+D-1 until the packet for
        sample k arrives: the newest packet sent for an earlier sample (0 V if none), by
        the actuator's own rule."""
        out = np.zeros((D, 2))
        older = [q for q in self.sent if q < k]
        if not older or D <= 0:
            return out
        q = max(older)
        for i in range(D):
            out[i], _, _ = applied_action(self.sent[q], q, k * self.N + i, self.N, self.dry_policy)
        return out

    # -- packet disorder ----------------------------------------------------------
    def _remember(self, msg: Measurement, before: Committed | None) -> None:
        """Keep a processed measurement with the commit it started from."""
        if self.history_len <= 0:
            return
        self._history.append((msg, before))
        if len(self._history) > self.history_len:
            del self._history[0]

    def _silent_ref(self, msg: Measurement) -> np.ndarray | None:
        """y-bar (12) of the samples between the last committed measurement and ``msg`` when
        they were all silent: the sensor numbered ``msg`` right after that measurement (same
        sensor epoch), so it sent nothing between. None when some were sent and lost (which
        ones is unknown: no information), or the previous one is not in the history."""
        if not self._history:
            return None
        last = self._history[-1][0]
        c = self.committed
        if c is None or last.k != c.k or last.epoch != msg.epoch or msg.seq != last.seq + 1:
            return None
        return np.asarray(last.w, dtype=float)

    def _rerun_from(self, k: int) -> int | None:
        """Index in the history from which a late measurement of sample k is re-run, or
        None: no filter, a duplicate, or older than the history reaches."""
        if not self.use_filter:
            return None
        for i, (m, before) in enumerate(self._history):
            if m.k == k:
                return None
            if m.k > k:
                return i if before is not None and before.k < k else None
        return None

    def _rerun(self, msg: Measurement, i: int) -> None:
        """Fold a late measurement in: back to the commit before it (history entry ``i``,
        from :meth:`_rerun_from`), then its correction and those of the later measurements
        again, in k order (no plan, no packet)."""
        later = self._history[i:]
        del self._history[i:]
        self.committed = later[0][1]
        for m, count in [(msg, True)] + [(m, False) for m, _ in later]:
            before = self.committed
            self._correct(m.k, np.asarray(m.w, dtype=float), m, count)
            self._history.append((m, before))
        del self._history[: max(0, len(self._history) - self.history_len)]

    def _prune(self, k: int) -> None:
        """Forget packets and switches that can no longer affect a reconstruction."""
        c = self.committed
        # A late measurement may re-run the corrections from the oldest kept commit.
        c = next((b for _, b in self._history if b is not None), c)
        if c is None:
            return
        s = c.k * self.N
        self.switches.prune(s)
        keep = self.switches.in_force(s)
        if self.keep is not None and len(self.sent) > 1:
            # Bounded: a packet sent more than h + keep periods ago that is not the one
            # in force can no longer be played (a newer one would have to be lost every
            # time, and then it has run dry); even if no report ever arrives, at most
            # that many stay. The newest is always kept (the best guess for a gap).
            old = c.k - self.h - self.keep
            newest = max(self.sent)
            for q in [q for q in self.sent if q < old and q not in (newest, keep)]:
                del self.sent[q]
        if keep is None:
            # No switch known yet: any packet sent so far may still be waiting in the
            # actuator (it shows up in the next measurement's log), so keep them all.
            return
        for q in [q for q in self.sent if q < keep]:
            del self.sent[q]


def _info(m: int, y_hat: np.ndarray, d_hat: float, aim: Aim, gap: bool) -> StepInfo:
    """The values of a step's event, as plain floats."""
    out, y_ref = aim
    target = (
        (float("nan"), float("nan"))
        if out is None
        else (float(out.target[0]), float(out.target[1]))
    )
    return StepInfo(
        m, (float(y_hat[0]), float(y_hat[1])), float(d_hat), target,
        (float(y_ref[0]), float(y_ref[1])), gap,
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


def _commit_load(c: dict | None) -> Committed | None:
    if c is None:
        return None
    return Committed(
        k=int(c["k"]),
        pose=Pose(*(float(v) for v in c["pose"])),
        progress=float(c["progress"]),
        ctrl=ControllerState(_unarr(c["g1"]), _unarr(c["g2"])),
        x=_unarr(c["x"]),
        done=bool(c["done"]),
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
