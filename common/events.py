"""The typed events of the cores: what each sans-IO core says happened, in the aioquic style.

Every core (:class:`sensor_node.node.SensorNode`, :class:`base_station.station.BaseStation`,
:class:`netem.engine.NetemEngine` and its :class:`netem.link.Link`) has one contract:
:class:`common.core.Core`: datagrams and timers go in with the time
(``receive_datagram(data, now_ns, source)``, ``handle_timer(now_ns)``), datagrams and the
next deadline are pulled (``datagrams_to_send(now_ns)``, ``get_timer()``), and what
happened comes out as the events of this module, pulled with ``next_event()`` (None when
there is none) after each call. The shells (the wall-clock
processes, the netem service), the CSV traces, the Rerun sink and the virtual runner all read
the same events; none polls a core's lists or diffs its counters.

Events are frozen dataclasses named after what happened. A core keeps at most
:data:`EVENT_QUEUE_LEN` events not yet pulled (the oldest go first and are counted in its
``events_dropped``): a shell that never pulls cannot make a core grow.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import StrEnum
from typing import ClassVar, Generic, Literal, TypeVar

import numpy as np

from common.core import Event

__all__ = [
    "EVENT_QUEUE_LEN",
    "Event",
    "ControlOutcome",
    "ControlReceived",
    "ControlSent",
    "DHatFinal",
    "DHatRevised",
    "DropReason",
    "EventQueue",
    "EventSource",
    "InputsRebuilt",
    "MeasurementSent",
    "MissionRestarted",
    "OdometryRecorded",
    "Oversize",
    "PacketFate",
    "PacketReleased",
    "Refused",
    "RoundTrip",
    "SafeStop",
    "SampleTaken",
    "SensorRefusal",
    "SlotPlayed",
    "StationRefusal",
    "StationStep",
    "WatchdogKind",
    "WatchdogReason",
]

#: Events a core keeps until they are pulled (a slot makes at most a handful).
EVENT_QUEUE_LEN = 4096

E = TypeVar("E")


class EventQueue(Generic[E]):
    """A core's events not yet pulled, oldest first, at most ``maxlen`` of them."""

    __slots__ = ("_q", "maxlen", "dropped")

    def __init__(self, maxlen: int = EVENT_QUEUE_LEN) -> None:
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self._q: deque[E] = deque()
        self.maxlen = maxlen
        self.dropped = 0  # events lost because nobody pulled them

    def push(self, ev: E) -> None:
        """A new event; the oldest is dropped (and counted) when the queue is full.

        Parameters
        ----------
        ev : Event
            The event.
        """
        q = self._q
        if len(q) >= self.maxlen:
            q.popleft()
            self.dropped += 1
        q.append(ev)

    def pop(self) -> E | None:
        """The oldest event, or None.

        Returns
        -------
        Event or None
            The oldest event, or None when the queue is empty.
        """
        return self._q.popleft() if self._q else None

    def __len__(self) -> int:
        return len(self._q)


class EventSource(Generic[E]):
    """The event half of a core's contract, shared by the three cores: the core pushes to
    ``self._events`` (an :class:`EventQueue` it makes in its constructor), a shell or the
    virtual runner pulls with :meth:`next_event`."""

    _events: EventQueue[E]

    def next_event(self) -> E | None:
        """The oldest event not yet pulled (:mod:`common.events`), or None.

        Returns
        -------
        Event or None
            The oldest pending event, or None when there is none.
        """
        return self._events.pop()

    @property
    def events_dropped(self) -> int:
        """Events lost because the queue filled before anyone pulled them."""
        return self._events.dropped


# -- the closed sets of states and reasons (a StrEnum: its members are the strings the CSV,
# JSON and logs always spelled, so every file format stays as it was) -----------------------


class ControlOutcome(StrEnum):
    """What became of a plausible control packet at the actuator (:class:`ControlReceived`)."""

    BUFFERED = "buffered"  # it plays from the next slot
    STALE = "stale"  # a newer one is in the buffer
    EXPIRED = "expired"  # its whole plan is already in the past
    OUTDATED = "outdated"  # made before the watchdog's current stop


class WatchdogKind(StrEnum):
    """A change of the actuator's safety watchdog (:class:`SafeStop`)."""

    STOP = "stop"
    RESUME = "resume"


