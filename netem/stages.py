"""The impairment stages of a link: each one law of what a network does to a datagram.

A :class:`netem.link.Link` passes every datagram through its stages in a fixed order
(:data:`ORDER`): the Bernoulli loss of eqs. (3)-(4), the Gilbert-Elliott burst loss,
duplication, the delay (eq. (2) or a delay trace), then the rate limit with its finite queue
(tc netem's ``rate`` and ``limit``: after the delay, in arrival order; see
:class:`RateStage`). Each stage owns its :class:`common.link_params.LinkParams` fields
(:attr:`Stage.FIELDS`: the link hands each change of a field to the stage that declares it),
its random sub-streams ``SeedSequence([seed, stream, i])`` (:attr:`Stage.SUBSTREAMS`, drawn
in blocks, datagram ``k`` always using the ``k``-th uniforms, dropped or not), its
reconfiguration (:meth:`Stage.prepare`) and its statistics (:meth:`Stage.stats`). A datagram
is a :class:`Transit` while it passes. Nothing here reads a clock (docs/design.md, "A link
is a pipeline of stages").
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Collection
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, ClassVar

import numpy as np

from common.events import DropReason
from common.link_params import LinkParams
from common.stats import Reservoir
from netem.delay import ShiftedExponentialDelay
from netem.delay_trace import TraceDelay
from netem.duplicate import Duplication
from netem.gemodel import GilbertElliottLoss
from netem.loss import BernoulliLoss

__all__ = [
    "BLOCK", "ORDER", "Transit", "Stage", "LossStage", "BurstLossStage", "DuplicateStage",
    "DelayStage", "RateStage", "Commit", "PAPER_FIELDS",
]

# Uniforms are drawn in blocks because a scipy call per datagram costs ~20 us; a Generator's
# block of doubles is the same sequence as single draws, so the block size is unobservable.
BLOCK = 256
#: The paper's parameters (eqs. (2)-(4)), which a plug-in link model replaces.
PAPER_FIELDS = frozenset(n for n, p in LinkParams.params().items() if p.paper)
#: A validated reconfiguration of one stage, not yet applied (see :meth:`Stage.prepare`).
Commit = Callable[[], None]


def _rng(seed: int, stream: int, sub: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, stream, sub])))


@dataclass(slots=True)
class Transit:
    """One datagram (or its copy) on its way through the stages."""

    seq: int
    t_in_ns: int
    size: int
    duplicate: bool = False
    delay_ns: int = 0
    queue_ns: int = 0
    drop_reason: DropReason | None = None


class Stage:
    """One impairment of a link (module doc): its fields, sub-streams, state and counters.

    A subclass sets :attr:`FIELDS`, :attr:`SUBSTREAMS` and :attr:`DRAWS`, maps its blocks of
    uniforms in :meth:`_map` and decides each datagram in :meth:`process`.
    """

    #: The :class:`LinkParams` fields this stage takes, and only this one.
    FIELDS: ClassVar[tuple[str, ...]] = ()
    #: The ``i`` of its sub-streams ``SeedSequence([seed, stream, i])``.
    SUBSTREAMS: ClassVar[tuple[int, ...]] = ()
    #: Uniforms drawn a datagram from each sub-stream.
    DRAWS: ClassVar[tuple[int, ...]] = ()

    def __init__(self, seed: int, stream: int) -> None:
        self._rngs = [_rng(seed, stream, i) for i in self.SUBSTREAMS]
        self._u: list[np.ndarray] = []
        self._block = -1

    def uniforms(self, k: int) -> int:
        """Make the block of datagram ``k`` current; its index in the block.

        Parameters
        ----------
        k : int
            The datagram's number on the link (0, 1, ...).

        Returns
        -------
        int
            Its row in the stage's current block of uniforms.
        """
        b = k // BLOCK
        if b != self._block:
            # Datagrams come one by one, so the next block is always the next draw.
            self._u = [rng.random(n * BLOCK) for rng, n in zip(self._rngs, self.DRAWS,
                                                                strict=True)]
            self._block = b
            self._map()
        return k - b * BLOCK

    def _map(self) -> None:
        """Map the current blocks through the current laws (after a draw or a change)."""

    def process(self, k: int, batch: list[Transit]) -> None:
        """Datagram number ``k`` (the original first in ``batch``, then any copy).

        Parameters
        ----------
        k : int
            The datagram's number on the link.
        batch : list of Transit
            The datagram and its copies in flight; a stage marks drops, adds delay or copies.
        """
        raise NotImplementedError

    def delivered(self, t: Transit) -> None:
        """``t`` left the pipeline undropped (for the statistics).

        Parameters
        ----------
        t : Transit
            The datagram, as it left the last stage.
        """

    def prepare(self, params: LinkParams, changed: Collection[str], direction: str) -> Commit:
        """Validate the change of the fields ``changed`` (this stage's own, never empty: the
        link hands each stage the fields it declares) to their values in ``params``
        (ValueError, nothing changed); the returned call applies it. A stage that declares
        fields must apply them: there is no default that would accept and ignore them.

        Parameters
        ----------
        params : LinkParams
            The link's parameters after the change.
        changed : collection of str
            This stage's fields that change.
        direction : str
            The link's direction (for the messages).

        Returns
        -------
        Commit
            What applies the change; nothing has changed before it is called.
        """
        raise NotImplementedError(f"{type(self).__name__} declares {self.FIELDS} but does not "
                                  "apply them")

    def config(self) -> dict[str, Any]:
        """This stage's fields and their current values.

        Returns
        -------
        dict
            Field name -> value, JSON-ready.
        """
        return {}

    def stats(self) -> dict[str, Any]:
        """This stage's counters.

        Returns
        -------
        dict
            Counter name -> value.
        """
        return {}


class LossStage(Stage):
    """The Bernoulli dropout of eqs. (3)-(4), or a plug-in model's ``drops`` (sub-stream 0,
    as before the impairments existed). ``law=None``: no loss."""

    FIELDS = ("loss",)
    SUBSTREAMS = (0,)
    DRAWS = (1,)

    def __init__(self, seed: int, stream: int, law: Any = None) -> None:  # noqa: ANN401
        super().__init__(seed, stream)
        self.law = law
        self._drops = np.empty(0, dtype=bool)

    @property
    def plugged(self) -> bool:
        """The law is a plug-in's (common.plugins.LinkModel), not eqs. (3)-(4)."""
        return self.law is not None and not isinstance(self.law, BernoulliLoss)

    def _map(self) -> None:
        (u,) = self._u
        self._drops = (self.law.drops(u) if self.law is not None
                       else np.zeros(u.size, dtype=bool))

    def process(self, k: int, batch: list[Transit]) -> None:
        i = self.uniforms(k)
        if self._drops[i]:
            batch[0].drop_reason = "loss"

    def prepare(self, params: LinkParams, changed: Collection[str], direction: str) -> Commit:
        if self.plugged:
            raise ValueError(_plugged(direction, self.law))
        law = BernoulliLoss(params.loss)

        def commit() -> None:
            self.law = law
            if self._u:
                self._map()
        return commit

    def config(self) -> dict[str, Any]:
        if self.plugged:
            return {}
        return {"loss": self.law.p if self.law is not None else 0.0}


