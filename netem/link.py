"""One direction of the emulated WSN (seed paper, section 2.1), sans-IO.

A :class:`Link` passes each datagram through its impairment stages (:mod:`netem.stages`): the
Bernoulli dropout of eqs. (3)-(4), the delay of eq. (2), and, beyond the paper, Gilbert-Elliott
burst loss (:mod:`netem.gemodel`), duplication (:mod:`netem.duplicate`), trace-driven delay
(:mod:`netem.delay_trace`) and a rate limit with a finite queue (tc netem's ``rate`` and
``limit``). It is a :class:`common.core.Core`: the caller passes a datagram in with its
arrival time (:meth:`Link.receive_datagram`), asks :meth:`Link.get_timer` when the next release
is due and pulls the released datagrams with :meth:`Link.datagrams_to_send`; what became of
each datagram comes out as events (:meth:`Link.next_event`: a
:class:`~common.events.PacketFate` at arrival, a :class:`~common.events.PacketReleased` when
it leaves). It never reads a clock, sleeps or touches a socket. The virtual-time simulator
and the wall-clock proxy are thin shells around it.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Collection
from typing import Any

import numpy as np

from common.events import EventQueue, EventSource, PacketFate, PacketReleased
from common.link_params import LinkParamError, LinkParams
from netem.delay import ShiftedExponentialDelay
from netem.delay_trace import TraceDelay
from netem.duplicate import Duplication
from netem.gemodel import GilbertElliottLoss
from netem.link_model import PaperLinkModel
from netem.loss import BernoulliLoss
from netem.stages import (
    ORDER,
    PAPER_FIELDS,
    BurstLossStage,
    Commit,
    DelayStage,
    DuplicateStage,
    LossStage,
    Stage,
    Transit,
)

__all__ = ["PacketFate", "Link", "LinkEvent", "PaperLinkModel", "link_for", "link_from_params"]

#: The events a :class:`Link` emits.
LinkEvent = PacketFate | PacketReleased


def link_for(model: Any, direction: str, seed: int, stream: int = 0,  # noqa: ANN401
             **kwargs: Any) -> Link:
    """The :class:`Link` of one direction whose delay and loss are ``model`` (a
    :class:`common.plugins.LinkModel`); the paper's keeps its live-reconfigurable parts.

    Parameters
    ----------
    model : common.plugins.LinkModel
        The delay and loss law.
    direction : str
        The link's direction (``sc``, ``ca``).
    seed : int
        The run's seed.
    stream : int
        Which of the seed's streams (two links of one seed draw apart).
    **kwargs : Any
        The other :class:`Link` arguments.

    Returns
    -------
    Link
        The link.
    """
    if isinstance(model, PaperLinkModel):
        return Link(direction, model.delay, model.loss, seed, stream, **kwargs)
    return Link(direction, model, model, seed, stream, **kwargs)


def link_from_params(
    params: LinkParams,
    direction: str,
    seed: int,
    stream: int = 0,
    *,
    model: Any = None,  # noqa: ANN401 - a common.plugins.LinkModel
    keep_records: bool = True,
) -> Link:
    """The :class:`Link` of one direction whose parameters are ``params`` (the one
    definition the flags, the config and netem-ctl share): eq. (2) and eqs. (3)-(4), or the
    delay and loss of ``model`` (a :class:`common.plugins.LinkModel`), with the impairments
    ``params`` turns on, each set by the stage that declares it. The delay trace is read now
    (ValueError if it cannot be).

    Parameters
    ----------
    params : LinkParams
        The link's parameters.
    direction : str
        The link's direction (``sc``, ``ca``).
    seed : int
        The run's seed.
    stream : int
        Which of the seed's streams.
    model : common.plugins.LinkModel or None
        A plug-in's delay and loss law instead of eq. (2)-(4) (None: the paper's).
    keep_records : bool
        Whether the link keeps every fate (a long run keeps none).

    Returns
    -------
    Link
        The link.
    """
    if model is None:
        model = PaperLinkModel(ShiftedExponentialDelay(params.eta, params.phi, params.cap),
                               BernoulliLoss(params.loss))
    link = link_for(model, direction, seed, stream, keep_records=keep_records)
    # The paper's fields are the model's; every other field goes through its stage.
    link.prepare(params, [n for n in LinkParams.names() if n not in PAPER_FIELDS])()
    return link


class Link(EventSource[LinkEvent]):
    """One direction of the emulated network, sans-IO (a :class:`common.core.Core`).

    A datagram received at ``now_ns`` is dropped with the probability of eqs. (3)-(4), or else
    released at ``now_ns`` + a delay sampled from eq. (2) (rounded to integer ns), so datagrams
    reorder when delays exceed their spacing (the disorder the paper avoids with tau_max < NT).

    Beyond the paper, all off by default: ``gemodel`` drops on top of the Bernoulli loss (a
    datagram is lost if either model loses it); ``duplicate`` delivers a datagram that was not
    dropped a second time, after a delay sampled independently; ``delay_trace`` replaces eq. (2)
    by a recorded delay sequence, replayed or sampled; the parameters' ``rate_kbit`` and
    ``queue_packets`` are tc netem's ``rate`` and ``limit`` (:class:`netem.stages.RateStage`,
    which says how they compose with the delay), set by :func:`link_from_params` or
    :meth:`reconfigure` like every field.

    Randomness: each stage owns its sub-streams ``SeedSequence([seed, stream, i])``
    (:mod:`netem.stages`): i = 0 for the loss, 1 for the delay (as before the impairments
    existed, so old runs reproduce exactly), 2 for the Gilbert-Elliott chain, 3 for the
    duplication decision and 4 for the copy's delay. Each datagram consumes its uniforms of
    every stream, dropped or not, whatever is enabled, so datagram k always uses the k-th
    uniforms: changing p leaves the delays unchanged, reconfiguring never shifts the streams,
    and each direction (``stream``) is independent. ``delay=None`` means zero delay;
    ``loss=None`` no loss.

    ``keep_records=False`` stops the in-memory trace (``records``) from growing in long runs;
    :meth:`stats` still works from compact counters. ``lead_ns`` (:meth:`set_lead`) releases
    each datagram that much before its scheduled time: a shell's own send cost.
    """

    def __init__(
        self,
        direction: str,
        delay: ShiftedExponentialDelay | None,
        loss: BernoulliLoss | None,
        seed: int,
        stream: int = 0,
        *,
        keep_records: bool = True,
        gemodel: GilbertElliottLoss | None = None,
        duplicate: Duplication | None = None,
        delay_trace: TraceDelay | None = None,
    ) -> None:
        if not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if not isinstance(stream, int | np.integer) or stream < 0:
            raise ValueError(f"stream must be a non-negative integer, got {stream!r}")
        self.direction: str = direction
        self.seed: int = int(seed)
        self.stream: int = int(stream)
        self.keep_records: bool = keep_records
        self.records: list[PacketFate] = []
        #: The stages in the order a datagram meets them, each off until its fields are
        #: set (netem.stages.ORDER: a new stage is one class there).
        self.stages: tuple[Stage, ...] = tuple(cls(self.seed, self.stream) for cls in ORDER)
        by_type = {type(st): st for st in self.stages}
        # The laws given here (the paper's, or a plug-in's delay and loss): the others come
        # from the parameters (link_from_params, reconfigure).
        self.loss_stage: LossStage = by_type[LossStage]  # type: ignore[assignment]
        self.burst_stage: BurstLossStage = by_type[BurstLossStage]  # type: ignore[assignment]
        self.duplicate_stage: DuplicateStage = by_type[DuplicateStage]  # type: ignore[assignment]
        self.delay_stage: DelayStage = by_type[DelayStage]  # type: ignore[assignment]
        self.loss_stage.law, self.burst_stage.law = loss, gemodel
        self.duplicate_stage.law = duplicate
        self.delay_stage.law, self.delay_stage.trace = delay, delay_trace
        self.lead_ns = 0
        self._events: EventQueue[LinkEvent] = EventQueue()
        self._heap: list[tuple[int, int, int, PacketFate, bytes]] = []
        self._outbox: list[tuple[bytes, str]] = []
        self._seq = 0
        self._delivered = 0
        self._dropped = 0
        self._reordered = 0
        self._max_release_ns: int | None = None

    # -- the laws of the stages, by their old names ------------------------------------------

    @property
    def delay(self) -> Any:  # noqa: ANN401 - ShiftedExponentialDelay or a plug-in
        """The delay law (eq. (2), a plug-in's, or None)."""
        return self.delay_stage.law

    @property
    def loss(self) -> Any:  # noqa: ANN401 - BernoulliLoss or a plug-in
        """The loss law (eqs. (3)-(4), a plug-in's, or None)."""
        return self.loss_stage.law

    @property
    def gemodel(self) -> GilbertElliottLoss | None:
        """The burst loss, or None."""
        return self.burst_stage.law

    @property
    def delay_trace(self) -> TraceDelay | None:
        """The delay trace replacing eq. (2), or None."""
        return self.delay_stage.trace

    # -- the core's contract ---------------------------------------------------------------

    def receive_datagram(self, data: bytes, now_ns: int, source: str | None = None) -> None:
        """Accept one datagram arriving at ``now_ns``. Its fate is an event at once (then
        its copy's, if duplication made one); a link has one source (``source`` unused).

        Parameters
        ----------
        data : bytes
            The datagram.
        now_ns : int
            When it arrived, ns.
        source : str or None
            Ignored (a link has one source).
        """
        now_ns = int(now_ns)
        seq = self._seq
        self._seq += 1
        batch = [Transit(seq, now_ns, len(data))]
        # Every stage sees every datagram, dropped or not, to keep its streams aligned.
        for stage in self.stages:
            stage.process(seq, batch)
        direction = self.direction
        push = self._events.push
        keep = self.records.append if self.keep_records else None
        # Released before an earlier-received datagram: ties go by seq, so not reordered
        # (nor is a copy released before its own original: both compare with the datagrams
        # received before them).
        prev = self._max_release_ns
        for t in batch:
            if t.drop_reason is not None:
                rec = PacketFate(direction, seq, now_ns, None, None, True, t.duplicate,
                                 t.drop_reason)
                self._dropped += 1
            else:
                release = now_ns + t.delay_ns + t.queue_ns
                rec = PacketFate(direction, seq, now_ns, release, t.delay_ns, False,
                                 t.duplicate, None, t.queue_ns)
                if prev is not None and release < prev:
                    self._reordered += 1
                top = self._max_release_ns
                if top is None or release > top:
                    self._max_release_ns = release
                heapq.heappush(self._heap, (release, seq, int(t.duplicate), rec, bytes(data)))
                for stage in self.stages:
                    stage.delivered(t)
            push(rec)
            if keep is not None:
                keep(rec)

    def set_lead(self, lead_ns: int) -> None:
        """Release each datagram ``lead_ns`` before its scheduled time from now on (a
        shell's own send cost, learnt by the shell).

        Parameters
        ----------
        lead_ns : int
            How early to release, ns (>= 0).
        """
        if isinstance(lead_ns, bool) or not isinstance(lead_ns, int | np.integer) \
                or lead_ns < 0:
            raise ValueError(f"lead_ns must be a non-negative integer, got {lead_ns!r}")
        self.lead_ns = int(lead_ns)

    def get_timer(self) -> int | None:
        """When the earliest pending datagram is due, less the lead (ns), or None.

        Returns
        -------
        int or None
            The deadline, ns, or None when nothing is pending.
        """
        return self._heap[0][0] - self.lead_ns if self._heap else None

    def pop_due(self, now_ns: int) -> list[tuple[PacketFate, bytes]]:
        """Take every datagram due by ``now_ns`` (plus the lead), in (release time, seq)
        order, with its fate, and report none of them: for a core that holds links and
        reports their releases itself (:class:`netem.engine.NetemEngine`). A shell calls
        :meth:`datagrams_to_send`.

        Parameters
        ----------
        now_ns : int
            The time now, ns.

        Returns
        -------
        list of tuple of (PacketFate, bytes)
            The due datagrams with their fates, in release order.
        """
        heap = self._heap
        due = now_ns + self.lead_ns
        if not heap or heap[0][0] > due:
            return []
        out = []
        while heap and heap[0][0] <= due:
            _, _, _, rec, data = heapq.heappop(heap)
            out.append((rec, data))
        self._delivered += len(out)
        return out

    def handle_timer(self, now_ns: int) -> None:
        """Release every datagram due by ``now_ns`` (plus the lead), in (release time, seq)
        order, into what :meth:`datagrams_to_send` returns; each is a
        :class:`~common.events.PacketReleased` event.

        Parameters
        ----------
        now_ns : int
            The time now, ns.
        """
        due = self.pop_due(now_ns)
        if due:
            push, out, direction = self._events.push, self._outbox, self.direction
            for rec, data in due:
                out.append((data, direction))
                push(PacketReleased(rec, now_ns))

    def datagrams_to_send(self, now_ns: int) -> list[tuple[bytes, str]]:
        """The datagrams due by ``now_ns`` (plus the lead), as ``(data, direction)``, in
        release order (:meth:`handle_timer` first).

        Parameters
        ----------
        now_ns : int
            The time now, ns.

        Returns
        -------
        list of tuple of (bytes, str)
            The datagrams and the link's direction, in release order.
        """
        self.handle_timer(now_ns)
        out, self._outbox = self._outbox, []
        return out

    def pending(self) -> list[tuple[PacketFate, bytes]]:
        """The datagrams not yet released, in release order (for shutdown accounting).

        Returns
        -------
        list of tuple of (PacketFate, bytes)
            The datagrams still held, with their fates.
        """
        return [(rec, data) for _, _, _, rec, data in sorted(self._heap)]

    @property
    def received(self) -> int:
        """The datagrams handed to the link so far (the next one's seq)."""
        return self._seq

    # -- reconfiguration -------------------------------------------------------------------

    def params(self) -> LinkParams:
        """The current parameters (a plug-in's delay and loss as the defaults).

        Returns
        -------
        LinkParams
            The link's parameters now.
        """
        return LinkParams.from_json(self.config())

    def prepare(self, params: LinkParams, changed: Collection[str]) -> Commit:
        """Validate setting the fields ``changed`` to their values in ``params`` (a
        :class:`LinkParams`, so validated as a whole), each by the stage that declares it;
        ValueError and nothing changed if any stage refuses. The returned call applies
        them all: the engine prepares every target link before it changes any.

        Parameters
        ----------
        params : LinkParams
            The parameters after the change.
        changed : collection of str
            The fields that change.

        Returns
        -------
        Commit
            What applies the change (nothing has changed before it is called).
        """
        changed = set(changed)
        # The stages' declarations are the dispatch: a field no stage declares is refused
        # here, never validated and then silently not applied.
        unknown = changed.difference(*(s.FIELDS for s in self.stages))
        if unknown:
            raise ValueError(f"{self.direction}: no stage of this link takes "
                             f"{sorted(unknown)}")
        commits = [stage.prepare(params, changed & set(stage.FIELDS), self.direction)
                   for stage in self.stages if changed & set(stage.FIELDS)]

        def commit() -> None:
            for c in commits:
                c()
        return commit

    def reconfigure(self, **changes: Any) -> None:  # noqa: ANN401
        """Change the fields ``changes`` (:class:`LinkParams` names and values) live;
        datagrams already received keep their fate. ``None`` turns an optional part off
        (``cap=None`` removes the cap, ``gemodel=None`` the burst loss, ``delay_trace=None``
        the trace). A changed ``gemodel`` keeps the chain's current state; a datagram ``k``
        still uses its ``k``-th uniforms. Validation happens before anything changes, so a
        bad value leaves the link as it was (ValueError).

        Parameters
        ----------
        **changes : Any
            :class:`LinkParams` field names and their new values.
        """
        try:
            new = self.params().changed(**changes)
        except TypeError:
            raise ValueError(f"{self.direction}: not link parameters: "
                             f"{sorted(set(changes) - set(LinkParams.names()))}") from None
        except LinkParamError as e:
            raise ValueError(f"{self.direction}: {e}") from None
        self.prepare(new, changes)()

    # -- reporting --------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters and the sampled-delay summary (ms) of the datagrams not dropped.

        ``received`` counts datagrams handed to the link, ``sent``/``delivered`` those released
        so far (copies included), ``dropped`` those lost (``burst_dropped`` of them by the
        Gilbert-Elliott model, ``queue_dropped`` by the rate stage's full queue),
        ``duplicated`` the copies made, ``reordered`` those released before a datagram
        received earlier; each stage adds its own (:meth:`netem.stages.Stage.stats`).

        Returns
        -------
        dict
            The counters and the delay summary.
        """
        received = self._seq
        out: dict[str, Any] = {
            "direction": self.direction,
            "received": received,
            "sent": self._delivered,
            "delivered": self._delivered,
            "dropped": self._dropped,
            "loss_rate": (self._dropped / received) if received else math.nan,
            "reordered": self._reordered,
            "pending": len(self._heap),
            "config": self.config(),
        }
        for stage in self.stages:
            out.update(stage.stats())
        return out

    def config(self) -> dict[str, Any]:
        """The current parameters (seconds, probabilities, kbit/s; the trace's file), by
        :class:`LinkParams` name; a plug-in's delay and loss as ``model``.

        Returns
        -------
        dict
            Field name -> value, JSON-ready.
        """
        vals: dict[str, Any] = {}
        for stage in self.stages:
            vals.update(stage.config())
        ids = {"seed": self.seed, "stream": self.stream}
        if self.delay_stage.plugged or self.loss_stage.plugged:
            head: dict[str, Any] = {"model": repr(self.delay_stage.law), **ids}
        else:
            head = {n: vals[n] for n in LinkParams.names() if n in PAPER_FIELDS}
            head.update(ids)
        return {**head, **{n: vals[n] for n in LinkParams.names() if n not in PAPER_FIELDS}}