class WatchdogReason(StrEnum):
    """Why the watchdog changed: a stop's limit, or a resume's fresh packet."""

    OPEN_LOOP = "open_loop"  # no fresh packet for safety.max_open_loop
    DRY = "dry"  # the buffer ran dry first (packet-based control)
    FRESH_PACKET = "fresh_packet"  # a resume


class SensorRefusal(StrEnum):
    """The sensor node's own reasons to refuse a decoded control packet (:class:`Refused`;
    the decoder's are :data:`common.wire.REASONS` and :data:`common.auth.AUTH_REASONS`)."""

    CONTROL_IMPLAUSIBLE = "control_implausible"  # a sample not taken yet, or the wrong shape
    CONTROL_OLD_EPOCH = "control_old_epoch"  # answers a sample of an earlier boot
    CONTROL_EXPIRED = "control_expired"  # its whole plan is already in the past
    CONTROL_OUTDATED = "control_outdated"  # answers a sample before the watchdog's stop
    CONTROL_STALE = "control_stale"  # a newer packet is in the buffer


class StationRefusal(StrEnum):
    """The base station's own reasons to refuse a decoded measurement (:class:`Refused`)."""

    IMPLAUSIBLE = "implausible"  # its k or its speeds cannot be a real sample
    OLD_EPOCH = "old_epoch"  # sent by an earlier boot of the sensor node
    STALE = "stale"  # older than what is committed and than the history
    SUPERSEDED = "superseded"  # behind a newer one in a backlog


# -- the sensor node ------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SlotPlayed(Event):
    """A fast slot at the actuator: the action played under ZOH and the plant's truth.

    Attributes
    ----------
    slot : int
        The fast slot s (slot kN starts sensing period k).
    t_ns : int
        Its nominal time ``t0 + s T`` on the node's clock (ns).
    now_ns : int
        When the shell actually played it (``now_ns - t_ns`` is the actuation lateness).
    u : tuple of float
        The voltages played (right, left), after the watchdog.
    kp : int or None
        The sample index of the packet played (None before the first packet).
    entry : int or None
        The entry of that packet played at this slot.
    dry : bool
        The packet had no entry left for this slot (the dry policy played).
    w : tuple of float
        The true wheel speeds (right, left) at the slot start, rad/s.
    d : float
        The true input disturbance at the slot, V.
    pose : tuple of float
        The true pose (x, y, theta) at the slot start, m and rad.
    safe_stop : bool
        The safety watchdog held the actuator (ramping down or braked).
    buffer_depth : int
        Entries of the packet in force still to play after this slot (0 when dry).
    """

    slot: int
    t_ns: int
    now_ns: int
    u: tuple[float, float]
    kp: int | None
    entry: int | None
    dry: bool
    w: tuple[float, float]
    d: float
    pose: tuple[float, float, float]
    safe_stop: bool = False
    buffer_depth: int = 0

    #: Not a column of ``sensor_slots.csv`` (the trace format predates it).
    CSV_SKIP: ClassVar[tuple[str, ...]] = ("buffer_depth",)


@dataclass(frozen=True, slots=True)
class SampleTaken(Event):
    """A sample y_k at kNT and the sensor trigger's (13) decision.

    Attributes
    ----------
    k : int
        The sample index.
    t_ns : int
        Its nominal time ``t0 + k N T`` (ns, the node's clock).
    y : tuple of float
        The measured wheel speeds (right, left), rad/s.
    sent : bool
        The trigger sent it (a :class:`MeasurementSent` follows).
    seq : int or None
        The measurement's sequence number when sent.
    """

    k: int
    t_ns: int
    y: tuple[float, float]
    sent: bool
    seq: int | None


@dataclass(frozen=True, slots=True)
class MeasurementSent(Event):
    """A measurement datagram left the sensor node (the caller sends the bytes).

    Attributes
    ----------
    t_ns : int
        The sampling instant it was sent at (ns, the node's clock).
    k : int
        The sample it carries.
    seq : int
        Its sequence number.
    size : int
        Its length on the wire, bytes (sealed when authenticated).
    """

    t_ns: int
    k: int
    seq: int
    size: int