class BurstLossStage(Stage):
    """Gilbert-Elliott burst loss on top of the Bernoulli loss (:mod:`netem.gemodel`; two
    uniforms a datagram, sub-stream 2). The chain moves on every datagram, whatever the
    Bernoulli loss decided; a changed model keeps the chain's state."""

    FIELDS = ("gemodel",)
    SUBSTREAMS = (2,)
    DRAWS = (2,)

    def __init__(self, seed: int, stream: int,
                 law: GilbertElliottLoss | None = None) -> None:
        super().__init__(seed, stream)
        self.law = law
        self.burst_dropped = 0

    def process(self, k: int, batch: list[Transit]) -> None:
        i = self.uniforms(k)
        ge = self.law
        if ge is not None:
            (u,) = self._u
            if ge.decide(u[2 * i], u[2 * i + 1]):
                self.burst_dropped += 1
                first = batch[0]
                if first.drop_reason is None:
                    first.drop_reason = "burst"

    def prepare(self, params: LinkParams, changed: Collection[str], direction: str) -> Commit:
        ge = None if params.gemodel is None else GilbertElliottLoss.from_params(params.gemodel)

        def commit() -> None:
            if ge is not None and self.law is not None:
                ge.bad = self.law.bad
            self.law = ge
        return commit

    def config(self) -> dict[str, Any]:
        return {"gemodel": self.law.params if self.law else None}

    def stats(self) -> dict[str, Any]:
        return {"burst_dropped": self.burst_dropped}


class DuplicateStage(Stage):
    """Duplication (:mod:`netem.duplicate`, sub-stream 3): a datagram the losses let through
    gets a copy, which the delay stage delays on its own."""

    FIELDS = ("duplicate",)
    SUBSTREAMS = (3,)
    DRAWS = (1,)

    def __init__(self, seed: int, stream: int, law: Duplication | None = None) -> None:
        super().__init__(seed, stream)
        self.law = law
        self.duplicated = 0
        self._copies = np.empty(0, dtype=bool)

    def _map(self) -> None:
        (u,) = self._u
        self._copies = (self.law.copies(u) if self.law is not None
                        else np.zeros(u.size, dtype=bool))

    def process(self, k: int, batch: list[Transit]) -> None:
        i = self.uniforms(k)
        first = batch[0]
        if first.drop_reason is None and self._copies[i]:
            batch.append(Transit(first.seq, first.t_in_ns, first.size, duplicate=True))
            self.duplicated += 1

    def prepare(self, params: LinkParams, changed: Collection[str], direction: str) -> Commit:
        law = Duplication(params.duplicate) if params.duplicate else None

        def commit() -> None:
            self.law = law
            if self._u:
                self._map()
        return commit

    def config(self) -> dict[str, Any]:
        return {"duplicate": self.law.p if self.law else 0.0}

    def stats(self) -> dict[str, Any]:
        return {"duplicated": self.duplicated}


