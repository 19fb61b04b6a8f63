"""The sensor node as a sans-IO protocol object (Fig. 1, left).

It owns the true plant, the sensor trigger and the actuator buffer, and is a
:class:`common.core.Core`, driven with the time passed in: ``get_timer()`` is the next slot's
deadline (slot s at ``t0_ns + s T`` on the node's clock) and ``handle_timer(now_ns)`` plays
it; ``receive_datagram(data, now_ns)`` takes a control packet (what became of it is a
:class:`common.events.ControlReceived` or :class:`common.events.Refused` event);
``datagrams_to_send(now_ns)`` gives the measurement to send (to ``"base"``), if any;
``next_event()`` what happened. A driver with timing of its own splits the slot:
``act(now_ns)`` plays the buffer's action (ZOH), ``sample(now_ns)`` takes y_k at a slot
that starts a sensing period and runs the trigger (13), ``advance()`` steps the plant one
T (``actuate`` is ``act`` then ``advance``; ``handle_timer`` is ``sample`` then
``actuate``). The wall-clock shell acts first; the virtual runner samples first and answers
the measurement before the actuation of the same instant.

The safety watchdog (:mod:`sensor_node.watchdog`) sits between the buffer and the motors:
when the commands stop coming it ramps the drive down and brakes. Every datagram carries the
node's boot ``epoch`` (a new one at every start, chosen by the shell); a control packet
answering another epoch's sample is rejected (``control_old_epoch``). The node never reads a
clock or touches a socket.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import TypeAlias

import numpy as np

from common import plugins
from common.actuation import SafetyRule
from common.auth import AuthDecoder, ChannelAuth
from common.core import Outgoing
from common.events import (
    ControlOutcome,
    ControlReceived,
    EventQueue,
    EventSource,
    MeasurementSent,
    Refused,
    RoundTrip,
    SafeStop,
    SampleTaken,
    SensorRefusal,
    SlotPlayed,
)
from common.outbox import Outbox
from common.plugins import SensorTrigger
from common.records import RefusalLog
from common.stats import Reservoir
from common.system import System
from common.wire import ControlPacket, Decoder, Measurement, encode
from sensor_node.actuator_buffer import ActuatorBuffer, Applied
from sensor_node.plant import UGVPlant
from sensor_node.watchdog import SafetyWatchdog

__all__ = ["BASE", "SensorEvent", "SensorNode", "SensorStats"]

_log = logging.getLogger("wsn_ugv.sensor_node")

#: The destination of every datagram the node sends (:meth:`SensorNode.datagrams_to_send`).
BASE = "base"


#: The events a :class:`SensorNode` emits (:meth:`SensorNode.next_event`).
SensorEvent: TypeAlias = (
    SlotPlayed | SampleTaken | MeasurementSent | ControlReceived | RoundTrip | SafeStop
    | Refused
)


@dataclass
class SensorStats:
    """Counters of the node: measurements sent, control packets taken or refused, RTTs (1)."""

    sent: int = 0
    control_received: int = 0
    control_stale: int = 0
    control_implausible: int = 0  # answers a sample not taken yet, or the wrong shape
    control_old_epoch: int = 0  # answers a sample of an earlier boot of this node
    control_expired: int = 0  # its whole plan is already in the past (packet-based control)
    control_outdated: int = 0  # answers a sample taken before the watchdog's current stop
    # Round-trip delay (1) of each packet accepted into the buffer (bounded memory).
    rtt_ns: Reservoir = field(default_factory=Reservoir)
    # Every plausible control packet, accepted or stale: how many, and how many came
    # more than NT after the sampling instant of the measurement they answer.
    round_trips: int = 0
    late_round_trips: int = 0


class SensorNode(EventSource[SensorEvent]):
    """The robot's side of Fig. 1 as a sans-IO object: the plant (5)-(7), (22)-(25), the
    sensor trigger (13) at every kNT and the actuator buffer that plays the packets (ZOH).

    A :class:`common.core.Core`: time is passed in (``now_ns``); see the module docstring
    for the calls a shell makes. ``epoch`` is this boot's epoch, on every measurement.
    ``key``: the pre-shared key (common.auth); with it every measurement is sealed and only
    authenticated, fresh control packets are acted on. None: the plain wire format.
    Events (:mod:`common.events`, :data:`SensorEvent`), pulled with :meth:`next_event` after
    each call: a slot played, a sample taken, a measurement sent, a control packet received
    (buffered or why not), a round trip, a safe stop or resume, a refusal with its reason.
    They are the node's only record of its slots and samples (a driver that wants them
    keeps them), so a run of any length holds a fixed amount; the round-trip times (1) stay
    in a bounded :class:`common.stats.Reservoir`.
    """

    def __init__(
        self,
        system: System,
        seed: int,
        robot: str = "ugv1",
        t0_ns: int = 0,
        epoch: int = 0,
        key: bytes | None = None,
        trigger: SensorTrigger | None = None,
    ) -> None:
        sc = system.scenario
        cfg = system.cfg
        self.system = system
        self.robot = robot
        self.epoch = int(epoch)
        self.N = system.N
        self.T_ns = system.T_ns
        self.t0_ns = t0_ns
        ss = np.random.SeedSequence([seed, 1])
        rng_noise, rng_dist = (np.random.default_rng(s) for s in ss.spawn(2))
        self.plant = UGVPlant(
            system.motor,
            system.disturbance,
            cfg["robot"]["wheel_radius"],
            cfg["robot"]["axle_length"],
            system.pose0,
            rng_noise,
            rng_dist,
            noise_std=cfg["noise"]["std"] if sc.noise else 0.0,
            disturbance=sc.disturbance,
            substeps=cfg["robot"]["substeps"],
        )
        tr = cfg["trigger"]
        # The plug-in [sensor_trigger] selects (the paper's (13) by default), or the caller's.
        self.trigger: SensorTrigger = (
            plugins.build("sensor_trigger", system) if trigger is None else trigger
        )
        self.time_triggered = not sc.event_triggered
        self.refresh_age = tr["refresh_age"]
        self.buffer = ActuatorBuffer(self.N, cfg["plant"]["u_max"], cfg["packet"]["dry_policy"])
        self.L = system.h * self.N  # actions per packet
        self.watchdog = SafetyWatchdog(
            SafetyRule.from_config(cfg, system.T, packet_based=sc.filter), self.N, self.T_ns
        )
        self.auth = ChannelAuth(key, "sensor") if key is not None else None
        self.decoder = (
            AuthDecoder(self.auth, ControlPacket, robot=robot)
            if self.auth is not None
            else Decoder(ControlPacket, robot=robot)
        )
        self.slot = 0
        self._acted: Applied | None = None
        self.k_sampled = -1  # the last sample index taken
        self.seq = 0
        self.ack = -1
        self._send_time: dict[int, int] = {}
        self.stats = SensorStats()
        self._refusals = RefusalLog(_log)
        self._events: EventQueue[SensorEvent] = EventQueue()
        self._outbox = Outbox()
        self._t_start_ns: int | None = None

    # -- events -------------------------------------------------------------------
    def _refuse(self, reason: SensorRefusal, now_ns: int, detail: str) -> None:
        self._refusals.refused(reason, now_ns, detail)
        self._events.push(Refused(now_ns, reason, detail))

    def _received(self, now_ns: int, msg: ControlPacket, outcome: ControlOutcome) -> None:
        self._events.push(ControlReceived(now_ns, msg.k, msg.seq, outcome))

    # -- timing ---------------------------------------------------------------
    def slot_time(self, slot: int) -> int:
        """Nominal time of fast slot ``slot``: t0 + slot T, ns on the node's clock.

        Parameters
        ----------
        slot : int
            The fast slot.

        Returns
        -------
        int
            Its nominal time, ns.
        """
        return self.t0_ns + slot * self.T_ns

    def get_timer(self) -> int:
        """The deadline of the next slot (ns): when the shell must call the node again.

        Returns
        -------
        int
            ``t0 + s T`` for the slot s not played yet (never None: the node always waits
            for its next slot).
        """
        return self.slot_time(self.slot)

    def datagrams_to_send(self, now_ns: int) -> list[Outgoing]:
        """The measurements made by ``now_ns`` and not pulled yet, each for ``"base"``.

        Parameters
        ----------
        now_ns : int
            The caller's time (ns, the node's clock).

        Returns
        -------
        list of (bytes, str)
            ``(datagram, "base")`` pairs in send order (at most one per sensing period).
        """
        return self._outbox.pop_due(now_ns)

    @property
    def datagrams_dropped(self) -> int:
        """Measurements lost because no driver pulled them (:class:`common.outbox.Outbox`)."""
        return self._outbox.dropped

    @property
    def sampling_slot(self) -> bool:
        """Whether the current slot starts a sensing period (slot = kN)."""
        return self.slot % self.N == 0

    # -- the slot, in its parts ---------------------------------------------------
    def sample(self, now_ns: int) -> None:
        """Sensing at kNT: y_k, the trigger (13) and, if it fires, the measurement (to
        :meth:`datagrams_to_send`, due at ``now_ns``). Nothing at a slot that does not start
        a sensing period.

        Parameters
        ----------
        now_ns : int
            The time now (the sensing instant), ns on the node's clock.
        """
        if not self.sampling_slot:
            return
        k = self.slot // self.N
        self.k_sampled = k
        y = self.plant.measure()
        # Until the first control packet arrives every sample is sent (bootstrap), and
        # while the newest is trigger.refresh_age periods old (lost or late packets).
        newest = self.buffer.newest_kp
        stale = self.refresh_age > 0 and newest is not None and k - newest >= self.refresh_age
        force = newest is None or stale or self.time_triggered
        send = self.trigger.decide(k, y, force=force)
        seq = None
        data = None
        if send:
            seq = self.seq
            self.seq += 1
            # The log tells the base station which packets were played since the
            # last sample it is known to have answered (see docs/design.md).
            since = max(self.ack, 0) * self.N
            msg = Measurement(
                robot=self.robot,
                seq=seq,
                k=k,
                t_ns=now_ns,
                w=(float(y[0]), float(y[1])),
                ack=self.ack,
                # The report covers the slots before this instant only, whether the
                # shell acted first (wall clock) or not (virtual time): the same bytes.
                log=self.buffer.report_log(since, before_slot=self.slot),
                dry_slots=self.buffer.dry_slots - int(bool(self._acted and self._acted.dry)),
                epoch=self.epoch,
            )
            data = encode(msg)
            if self.auth is not None:
                data = self.auth.seal(data)
            self._send_time[k] = now_ns
            self.stats.sent += 1
        self._events.push(
            SampleTaken(k, self.slot_time(self.slot), (float(y[0]), float(y[1])), send, seq)
        )
        if data is not None:
            self._outbox.push(data, BASE, now_ns)
            self._events.push(MeasurementSent(now_ns, k, seq, len(data)))

    def actuate(self, now_ns: int) -> None:
        """Play this slot's action under ZOH and advance the plant one T.

        Parameters
        ----------
        now_ns : int
            The time now (the slot's instant), ns on the node's clock.
        """
        self.act(now_ns)
        self.advance()

    def act(self, now_ns: int) -> None:
        """The actuation instant: choose this slot's action from the buffer and report it
        (a :class:`common.events.SlotPlayed`).

        The plant keeps its state at the slot start until :meth:`advance`, so a shell may
        act first (the time-critical part) and take the sample of this instant after.

        Parameters
        ----------
        now_ns : int
            The time now (the slot's instant), ns on the node's clock.
        """
        if self._acted is not None:
            raise RuntimeError(f"slot {self.slot} already acted; call advance() first")
        applied = self.buffer.act(self.slot)
        buf = self.buffer
        wd_events = self.watchdog.events
        n_wd = len(wd_events)
        safe = self.watchdog.apply(
            buf.actions, buf.kp, self.slot, self.slot_time(self.slot), buf.dry_policy
        )
        if safe.scale < 1.0:
            applied = replace(applied, u=safe.u, scale=safe.scale, safe=True)
        truth = self.plant.sample()
        if self._t_start_ns is None and applied.kp is not None:
            self._t_start_ns = self.slot_time(self.slot)
        depth = 0
        if applied.kp is not None and buf.actions is not None and applied.entry is not None:
            depth = max(0, buf.actions.shape[0] - 1 - applied.entry)
        rec = SlotPlayed(
            slot=self.slot,
            t_ns=self.slot_time(self.slot),
            now_ns=now_ns,
            u=(float(applied.u[0]), float(applied.u[1])),
            kp=applied.kp,
            entry=applied.entry,
            dry=applied.dry,
            w=(float(truth.w[0]), float(truth.w[1])),
            d=truth.d,
            pose=truth.pose,
            safe_stop=applied.safe,
            buffer_depth=depth,
        )
        events = self._events
        for ev in wd_events[n_wd:]:
            events.push(ev)
        events.push(rec)
        self._acted = applied

    def advance(self) -> None:
        """Hold the chosen action over T: step the plant to the next slot."""
        if self._acted is None:
            raise RuntimeError(f"slot {self.slot}: act() before advance()")
        self.plant.step(self._acted.u, self._acted.scale)
        self._acted = None
        self.slot += 1

    def handle_timer(self, now_ns: int) -> None:
        """The slot of :meth:`get_timer` is due: :meth:`sample` then :meth:`actuate` (the
        measurement, if one is sent, goes to :meth:`datagrams_to_send`).

        Parameters
        ----------
        now_ns : int
            The time of the call (ns, the node's clock), at or after the deadline.
        """
        self.sample(now_ns)
        self.actuate(now_ns)

    def receive_datagram(self, data: bytes, now_ns: int, source: str | None = None) -> None:
        """A control packet of hN actions arrived: buffer it unless stale or implausible,
        and measure the round-trip delay (1).

        What became of it is an event: a :class:`common.events.Refused` when undecodable or
        implausible (its reason), else a :class:`common.events.ControlReceived` with the
        outcome (``buffered``, or ``stale``, ``expired``, ``outdated`` beside a Refused).

        Parameters
        ----------
        data : bytes
            The datagram.
        now_ns : int
            Its arrival (ns, the node's clock).
        source : str or None
            Unused: the node has one source (the base station, through the network).
        """
        msg = self.decoder.decode(data, now_ns)
        if msg is None:
            self._events.push(Refused(now_ns, self.decoder.last_rejected or "malformed"))
            return
        assert isinstance(msg, ControlPacket)
        self.stats.control_received += 1
        # A packet computed for an earlier boot of this node (its k counts another run's
        # samples) must never play: the base station answers the new epoch from a fresh state.
        if msg.sensor_epoch < self.epoch:
            self.stats.control_old_epoch += 1
            self._refuse(SensorRefusal.CONTROL_OLD_EPOCH, now_ns, f"packet for sensor epoch "
                         f"{msg.sensor_epoch} < {self.epoch}")
            return
        # A packet can only answer a sample already taken (of this epoch), and must have this
        # loop's shape (hN actions, N per period); a forged kp far ahead would otherwise lock
        # out every real packet as stale.
        if (msg.sensor_epoch != self.epoch or msg.k > self.k_sampled or msg.N != self.N
                or len(msg.u) != self.L):
            self.stats.control_implausible += 1
            self._refuse(SensorRefusal.CONTROL_IMPLAUSIBLE, now_ns, f"packet for sample "
                         f"{msg.k} (taken: {self.k_sampled}), N {msg.N}, {len(msg.u)} actions")
            return
        actions = msg.array()
        # The base station clips every plan to the motor supply (u_max): a voltage beyond it
        # (a corrupted datagram with --insecure, a float field sent as a huge int) is not a
        # plan, and none of it plays; clipping it would drive the robot at full voltage.
        if float(np.max(np.abs(actions))) > self.buffer.u_max * (1 + 1e-9):
            self.stats.control_implausible += 1
            self._refuse(SensorRefusal.CONTROL_IMPLAUSIBLE, now_ns, f"packet for sample "
                         f"{msg.k} with a voltage beyond u_max")
            return
        self.stats.round_trips += 1
        if now_ns - self.slot_time(msg.k * self.N) > self.N * self.T_ns:
            self.stats.late_round_trips += 1
        # The slot the packet would start playing at (one that arrives between act() and
        # advance() is for the next slot).
        next_slot = self.slot + (1 if self._acted is not None else 0)
        if self.watchdog.rule.stop_when_dry and msg.k * self.N + self.L <= next_slot:
            # Its whole plan is in the past: not a command (the watchdog would stop at once).
            self.stats.control_expired += 1
            self._refuse(SensorRefusal.CONTROL_EXPIRED, now_ns, f"packet for sample {msg.k} "
                         f"at slot {next_slot}")
            self._received(now_ns, msg, ControlOutcome.EXPIRED)
            return
        stop = self.watchdog.stopped_at
        if stop is not None and msg.k * self.N < stop:
            # The watchdog has stopped the robot since this packet's sample: its plan was made
            # for a robot still driven by the packet before it (the station could not know of
            # the stop), so its actions, from the slot it has reached, do not fit a braked
            # robot (after a stall, a jump to full voltage). Only a plan answering a sample
            # taken since the stop began plays.
            self.stats.control_outdated += 1
            self._refuse(SensorRefusal.CONTROL_OUTDATED, now_ns, f"packet for sample {msg.k}, "
                         f"the watchdog stopped the robot at slot {stop}")
            self._received(now_ns, msg, ControlOutcome.OUTDATED)
            return
        if not self.buffer.offer(msg.k, actions):
            self.stats.control_stale += 1
            # Not logged: a stale packet is routine (reordering, a duplicate).
            self._events.push(
                Refused(now_ns, SensorRefusal.CONTROL_STALE, f"packet for sample {msg.k}")
            )
            self._received(now_ns, msg, ControlOutcome.STALE)
            return
        # Only a packet the buffer took is fresh: it restarts the watchdog's timer.
        self.watchdog.feed(next_slot, now_ns)
        self.ack = max(self.ack, msg.k)
        self._received(now_ns, msg, ControlOutcome.BUFFERED)
        # Round-trip delay (1), measured on the node's own clock (section 2.1).
        t_sent = self._send_time.pop(msg.k, None)
        if t_sent is not None:
            self.stats.rtt_ns.append(now_ns - t_sent)
            self._events.push(RoundTrip(now_ns, msg.k, now_ns - t_sent))
        for old in [k for k in self._send_time if k < msg.k]:
            del self._send_time[old]

    def refused(self) -> dict[str, int]:
        """Every datagram or control packet refused so far, by reason: the decoder's
        (malformed, MAC, replay) and the node's own (``control_implausible``,
        ``control_old_epoch``, ``control_expired``, ``control_outdated``, ``control_stale``).

        Returns
        -------
        dict of str to int
            Reason -> count (every reason, zeros included).
        """
        out = {r: n for r, n in self.decoder.rejected.items() if n}
        st = self.stats
        out.update(control_implausible=st.control_implausible,
                   control_old_epoch=st.control_old_epoch,
                   control_expired=st.control_expired, control_outdated=st.control_outdated,
                   control_stale=st.control_stale)
        return out

    @property
    def t_start_ns(self) -> int | None:
        """When the first control action was applied: the start of the mission."""
        return self._t_start_ns

    def truth(self) -> tuple[float, float, float]:
        """The robot's true pose (x, y, theta) from the kinematics (22)-(25).

        Returns
        -------
        tuple of float
            x (m), y (m), theta (rad).
        """
        return self.plant.x, self.plant.y, self.plant.theta