@dataclass(frozen=True, slots=True)
class ControlReceived(Event):
    """A plausible control packet reached the actuator, and what became of it.

    Attributes
    ----------
    t_ns : int
        Its arrival (ns, the node's clock).
    k : int
        The sample it answers.
    seq : int
        The base station's sequence number.
    outcome : ControlOutcome
        ``"buffered"`` (it plays from the next slot), ``"stale"`` (a newer one is in the
        buffer), ``"expired"`` (its whole plan is past) or ``"outdated"`` (made before the
        watchdog's current stop).
    """

    t_ns: int
    k: int
    seq: int
    outcome: ControlOutcome

    @property
    def played(self) -> bool:
        """Whether the buffer took it."""
        return self.outcome is ControlOutcome.BUFFERED


@dataclass(frozen=True, slots=True)
class RoundTrip(Event):
    """A round-trip delay (1): sample k sent, the packet answering it buffered.

    Attributes
    ----------
    t_ns : int
        When the answer arrived (ns, the node's clock).
    k : int
        The sample.
    rtt_ns : int
        The round-trip delay, ns.
    """

    t_ns: int
    k: int
    rtt_ns: int


@dataclass(frozen=True, slots=True)
class SafeStop(Event):
    """The actuator's safety watchdog took over or handed back.

    Attributes
    ----------
    t_ns : int
        The slot's nominal time (ns, the node's clock).
    slot : int
        The fast slot.
    kind : WatchdogKind
        ``"stop"`` or ``"resume"``.
    reason : WatchdogReason
        ``"open_loop"`` or ``"dry"`` for a stop, ``"fresh_packet"`` for a resume.
    fresh_ns : int or None
        When the last fresh packet before it arrived (ns, the node's clock); None before
        the first.
    """

    t_ns: int
    slot: int
    kind: WatchdogKind
    reason: WatchdogReason
    fresh_ns: int | None = None


# -- both endpoints -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Refused(Event):
    """A datagram or a message refused, with its reason (the same reasons ``refused()``
    counts: the decoder's ``malformed``, ``bad_mac``, ``replay`` ..., the node's
    ``control_*``, the station's ``implausible``, ``old_epoch``, ``stale``, ``superseded``).

    Attributes
    ----------
    t_ns : int
        When (ns, the caller's clock).
    reason : str
        The reason code: one of :data:`common.wire.REASONS`, :data:`common.auth.AUTH_REASONS`
        or ``"malformed"`` (the decoder's), a :class:`SensorRefusal` or a
        :class:`StationRefusal` (the cores' own; each a ``str``).
    detail : str
        What was refused, for a person (may be empty).
    """

    t_ns: int
    reason: str
    detail: str = ""


# -- the base station -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StationStep(Event):
    """A measurement processed by the base station (steps 1-6 of base_station/station.py).

    Attributes
    ----------
    k : int
        The sample index.
    t_ns : int
        Its arrival (ns, the station's clock).
    m : int
        The multiplicity (16) since the last committed sample.
    y : tuple of float
        The measured wheel speeds.
    y_hat : tuple of float
        The estimated wheel speeds at k.
    d_hat : float
        The estimated disturbance at kN, V.
    pose : tuple of float
        The committed odometry pose (x, y, theta).
    target : tuple of float
        Pure Pursuit's look-ahead point (NaN after the path end).
    y_ref : tuple of float
        The reference wheel speeds.
    u_first : tuple of float
        The plan's first action.
    sent : bool
        The controller trigger (15) sent the plan (a :class:`ControlSent` follows).
    input_gap : bool
        Some of the actuator's inputs over the gap could not be rebuilt.
    done : bool
        The path end is reached.
    epoch : int
        The sensor node's boot epoch of sample k.
    """

    k: int
    t_ns: int
    m: int
    y: tuple[float, float]
    y_hat: tuple[float, float]
    d_hat: float
    pose: tuple[float, float, float]
    target: tuple[float, float]
    y_ref: tuple[float, float]
    u_first: tuple[float, float]
    sent: bool
    input_gap: bool
    done: bool
    epoch: int = 0


@dataclass(frozen=True, slots=True)
class ControlSent(Event):
    """A control packet of hN actions left the base station (the caller sends the bytes).

    Attributes
    ----------
    t_ns : int
        The arrival time of the measurement it answers (ns, the station's clock).
    k : int
        The sample it answers.
    seq : int
        Its sequence number.
    size : int
        Its length on the wire, bytes.
    """

    t_ns: int
    k: int
    seq: int
    size: int