class DelayStage(Stage):
    """The delay of each datagram and of its copy: eq. (2) (the shared sampler of
    :mod:`netem.delay`, rounded to whole ns), a plug-in's ``ppf``, or a delay trace replayed
    in order or sampled (:mod:`netem.delay_trace`). Sub-stream 1 for the datagram (as before
    the impairments existed), 4 for its copy. ``law=None``: no delay."""

    FIELDS = ("eta", "phi", "cap", "delay_trace", "delay_trace_mode")
    SUBSTREAMS = (1, 4)
    DRAWS = (1, 1)

    def __init__(self, seed: int, stream: int, law: Any = None,  # noqa: ANN401
                 trace: TraceDelay | None = None) -> None:
        super().__init__(seed, stream)
        self.law = law
        self.trace = trace
        self._delay = np.empty(0, dtype=np.int64)
        self._copy = np.empty(0, dtype=np.int64)
        # The delay summary in bounded memory (exact while a run has <= 8192 datagrams a
        # direction, the percentiles sampled past it): a day-long soak must not grow.
        self.delays_ns = Reservoir(1 << 13)

    @property
    def plugged(self) -> bool:
        """The law is a plug-in's (common.plugins.LinkModel), not eq. (2)."""
        return self.law is not None and not isinstance(self.law, ShiftedExponentialDelay)

    def _delays_for(self, u: np.ndarray) -> np.ndarray:
        tr = self.trace
        if tr is not None and tr.mode == "sample":
            return tr.sample_ns(u)
        if self.law is None:
            return np.zeros(u.size, dtype=np.int64)
        # Rounding to whole ns is the only quantisation; ints keep the release order exact.
        return np.rint(np.asarray(self.law.ppf(u)) * 1e9).astype(np.int64)

    def _map(self) -> None:
        u, u_copy = self._u
        self._delay = self._delays_for(u)
        self._copy = self._delays_for(u_copy)

    def process(self, k: int, batch: list[Transit]) -> None:
        i = self.uniforms(k)
        tr = self.trace
        replay = tr is not None and tr.mode == "replay"
        for t in batch:
            if t.drop_reason is not None:
                continue
            if replay:
                t.delay_ns = tr.next_ns()  # type: ignore[union-attr]
            else:
                t.delay_ns = int((self._copy if t.duplicate else self._delay)[i])

    def delivered(self, t: Transit) -> None:
        self.delays_ns.append(t.delay_ns)

    def prepare(self, params: LinkParams, changed: Collection[str], direction: str) -> Commit:
        mine = set(changed)
        if self.plugged and mine & PAPER_FIELDS:
            raise ValueError(_plugged(direction, self.law))
        law = self.law
        if mine & PAPER_FIELDS:
            law = ShiftedExponentialDelay(params.eta, params.phi, params.cap)
        trace, mode = self.trace, None
        if "delay_trace" in mine:
            trace = None if params.delay_trace is None else TraceDelay.from_file(
                params.delay_trace, direction, params.delay_trace_mode)
        elif "delay_trace_mode" in mine:
            if self.trace is None:
                raise ValueError(f"{direction}: no delay trace to set the mode of "
                                 "(give delay_trace too)")
            mode = params.delay_trace_mode

        def commit() -> None:
            self.law, self.trace = law, trace
            if mode is not None and trace is not None:
                trace.mode = mode
            # Re-map the current block from the same uniforms: datagram k still uses
            # uniform k.
            if self._u:
                self._map()
        return commit

    def config(self) -> dict[str, Any]:
        tr = self.trace
        out: dict[str, Any] = {}
        if not self.plugged:
            d = self.law
            out = {"eta": d.eta if d else 0.0, "phi": d.phi if d else 0.0,
                   "cap": d.cap if d else None}
        out["delay_trace"] = (tr.source or f"<{len(tr)} delays>") if tr else None
        out["delay_trace_mode"] = tr.mode if tr else None
        return out

    def stats(self) -> dict[str, Any]:
        summ = self.delays_ns.summary(1e-6)
        return {"delay_ms": {k: summ[k] for k in ("mean", "p50", "p99", "max")}}


