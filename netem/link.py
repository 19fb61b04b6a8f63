"""One direction of the emulated WSN (seed paper, section 2.1), sans-IO.

A :class:`Link` applies the Bernoulli dropout of eqs. (3)-(4) and the delay of eq. (2) to each
datagram, and, for disorder soaks beyond the paper, Gilbert-Elliott burst loss
(:mod:`netem.gemodel`), duplication (:mod:`netem.duplicate`) and trace-driven delay
(:mod:`netem.delay_trace`).  It never reads a clock, sleeps or touches a socket: the caller
passes the arrival time in, asks :meth:`Link.get_timer` when the next release is due and calls
:meth:`Link.handle_timer` at (or after) that time.  The virtual-time simulator and the
wall-clock proxy are thin shells around it.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from common.events import PacketFate
from common.link_params import LinkParams
from common.stats import Reservoir
from netem.delay import ShiftedExponentialDelay
from netem.delay_trace import MODES, TraceDelay
from netem.duplicate import Duplication
from netem.gemodel import GilbertElliottLoss
from netem.link_model import PaperLinkModel
from netem.loss import BernoulliLoss

__all__ = ["PacketFate", "PacketRecord", "Link", "PaperLinkModel", "link_for",
           "link_from_params"]

# Uniforms are drawn in blocks because a scipy call per datagram costs ~20 us; a Generator's
# block of doubles is the same sequence as single draws, so the block size is unobservable.
_BLOCK = 256
# The sub-streams of SeedSequence([seed, stream, i]): 0 and 1 are the paper's models (kept as
# they were, so old runs reproduce), the others the impairments beyond it.
_LOSS, _DELAY, _GE, _DUP, _COPY_DELAY = range(5)
_KEEP: Any = ...  # "leave unchanged" in reconfigure (None means "off" there)


#: The record of a datagram's fate on a link: the event :class:`common.events.PacketFate`
#: (one class, under its older name too).
PacketRecord = PacketFate


def link_for(model: Any, direction: str, seed: int, stream: int = 0,  # noqa: ANN401
             **kwargs: Any) -> Link:
    """The :class:`Link` of one direction whose delay and loss are ``model`` (a
    :class:`common.plugins.LinkModel`); the paper's keeps its live-reconfigurable parts."""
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
    ``params`` turns on. The delay trace is read now (ValueError if it cannot be)."""
    if model is None:
        model = PaperLinkModel(ShiftedExponentialDelay(params.eta, params.phi, params.cap),
                               BernoulliLoss(params.loss))
    ge = params.gemodel
    trace = params.delay_trace
    return link_for(
        model, direction, seed, stream, keep_records=keep_records,
        gemodel=None if ge is None else GilbertElliottLoss(*ge),
        duplicate=Duplication(params.duplicate) if params.duplicate else None,
        delay_trace=(None if trace is None
                     else TraceDelay.from_file(trace, direction, params.delay_trace_mode)),
    )


def _rng(seed: int, stream: int, sub: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, stream, sub])))


class Link:
    """One direction of the emulated network, sans-IO.

    A datagram received at ``now_ns`` is dropped with the probability of eqs. (3)-(4), or else
    released at ``now_ns`` + a delay sampled from eq. (2) (rounded to integer ns), so datagrams
    reorder when delays exceed their spacing (the disorder the paper avoids with tau_max < NT).

    Beyond the paper, all off by default: ``gemodel`` drops on top of the Bernoulli loss (a
    datagram is lost if either model loses it); ``duplicate`` delivers a datagram that was not
    dropped a second time, after a delay sampled independently; ``delay_trace`` replaces eq. (2)
    by a recorded delay sequence, replayed or sampled.

    Randomness: independent streams ``SeedSequence([seed, stream, i])``: i = 0 for the loss,
    1 for the delay (as before the impairments existed, so old runs reproduce exactly), 2 for
    the Gilbert-Elliott chain (two uniforms per datagram), 3 for the duplication decision and
    4 for the copy's delay.  Each datagram consumes its uniforms of every stream, dropped or
    not, whatever is enabled, so datagram k always uses the k-th uniforms: changing p leaves
    the delays unchanged, reconfiguring never shifts the streams, and each direction
    (``stream``) is independent.  ``delay=None`` means zero delay; ``loss=None`` no loss.

    ``keep_records=False`` stops the in-memory trace (``records``) from growing in long runs;
    :meth:`stats` still works from compact counters.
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
        self.delay: ShiftedExponentialDelay | None = delay
        self.loss: BernoulliLoss | None = loss
        self.gemodel: GilbertElliottLoss | None = gemodel
        self.duplicate: Duplication | None = duplicate
        self.delay_trace: TraceDelay | None = delay_trace
        self.seed: int = int(seed)
        self.stream: int = int(stream)
        self.keep_records: bool = keep_records
        self.records: list[PacketFate] = []
        self._rngs = [_rng(self.seed, self.stream, i) for i in range(5)]
        self._u: list[np.ndarray] = []
        self._pos = _BLOCK  # the first datagram draws the first blocks
        self._drop_block = np.empty(0, dtype=bool)
        self._delay_block = np.empty(0, dtype=np.int64)
        self._dup_block = np.empty(0, dtype=bool)
        self._copy_delay_block = np.empty(0, dtype=np.int64)
        self._heap: list[tuple[int, int, int, PacketFate, bytes]] = []
        self._seq = 0
        self._delivered = 0
        self._dropped = 0
        self._burst_dropped = 0
        self._duplicated = 0
        self._reordered = 0
        self._max_release_ns: int | None = None
        # The delay summary in bounded memory (exact while a run has <= 8192 datagrams a
        # direction, the percentiles sampled past it): a day-long soak must not grow.
        self._delays_ns = Reservoir(1 << 13)

    # -- model evaluation -------------------------------------------------------------------

    def _delays_for(self, u: np.ndarray) -> np.ndarray:
        """Delays (int ns) for the delay uniforms ``u``: eq. (2), or the trace when sampled."""
        tr = self.delay_trace
        if tr is not None and tr.mode == "sample":
            return tr.sample_ns(u)
        if self.delay is None:
            return np.zeros(u.size, dtype=np.int64)
        # Rounding to whole ns is the only quantisation; ints keep the heap order exact.
        return np.rint(np.asarray(self.delay.ppf(u)) * 1e9).astype(np.int64)

    def _map(self) -> None:
        """Map the current blocks of uniforms through the current models."""
        if not self._u:
            return
        u_loss, u_delay, _, u_dup, u_copy = self._u
        self._drop_block = (
            self.loss.drops(u_loss) if self.loss is not None
            else np.zeros(u_loss.size, dtype=bool)
        )
        self._delay_block = self._delays_for(u_delay)
        self._dup_block = (
            self.duplicate.copies(u_dup) if self.duplicate is not None
            else np.zeros(u_dup.size, dtype=bool)
        )
        self._copy_delay_block = self._delays_for(u_copy)

    def _refill(self) -> None:
        self._u = [
            rng.random(2 * _BLOCK if i == _GE else _BLOCK) for i, rng in enumerate(self._rngs)
        ]
        self._pos = 0
        self._map()

    # -- sans-IO interface ------------------------------------------------------------------

    def receive(self, data: bytes, now_ns: int) -> list[PacketFate]:
        """Accept one datagram arriving at ``now_ns``; return the records of its fate: the
        datagram's own, then its copy's if it was duplicated."""
        now_ns = int(now_ns)
        seq = self._seq
        self._seq += 1
        if self._pos >= _BLOCK:
            self._refill()
        k = self._pos
        self._pos += 1
        # Every stream advances by one datagram, dropped or not, to keep them aligned.
        dropped = bool(self._drop_block[k])
        ge = self.gemodel
        if ge is not None:
            u_ge = self._u[_GE]
            if ge.decide(u_ge[2 * k], u_ge[2 * k + 1]):
                self._burst_dropped += 1
                dropped = True
        if dropped:
            rec = PacketFate(self.direction, seq, now_ns, None, None, True)
            self._dropped += 1
            out = [rec]
        else:
            replay = self.delay_trace is not None and self.delay_trace.mode == "replay"
            delay_ns = self.delay_trace.next_ns() if replay else int(self._delay_block[k])
            out = [PacketFate(self.direction, seq, now_ns, now_ns + delay_ns, delay_ns, False)]
            if self._dup_block[k]:
                copy_ns = (
                    self.delay_trace.next_ns() if replay  # type: ignore[union-attr]
                    else int(self._copy_delay_block[k])
                )
                out.append(PacketFate(self.direction, seq, now_ns, now_ns + copy_ns, copy_ns,
                                        False, True))
                self._duplicated += 1
            # Released before an earlier-received datagram: ties go by seq, so not reordered
            # (nor is a copy released before its own original).
            prev = self._max_release_ns
            for rec in out:
                release = rec.t_out_ns
                assert release is not None
                if prev is not None and release < prev:
                    self._reordered += 1
                if self._max_release_ns is None or release > self._max_release_ns:
                    self._max_release_ns = release
                heapq.heappush(self._heap, (release, seq, int(rec.duplicate), rec, bytes(data)))
                self._delays_ns.append(rec.delay_ns)  # type: ignore[arg-type]
        if self.keep_records:
            self.records.extend(out)
        return out

    def receive_datagram(self, data: bytes, now_ns: int) -> PacketFate:
        """Accept one datagram arriving at ``now_ns``; return its own (scheduled) fate.

        A copy made by duplication is scheduled too (see :meth:`receive` for its record).
        """
        return self.receive(data, now_ns)[0]

    def get_timer(self) -> int | None:
        """The earliest pending release time in ns, or None if nothing is pending."""
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_ns: int) -> list[tuple[PacketFate, bytes]]:
        """Like :meth:`handle_timer` but returns the records (shells need seq and schedule)."""
        out: list[tuple[PacketFate, bytes]] = []
        heap = self._heap
        while heap and heap[0][0] <= now_ns:
            _, _, _, rec, data = heapq.heappop(heap)
            out.append((rec, data))
        self._delivered += len(out)
        return out

    def handle_timer(self, now_ns: int) -> list[tuple[int, bytes]]:
        """Release all datagrams due at ``now_ns``, ordered by (release_ns, seq)."""
        return [(rec.t_out_ns, data) for rec, data in self.pop_due(now_ns)]  # type: ignore[misc]

    def pending(self) -> Iterable[tuple[PacketFate, bytes]]:
        """The datagrams not yet released, in release order (for shutdown accounting)."""
        return [(rec, data) for _, _, _, rec, data in sorted(self._heap)]

    def reconfigure(
        self,
        *,
        eta_s: float | None = None,
        phi_s: float | None = None,
        cap_s: float | None = _KEEP,
        loss: float | None = None,
        gemodel: Sequence[float] | GilbertElliottLoss | None = _KEEP,
        duplicate: float | None = None,
        delay_trace: TraceDelay | None = _KEEP,
        delay_trace_mode: str | None = None,
    ) -> None:
        """Change the models live; datagrams already received keep their fate.

        ``None`` (or, for ``cap_s``, ``gemodel`` and ``delay_trace``, omission) leaves a
        parameter unchanged; ``cap_s=None`` removes the cap, ``gemodel=None`` the burst loss
        and ``delay_trace=None`` the trace (back to eq. (2)).  A changed ``gemodel`` keeps the
        chain's current state.  Validation happens before anything changes, so a bad value
        leaves the link as it was (ValueError).
        """
        plugged = self.delay is not None and not isinstance(self.delay, ShiftedExponentialDelay)
        if plugged and (eta_s is not None or phi_s is not None or cap_s is not _KEEP
                        or loss is not None):
            raise ValueError(f"this link's delay and loss are the plug-in {self.delay!r}: "
                             "eta, phi, cap and loss cannot be set live")
        new_delay = self.delay
        if eta_s is not None or phi_s is not None or cap_s is not _KEEP:
            cur = self.delay or ShiftedExponentialDelay(0.0, 0.0)
            new_delay = ShiftedExponentialDelay(
                cur.eta_s if eta_s is None else eta_s,
                cur.phi_s if phi_s is None else phi_s,
                cur.cap_s if cap_s is _KEEP else cap_s,
            )
        new_loss = self.loss if loss is None else BernoulliLoss(loss)
        new_ge = self.gemodel
        if gemodel is not _KEEP:
            new_ge = (
                gemodel if gemodel is None or isinstance(gemodel, GilbertElliottLoss)
                else GilbertElliottLoss.from_params(gemodel)
            )
            if new_ge is not None and self.gemodel is not None:
                new_ge.bad = self.gemodel.bad
        new_dup = self.duplicate if duplicate is None else Duplication(duplicate)
        new_trace = self.delay_trace if delay_trace is _KEEP else delay_trace
        if delay_trace_mode is not None and delay_trace_mode not in MODES:
            raise ValueError(f"delay trace mode must be one of {', '.join(MODES)}, "
                             f"got {delay_trace_mode!r}")
        self.delay, self.loss, self.gemodel = new_delay, new_loss, new_ge
        self.duplicate, self.delay_trace = new_dup, new_trace
        if delay_trace_mode is not None and new_trace is not None:
            new_trace.mode = delay_trace_mode
        # Re-map the current block from the same uniforms: datagram k still uses uniform k.
        self._map()

    # -- reporting --------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters and the sampled-delay summary (ms) of the datagrams not dropped.

        ``received`` counts datagrams handed to the link, ``sent``/``delivered`` those released
        so far (copies included), ``dropped`` those lost (``burst_dropped`` of them by the
        Gilbert-Elliott model), ``duplicated`` the copies made, ``reordered`` those released
        before a datagram received earlier.
        """
        received = self._seq
        summ = self._delays_ns.summary(1e-6)
        delay_ms = {k: summ[k] for k in ("mean", "p50", "p99", "max")}
        return {
            "direction": self.direction,
            "received": received,
            "sent": self._delivered,
            "delivered": self._delivered,
            "dropped": self._dropped,
            "loss_rate": (self._dropped / received) if received else math.nan,
            "reordered": self._reordered,
            "pending": len(self._heap),
            "delay_ms": delay_ms,
            "config": self.config(),
            "duplicated": self._duplicated,
            "burst_dropped": self._burst_dropped,
        }

    def config(self) -> dict[str, Any]:
        """The current model parameters (seconds, probabilities; the trace's file)."""
        d = self.delay
        tr = self.delay_trace
        if d is not None and not isinstance(d, ShiftedExponentialDelay):
            return {
                "model": repr(d), "seed": self.seed, "stream": self.stream,
                "gemodel": self.gemodel.params if self.gemodel else None,
                "duplicate": self.duplicate.p if self.duplicate else 0.0,
                "delay_trace": (tr.source or f"<{len(tr)} delays>") if tr else None,
                "delay_trace_mode": tr.mode if tr else None,
            }
        return {
            "eta": d.eta_s if d else 0.0,
            "phi": d.phi_s if d else 0.0,
            "cap": d.cap_s if d else None,
            "loss": self.loss.p if self.loss else 0.0,
            "seed": self.seed,
            "stream": self.stream,
            "gemodel": self.gemodel.params if self.gemodel else None,
            "duplicate": self.duplicate.p if self.duplicate else 0.0,
            "delay_trace": (tr.source or f"<{len(tr)} delays>") if tr else None,
            "delay_trace_mode": tr.mode if tr else None,
        }