@dataclass(frozen=True, slots=True)
class OdometryRecorded(Event):
    """The odometry pose (31)-(34) at sample k, committed or replayed over a gap; a later one
    for the same k (a late measurement re-run, section "Degradation past NT") replaces it.

    Attributes
    ----------
    k : int
        The sample index.
    pose : tuple of float
        (x, y, theta), m and rad.
    """

    k: int
    pose: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class DHatFinal(Event):
    """The disturbance estimate (21) at a fast slot is final.

    Attributes
    ----------
    slot : int
        The fast slot.
    d_hat : float
        The estimate, V.
    """

    slot: int
    d_hat: float


@dataclass(frozen=True, slots=True)
class DHatRevised(Event):
    """A late measurement's re-run (section "Degradation past NT") changed the disturbance
    estimate of a slot already reported by a :class:`DHatFinal`: this value replaces it.

    Attributes
    ----------
    slot : int
        The fast slot.
    d_hat : float
        The estimate, V.
    """

    slot: int
    d_hat: float


@dataclass(frozen=True, slots=True)
class InputsRebuilt(Event):
    """The station rebuilt what the actuator played over a gap (step 2).

    Attributes
    ----------
    first_slot : int
        The first fast slot of the gap.
    inputs : numpy.ndarray
        The inputs (slots x 2), V; read-only by convention.
    gap : bool
        Some slot's packet was unknown (the station's best guess played there).
    """

    first_slot: int
    inputs: np.ndarray
    gap: bool


@dataclass(frozen=True, slots=True)
class MissionRestarted(Event):
    """A new sensor boot epoch: the station restarted the mission from a fresh state.

    Attributes
    ----------
    t_ns : int
        The arrival of the measurement of the new epoch.
    sensor_epoch : int
        The epoch now served.
    """

    t_ns: int
    sensor_epoch: int


# -- netem ----------------------------------------------------------------------------------

#: Why a link dropped a datagram: the Bernoulli loss of eqs. (3)-(4), the Gilbert-Elliott
#: burst loss, or the rate stage's full queue (a tail drop).
DropReason = Literal["loss", "burst", "queue"]


@dataclass(frozen=True, slots=True)
class PacketFate(Event):
    """The fate of one datagram on one link, decided when it arrives.

    Attributes
    ----------
    direction : str
        The link (``"sc"``, ``"ca"``, or a named one).
    seq : int
        Its index on that link.
    t_in_ns : int
        Its arrival.
    t_out_ns : int or None
        The scheduled release (a shell may replace it with the actual send time); None
        when dropped.
    delay_ns : int or None
        The sampled delay (eq. (2), or the delay trace); None when dropped.
    dropped : bool
        Lost (eqs. (3)-(4), the burst loss, or the rate stage's tail drop).
    duplicate : bool
        The extra copy a duplication made (the original's seq and arrival, its own delay).
    drop_reason : DropReason or None
        Why it was dropped (None when it was not).
    queue_ns : int
        Its time in the rate stage, waiting and serialised (``t_out_ns = t_in_ns + delay_ns
        + queue_ns``); 0 without a rate limit.
    """

    direction: str
    seq: int
    t_in_ns: int
    t_out_ns: int | None
    delay_ns: int | None
    dropped: bool
    duplicate: bool = False
    drop_reason: DropReason | None = None
    queue_ns: int = 0


@dataclass(frozen=True, slots=True)
class PacketReleased(Event):
    """A datagram left its link (the caller sends the bytes the call returned).

    Attributes
    ----------
    fate : PacketFate
        Its fate, as decided at arrival.
    t_ns : int
        The ``now_ns`` of the release call.
    """

    fate: PacketFate
    t_ns: int


@dataclass(frozen=True, slots=True)
class Oversize(Event):
    """A datagram longer than :data:`common.limits.MAX_DATAGRAM` never reached its link.

    Attributes
    ----------
    direction : str
        The link it was for.
    t_ns : int
        Its arrival.
    size : int
        Its length, bytes.
    """

    direction: str
    t_ns: int
    size: int