class RateStage(Stage):
    """tc netem's ``rate`` and ``limit``: serialisation at ``rate_kbit`` after the delay, in
    arrival order, and a tail drop when the stage holds ``queue_packets`` datagrams. No
    randomness. Both off (None): every datagram passes unchanged.

    As in tc netem, a datagram enters the stage when its delay is over (``t_in + delay``)
    and leaves ``size * 8 / rate`` after the later of that instant and the previous
    datagram's departure, so datagrams leave in arrival order. ``queue_packets`` counts the
    datagrams accepted and not yet departed (in their delay or in the queue; those due at
    the arrival instant have gone), as tc's ``limit`` counts what netem holds. Both are
    decided at arrival, so a datagram's fate is still one
    :class:`common.events.PacketFate` when it arrives, in virtual time and in the proxy.

    A datagram of ``size`` bytes takes ``ceil(size * 8 / rate)`` ns (rounded up, so the
    link never sends above its rate); its ``queue_ns`` is the time from the end of its delay
    to its departure, its wait plus its own serialisation.
    """

    FIELDS = ("rate_kbit", "queue_packets")

    def __init__(self, seed: int, stream: int) -> None:
        super().__init__(seed, stream)
        self.rate_kbit: float | None = None
        self.queue_packets: int | None = None
        self._rate: Fraction | None = None
        # The departures of the datagrams accepted and not yet gone (a min-heap: without a
        # rate they leave out of order), and the latest departure (the queue's tail).
        self._held: list[int] = []
        self._tail_ns: int | None = None
        self.queue_dropped = 0
        self.held_max = 0
        self.queue_ns = Reservoir(1 << 13)

    def serialisation_ns(self, size: int) -> int:
        """``size * 8 / rate`` in whole ns, rounded up (0 without a rate).

        Parameters
        ----------
        size : int
            The datagram's size, bytes.

        Returns
        -------
        int
            Its transmission time at the rate, ns.
        """
        r = self._rate
        if r is None:
            return 0
        # size * 8 bit / (rate * 1000 bit/s) = size * 8e6 / rate ns, exactly, then the ceiling.
        return -(-size * 8_000_000 * r.denominator // r.numerator)

    def held(self, now_ns: int) -> int:
        """The datagrams accepted and not yet departed at ``now_ns`` (those due at
        ``now_ns`` have gone).

        Parameters
        ----------
        now_ns : int
            The time now, ns.

        Returns
        -------
        int
            The queue's length then, datagrams.
        """
        held = self._held
        while held and held[0] <= now_ns:
            heapq.heappop(held)
        return len(held)

    def process(self, k: int, batch: list[Transit]) -> None:
        # Forgetting the departed ones on every datagram keeps the heap to those in flight,
        # and a limit set live counts the datagrams accepted before it.
        held = self.held(batch[0].t_in_ns)
        limit = self.queue_packets
        for t in batch:
            if t.drop_reason is not None:
                continue
            if limit is not None and held >= limit:
                t.drop_reason = "queue"
                self.queue_dropped += 1
                continue
            ready = t.t_in_ns + t.delay_ns
            out = ready
            if self._rate is not None:
                tail = self._tail_ns
                out = (ready if tail is None or tail < ready else tail) + \
                    self.serialisation_ns(t.size)
            t.queue_ns = out - ready
            heapq.heappush(self._held, out)
            held += 1
            if self._tail_ns is None or out > self._tail_ns:
                self._tail_ns = out
            if held > self.held_max:
                self.held_max = held

    def delivered(self, t: Transit) -> None:
        if self._rate is not None:
            self.queue_ns.append(t.queue_ns)

    def prepare(self, params: LinkParams, changed: Collection[str], direction: str) -> Commit:
        rate = params.rate_kbit if "rate_kbit" in changed else self.rate_kbit
        limit = params.queue_packets if "queue_packets" in changed else self.queue_packets

        def commit() -> None:
            self.rate_kbit, self.queue_packets = rate, limit
            self._rate = None if rate is None else Fraction(rate)
        return commit

    def config(self) -> dict[str, Any]:
        return {"rate_kbit": self.rate_kbit, "queue_packets": self.queue_packets}

    def stats(self) -> dict[str, Any]:
        summ = self.queue_ns.summary(1e-6)
        return {"queue_dropped": self.queue_dropped, "held_max": self.held_max,
                "queue_ms": {k: summ[k] for k in ("mean", "p50", "p99", "max")}}


#: The stages of every link, in the order a datagram meets them.
ORDER: tuple[type[Stage], ...] = (LossStage, BurstLossStage, DuplicateStage, DelayStage,
                                  RateStage)


def _plugged(direction: str, model: Any) -> str:  # noqa: ANN401
    return (f"{direction}: the link model is the plug-in {model!r}: eta, phi, cap and loss "
            "cannot be set")
