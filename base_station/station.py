"""The base station as a sans-IO protocol object (Fig. 1, right; section 2.2 (i)-(vii)).

A :class:`common.core.Core`: ``receive_datagram(data, now_ns)`` takes a measurement,
``datagrams_to_send(now_ns)`` gives its answer (zero or one control packet, for the robot),
``next_event()`` what happened; no timer (``get_timer()`` is None), no clock, no socket.
``receive_batch`` takes a backlog (only its newest measurement is answered). On y_k with
its report (which packet the actuator played since when):

1. the multiplicity m = k - k_ls (16), N-bar = m N;
2. the inputs the actuator applied over the gap, rebuilt (:mod:`base_station.inputs`);
3. TVDRKF prediction (20) over the gap with those inputs, then correction (17) with K(N-bar);
4. odometry (31)-(34), Pure Pursuit (29)-(35) and the controller replayed over the gap
   from the last commit with the better estimates, and committed at k;
5. the plan for the h periods k..k+h-1 (Fig. 5, d-hat compensation, (20) forward);
6. the controller trigger (15) decides whether the packet of hN actions is sent.

Steps 3-5 are :mod:`base_station.planning`, the checkpoint :mod:`base_station.checkpoint`;
this module keeps the protocol: receive, plausibility, epochs, re-runs, pruning, events.
Without the filter (a, b, c, c_net) y is used directly and packets hold one period.
docs/design.md: "Failure semantics"; "Degradation past NT".
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import replace
from typing import TypeAlias

import numpy as np

from base_station import checkpoint
from base_station.inputs import ActuatorLedger, Switches
from base_station.intermediates import Answer, Committed, Correction, Sample, StationStats
from base_station.planning import Planner, step_info
from base_station.play_delay import PlayDelay
from common import plugins
from common.actuation import LOG_LEN, SafetyRule
from common.auth import AuthDecoder, ChannelAuth
from common.config import run_t_max
from common.core import Outgoing
from common.errors import CheckpointError
from common.events import (
    ControlSent,
    DHatFinal,
    DHatRevised,
    EventQueue,
    EventSource,
    InputsRebuilt,
    MissionRestarted,
    OdometryRecorded,
    Refused,
    StationRefusal,
    StationStep,
)
from common.outbox import Outbox
from common.plugins import Controller, ControllerTrigger, Estimator
from common.records import RefusalLog
from common.system import System
from common.wire import ControlPacket, Decoder, Measurement, encode

__all__ = ["BaseStation", "Committed", "StationEvent", "StationStats"]

_log = logging.getLogger("wsn_ugv.base_station")


#: The events a :class:`BaseStation` emits (:meth:`BaseStation.next_event`).
StationEvent: TypeAlias = (
    StationStep | ControlSent | OdometryRecorded | DHatFinal | DHatRevised | InputsRebuilt
    | MissionRestarted | Refused
)


class BaseStation(EventSource[StationEvent]):
    """The controller's side of Fig. 1 as a sans-IO object: TVDRKF (16)-(21), odometry
    (31)-(34), Pure Pursuit (29)-(35), the dual-rate controller (36)-(39) of Fig. 5 and the
    controller trigger (15), for one robot. See the module docstring for the steps.

    ``epoch``: this station's boot epoch, on every control packet. ``key``: the pre-shared
    key (common.auth); with it every control packet is sealed and only authenticated, fresh
    measurements are acted on. None: the plain wire format.

    Events (:mod:`common.events`, :data:`StationEvent`), pulled with :meth:`next_event`
    after each call: every step, packet sent, odometry pose, final d-hat value (and its
    revision by a re-run), rebuild of the actuator's inputs, mission restart and refusal
    (with its reason); they are the station's only record of its steps. With ``keep`` only
    that many sensing periods stay in memory (``odometry``, ``d_hat``, old ``sent``
    packets: the state a checkpoint holds), so a long run holds a fixed amount.

    Plug-ins (common/plugins.py): the estimator and the controller trigger are those the
    configuration's ``[estimator]`` and ``[controller_trigger]`` select, unless the caller
    gives ``estimator`` (an :class:`common.plugins.Estimator`) or ``controller_trigger``
    (a factory of :class:`common.plugins.ControllerTrigger`, called once per mission).

    Its parts: ``planner`` (:class:`base_station.planning.Planner`, estimation and
    planning) and, per mission, ``inputs`` (:class:`base_station.inputs.ActuatorLedger`:
    the packets ``sent``, the ``switches`` and the ``play_delay`` reported, the inputs
    rebuilt from them).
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
        # The plug-in [controller] selects (the paper's dual-rate PI by default).
        self.controller: Controller = plugins.build("controller", system)
        # The plug-ins the config selects (the paper's TVDRKF and trigger (15) by default),
        # or the caller's.
        self.kf: Estimator | None = None
        if self.use_filter:
            self.kf = plugins.build("estimator", system) if estimator is None else estimator
        self.planner = Planner(system, self.kf, self.controller)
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
        self._events: EventQueue[StationEvent] = EventQueue()
        self._outbox = Outbox()
        self._period_ns = system.N * system.T_ns
        self._k_max = math.ceil(run_t_max(cfg) / (system.N * system.T)) + self.h
        # No wheel of this plant turns faster than K (u_max + |d|) plus noise; 4 K u_max
        # leaves room for both and refuses a corrupted speed before it reaches the filter.
        self._w_max = 4.0 * cfg["plant"]["K"] * cfg["plant"]["u_max"]
        self.plan_start = cfg["packet"]["plan_start"]
        self.history_len = cfg["filter"]["history"]
        self._fresh_mission()

    def _fresh_mission(self) -> None:
        """The state of one mission (one sensor boot epoch), as at the start."""
        # A fresh trigger per mission: a caller's is rebuilt by its factory.
        made = self._controller_trigger
        self.trigger: ControllerTrigger = (
            plugins.build("controller_trigger", self.system) if made is None else made()
        )
        self.committed: Committed | None = None
        pk = self.system.cfg["packet"]
        self.inputs = ActuatorLedger(self.N, pk["dry_policy"], self.safety, pk["arrival_quantile"])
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
        # The last processed measurements in k order, each with the commit it started
        # from, to fold in one that arrives late (filter.history of them).
        self._history: list[tuple[Measurement, Committed | None]] = []

    # The mission's view of the actuator, by the names it had before its own class.
    @property
    def sent(self) -> dict[int, np.ndarray]:
        """The packets sent that a reconstruction may still need: sample k -> hN x 2."""
        return self.inputs.sent

    @property
    def switches(self) -> Switches:
        """The actuator's switches the reports named (first slot -> packet)."""
        return self.inputs.switches

    @property
    def play_delay(self) -> PlayDelay:
        """The sample-to-play delays seen in the switch logs."""
        return self.inputs.play_delay

    # -- events -------------------------------------------------------------------
    def _refuse(self, reason: StationRefusal, now_ns: int, detail: str) -> None:
        self._refusals.refused(reason, now_ns, detail)
        self._events.push(Refused(now_ns, reason, detail))

    def _send(self, pkt: ControlPacket | None, now_ns: int) -> None:
        """The datagram of ``pkt`` (sealed with a key) to the outbox, announced as sent."""
        if pkt is None:
            return
        data = encode(pkt)
        if self.auth is not None:
            data = self.auth.seal(data)
        self._outbox.push(data, self.robot, now_ns)
        self._events.push(ControlSent(now_ns, pkt.k, pkt.seq, len(data)))

    # -- the pull side of the contract (common/core.py) ---------------------------
    def datagrams_to_send(self, now_ns: int) -> list[Outgoing]:
        """The control packets made by ``now_ns`` and not pulled yet, each for the robot.

        Parameters
        ----------
        now_ns : int
            The caller's time (ns, the station's clock).

        Returns
        -------
        list of (bytes, str)
            ``(datagram, robot)`` pairs in send order (at most one per measurement).
        """
        return self._outbox.pop_due(now_ns)

    @property
    def datagrams_dropped(self) -> int:
        """Control packets lost because no driver pulled them."""
        return self._outbox.dropped

    def get_timer(self) -> None:
        """None: the station has no deadline of its own, it answers measurements."""
        return None

    def handle_timer(self, now_ns: int) -> None:
        """Nothing to do: :meth:`get_timer` never asks for a call (part of the contract, so
        that a driver may treat every core alike).

        Parameters
        ----------
        now_ns : int
            The time now, ns.
        """

    def resync(self, sensor_epoch: int) -> None:
        """The sensor node rebooted (a new boot epoch): the robot is a new one at the path
        start, so the mission restarts from a fresh state (filter, odometry, path progress,
        controller, trigger, packets and switches). Counters, traces and seq go on.

        Parameters
        ----------
        sensor_epoch : int
            The sensor node's new boot epoch.
        """
        self._fresh_mission()
        self.sensor_epoch = int(sensor_epoch)
        self.stats.resyncs += 1

    # -- checkpoints (base_station/checkpoint.py) ----------------------------------
    def config_fingerprint(self) -> str:
        """A digest of the scenario's whole configuration: a checkpoint only restores into
        a station of the same configuration.

        Returns
        -------
        str
            A hex digest of the configuration.
        """
        return checkpoint.fingerprint(self.system)

    @property
    def k_max(self) -> int:
        """The largest sample index a run can reach (run.t_max, plus the plan's h periods):
        the bound of :meth:`plausible` and of a checkpoint's sample indexes."""
        return self._k_max

    def state(self) -> checkpoint.StationState:
        """Everything this station carries over to its next boot.

        Returns
        -------
        checkpoint.StationState
            A copy (later calls of this station do not change it); its fields are listed
            and described in :class:`base_station.checkpoint.StationState`.
        """
        led = self.inputs
        pd = led.play_delay
        window = self.decoder.window.state() if isinstance(self.decoder, AuthDecoder) else None
        return checkpoint.StationState(
            config=checkpoint.fingerprint(self.system),
            robot=self.robot,
            sensor_epoch=self.sensor_epoch,
            seq=self.seq,
            committed=self.committed,  # commits are replaced, never changed in place
            play_delay=(pd.samples, pd.last_kp),
            history=tuple(self._history),
            sent={k: v.copy() for k, v in led.sent.items()},
            switches=Switches(list(led.switches.slots), list(led.switches.kps)),
            u_bar=None if self.trigger.u_bar is None else self.trigger.u_bar.copy(),
            odometry=dict(self.odometry),
            d_hat=dict(self.d_hat),
            d_hat_streamed=self._d_hat_streamed,
            done_k=self.done_k,
            t0_ns=self._t0_ns,
            t0_lead=self._t0_lead,
            window=window,
            last_y=self._last_y.copy(),
            stats=replace(self.stats),
            rejected=dict(self.decoder.rejected),
            accepted=self.decoder.accepted,
        )

    def load_state(self, state: checkpoint.StationState) -> None:
        """Continue from ``state`` (of :meth:`state`, or a checkpoint's through
        :func:`base_station.checkpoint.from_plain`, which checks every field).

        Parameters
        ----------
        state : checkpoint.StationState
            A state of a station of this configuration and robot. Its containers are
            copied: the same state can go into several stations.

        Raises
        ------
        common.errors.CheckpointError
            (a ValueError) If the state is of another configuration or robot, or its replay
            window does not match whether this station has a key or is not one; the station
            is then unchanged.
        """
        checkpoint.check_fits(state.config, state.robot, self)
        keyed = isinstance(self.decoder, AuthDecoder)
        if keyed != (state.window is not None):
            raise CheckpointError("a replay window, but this station has no key" if not keyed
                             else "no replay window (a checkpoint of a station without a key)")
        if isinstance(self.decoder, AuthDecoder):
            # First: the one part that checks its input, so a refusal changes nothing.
            self.decoder.window.load(state.window)
        led = self.inputs
        self.sensor_epoch = state.sensor_epoch
        self.seq = state.seq
        self.committed = state.committed
        led.play_delay.restore(list(state.play_delay[0]), state.play_delay[1])
        self._history = list(state.history)
        led.sent = {k: v.copy() for k, v in state.sent.items()}
        led.switches = Switches(list(state.switches.slots), list(state.switches.kps))
        self.trigger.u_bar = None if state.u_bar is None else state.u_bar.copy()
        self.odometry = dict(state.odometry)
        self.d_hat = dict(state.d_hat)
        self._d_hat_streamed = state.d_hat_streamed
        self.done_k = state.done_k
        self._t0_ns = state.t0_ns
        self._t0_lead = state.t0_lead
        self._last_y = state.last_y.copy()
        self.stats = replace(state.stats)
        self.decoder.rejected.update(state.rejected)
        self.decoder.accepted = state.accepted

    def snapshot(self, t_ns: int | None = None) -> bytes:
        """The whole state (:meth:`state`) as an unsealed checkpoint file
        (:func:`base_station.checkpoint.write`; ``t_ns``: when, informational).

        Parameters
        ----------
        t_ns : int or None
            When it is taken, ns (kept in the file, informational).

        Returns
        -------
        bytes
            The checkpoint file's contents, unsealed.
        """
        return checkpoint.write(self.state(), t_ns)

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
        """A station continuing from :meth:`snapshot` bytes (any version
        :func:`base_station.checkpoint.read` reads, unsealed), as a new boot ``epoch``.

        Raises :class:`common.errors.CheckpointError` (a ValueError, with what is wrong)
        for bytes that are not a checkpoint of a station of this configuration and robot.

        Parameters
        ----------
        system : common.system.System
            The scenario's system (of the configuration the checkpoint was taken with).
        data : bytes
            The checkpoint, unsealed.
        robot : str
            The robot id (the checkpoint's own).
        epoch : int
            This boot's epoch.
        key : bytes or None
            The pre-shared key (None: an unauthenticated station).
        keep : int or None
            As for the constructor.

        Returns
        -------
        BaseStation
            The station, continuing from the checkpoint.
        """
        ck = checkpoint.read(data)
        station = cls(system, robot, epoch, key, keep)
        station.load_state(checkpoint.from_plain(ck.state, station))
        return station

    # -- the receive path --------------------------------------------------------
    def receive_datagram(self, data: bytes, now_ns: int, source: str | None = None) -> None:
        """A datagram arrived at ``now_ns``: steps 1-6 of the module docstring for a
        measurement; the answer (zero or one control packet) goes to
        :meth:`datagrams_to_send`, due at ``now_ns``. Undecodable ones are counted, refused
        (a :class:`common.events.Refused` event) and dropped.

        Parameters
        ----------
        data : bytes
            The datagram.
        now_ns : int
            Its arrival (ns, the station's clock).
        source : str or None
            Unused: the station has one source (its robot's sensor node).
        """
        msg = self.decoder.decode(data, now_ns)
        if msg is None:
            self._events.push(Refused(now_ns, self.decoder.last_rejected or "malformed"))
            return
        assert isinstance(msg, Measurement)
        self._send(self._handle_measurement(msg, now_ns), now_ns)

    def receive_batch(self, datagrams: list[tuple[bytes, int]]) -> None:
        """Datagrams that were queued together, as ``(data, arrival_ns)`` (a backlog: this
        process was stalled or busy): every one goes through the decoder (MAC, replay window,
        counted), but only the newest measurement is answered; the older ones are counted as
        ``superseded``. Answering each would send a burst of plans for samples up to the
        stall's length old. The answer (zero or one) goes to :meth:`datagrams_to_send`, due
        at the newest measurement's arrival.

        Parameters
        ----------
        datagrams : list of tuple of (bytes, int)
            The datagrams and their arrival times (ns), in arrival order.
        """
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
        if newest is not None:
            self._send(self._handle_measurement(*newest), newest[1])

    def _supersede(self, msg: Measurement, now_ns: int) -> None:
        self.stats.superseded += 1
        self._events.push(
            Refused(now_ns, StationRefusal.SUPERSEDED, f"sample {msg.k} behind a newer one")
        )

    def refused(self) -> dict[str, int]:
        """Every datagram or measurement refused so far, by reason: the decoder's (malformed,
        MAC, replay) and the station's own (``implausible``, ``old_epoch``, ``stale``,
        ``superseded``); what the summaries and the live view show.

        Returns
        -------
        dict of str to int
            Reason -> count (every reason, zeros included).
        """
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

        Parameters
        ----------
        msg : common.wire.Measurement
            The measurement (its k and its timestamp).
        now_ns : int
            When it arrived, ns on this host's clock.

        Returns
        -------
        bool
            True if k is no further ahead than the sensor's clock allows.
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

    def _handle_measurement(self, msg: Measurement, now_ns: int) -> ControlPacket | None:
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
                self._refuse(StationRefusal.OLD_EPOCH, now_ns, f"sample {msg.k} of sensor epoch "
                                       f"{msg.epoch} < {self.sensor_epoch}")
                return None
            if msg.k > self._k_max:
                self.stats.implausible += 1
                self._refuse(
                    StationRefusal.IMPLAUSIBLE, now_ns, f"sample {msg.k} > {self._k_max}"
                )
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
            self._refuse(
                StationRefusal.STALE, now_ns, f"sample {k} <= committed {self.committed.k}"
            )
            return None
        if not self.plausible(msg, now_ns):
            self.stats.implausible += 1
            self._refuse(
                StationRefusal.IMPLAUSIBLE, now_ns,
                f"sample {k} at sensor time {msg.t_ns} (t0 {self._t0_ns}), speeds {msg.w}",
            )
            return None
        t0 = msg.t_ns - k * self._period_ns
        if self._t0_ns is None or t0 < self._t0_ns:
            self._t0_ns = t0
        self.inputs.observe(msg.log, k)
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
        actuator_kp = self.inputs.switches.in_force(k * self.N)
        age = None if actuator_kp is None else k - actuator_kp
        # A time-triggered scenario sends every packet, whatever the plug-in says.
        send = self.trigger.decide(u_first, age) or not self.system.scenario.event_triggered
        pkt = None
        if send:
            self.inputs.sent[k] = plan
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
        self._events.push(rec)
        self._stream_d_hat(c.k * self.N)
        return pkt

    # -- records -------------------------------------------------------------------
    def _record(self, k: int, pose: tuple[float, float, float], done: bool) -> None:
        """Sample k is final: its odometry pose, and the path end if first reached here."""
        self.odometry[k] = pose
        self._events.push(OdometryRecorded(k, pose))
        if done and self.done_k is None:
            self.done_k = k

    def _commit(self, committed: Committed, samples: list[Sample]) -> None:
        """The commit at its sample, and the samples it makes final, recorded in order."""
        self.committed = committed
        for k, pose, done in samples:
            self._record(k, (pose.x, pose.y, pose.theta), done)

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
    # -- the steps (base_station/inputs.py, base_station/planning.py) ---------------
    def _step_direct(self, k: int, y: np.ndarray) -> Answer:
        """No filter: y-hat = y, the N actions of this period only, no replay."""
        step = self.planner.direct(self.committed, k, y, self._last_y)
        self._last_y = y
        self._commit(step.committed, [step.sample])
        return step.answer

    def _step_filter(self, k: int, y: np.ndarray, msg: Measurement) -> Answer:
        """Steps 1-5 with the filter: the correction, then the plan from the new commit."""
        before = self.committed
        cor = self._correct(k, y, msg)
        self._remember(msg, before)
        c = self.committed
        assert self.kf is not None and c is not None
        expected = self.inputs.expected(k, self._start_slots())
        plan = self.planner.plan(c, cor.actions, cor.start, expected)
        y_hat = self.kf.output(c.x)
        info = step_info(cor.m, y_hat, plan.d_hat, cor.aim, cor.gap)
        return Answer(plan.actions, plan.u_first, info)

    def _correct(
        self, k: int, y: np.ndarray, msg: Measurement, count: bool = True
    ) -> Correction:
        """Steps 1-4 for y_k from the last commit (:meth:`base_station.planning.Planner.
        correct`), with the actuator's inputs over the gap rebuilt from the reports, and the
        commit it makes. ``count`` is False when a late measurement makes this re-run a
        correction already counted."""
        N = self.N
        prev = self.committed
        applied = None
        if prev is not None and prev.x is not None:
            # A full log whose oldest switch is after the gap's start may have lost some.
            truncated = len(msg.log) >= LOG_LEN and msg.log[0][1] > prev.k * N
            applied = self.inputs.applied(prev.k * N, k * N, truncated)
            self._events.push(InputsRebuilt(prev.k * N, applied.inputs, applied.gap))
            if count and applied.gap:
                self.stats.input_gaps += 1
            if count and (applied.scales < 1.0).any():
                self.stats.watchdog_gaps += 1
        expected = self.inputs.expected(k, min(self._start_slots(), N))
        silent = self._silent_ref(msg) if self.planner.reads_silence else None
        cor = self.planner.correct(prev, k, y, applied, expected, silent)
        if cor.d_gap is not None:
            d_hat, s0 = self.d_hat, cor.d_first
            # A re-run starts from a commit before the newest: the slots below the newest
            # commit were reported final already, and a driver that keeps the last value of
            # each slot (as this dict does) must hear of the new one.
            final = self._d_hat_streamed
            push = self._events.push
            for i, v in enumerate(cor.d_gap.tolist()):
                d_hat[s0 + i] = v
                if s0 + i < final:
                    push(DHatRevised(s0 + i, v))
        self._commit(cor.committed, cor.samples)
        return cor

    def _start_slots(self) -> int:
        """D: the slots the plan leaves to the packet the actuator plays until it arrives."""
        mode = self.plan_start
        if mode == "never" or (mode == "auto" and not self.past_nt()):
            return 0
        return min(self.inputs.play_delay.slots(), (self.h - 1) * self.N)

    def past_nt(self) -> bool:
        """Whether packets now take longer than one sensing period to start playing (the
        play-delay estimate exceeds N slots): the paper's tau_max < NT no longer holds.

        Returns
        -------
        bool
            True when the play delay exceeds one sensing period.
        """
        return self.inputs.play_delay.slots() > self.N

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
        # Bounded: a packet sent more than h + keep periods ago that is not the one in force
        # can no longer be played (a newer one would have to be lost every time, and then it
        # has run dry); even if no report ever arrives, at most that many stay. The newest
        # is always kept (the best guess for a gap).
        bound = None if self.keep is None else c.k - self.h - self.keep
        self.inputs.prune(c.k, bound)
