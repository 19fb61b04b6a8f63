"""One direction of the emulated WSN (seed paper, section 2.1), sans-IO.

A :class:`Link` applies the Bernoulli dropout of eqs. (3)-(4) and the delay of eq. (2) to each
datagram.  It never reads a clock, sleeps or touches a socket: the caller passes the arrival
time in, asks :meth:`Link.get_timer` when the next release is due and calls
:meth:`Link.handle_timer` at (or after) that time.  The virtual-time simulator and the
wall-clock proxy are thin shells around it.
"""

from __future__ import annotations

import heapq
import math
from array import array
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from netem.delay import ShiftedExponentialDelay
from netem.loss import BernoulliLoss

__all__ = ["PacketRecord", "Link"]

# Uniforms are drawn in blocks because a scipy call per datagram costs ~20 us; a Generator's
# block of doubles is the same sequence as single draws, so the block size is unobservable.
_BLOCK = 256


@dataclass(frozen=True)
class PacketRecord:
    """The fate of one datagram on one link.

    ``t_out_ns`` is the scheduled release time for the sans-IO link (shells may replace it with
    the actual send time); ``delay_ns`` is the sampled delay of eq. (2).  Both are ``None`` for
    a dropped datagram.
    """

    direction: str
    seq: int
    t_in_ns: int
    t_out_ns: int | None
    delay_ns: int | None
    dropped: bool


class _UniformStream:
    """A seeded stream of uniforms, handed out one per datagram, drawn in blocks."""

    def __init__(self, seed_seq: np.random.SeedSequence) -> None:
        self._rng = np.random.Generator(np.random.PCG64(seed_seq))
        self.block = np.empty(0)
        self.pos = 0

    def refill_if_empty(self) -> bool:
        if self.pos < self.block.size:
            return False
        self.block = self._rng.random(_BLOCK)
        self.pos = 0
        return True


class Link:
    """One direction of the emulated network, sans-IO.

    A datagram received at ``now_ns`` is dropped with the probability of eqs. (3)-(4), or else
    released at ``now_ns`` + a delay sampled from eq. (2) (rounded to integer ns), so datagrams
    reorder when delays exceed their spacing (the disorder the paper avoids with tau_max < NT).

    Randomness: two independent streams, ``SeedSequence([seed, stream, 0])`` for the loss and
    ``[seed, stream, 1]`` for the delay.  Each datagram consumes exactly one uniform of each,
    dropped or not, so datagram k always uses the k-th uniforms: changing p leaves the delays
    unchanged, reconfiguring never shifts the streams, and each direction (``stream``) is
    independent.  ``delay=None`` means zero delay; ``loss=None`` means no loss.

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
    ) -> None:
        if not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if not isinstance(stream, int | np.integer) or stream < 0:
            raise ValueError(f"stream must be a non-negative integer, got {stream!r}")
        self.direction: str = direction
        self.delay: ShiftedExponentialDelay | None = delay
        self.loss: BernoulliLoss | None = loss
        self.seed: int = int(seed)
        self.stream: int = int(stream)
        self.keep_records: bool = keep_records
        self.records: list[PacketRecord] = []
        self._loss_u = _UniformStream(np.random.SeedSequence([self.seed, self.stream, 0]))
        self._delay_u = _UniformStream(np.random.SeedSequence([self.seed, self.stream, 1]))
        self._drop_block = np.empty(0, dtype=bool)
        self._delay_block = np.empty(0, dtype=np.int64)
        self._heap: list[tuple[int, int, PacketRecord, bytes]] = []
        self._seq = 0
        self._delivered = 0
        self._dropped = 0
        self._reordered = 0
        self._max_release_ns: int | None = None
        self._delays_ns = array("q")

    # -- model evaluation -------------------------------------------------------------------

    def _map_loss(self) -> None:
        u = self._loss_u.block
        self._drop_block = (
            self.loss.drops(u) if self.loss is not None else np.zeros(u.size, dtype=bool)
        )

    def _map_delay(self) -> None:
        u = self._delay_u.block
        if self.delay is None:
            self._delay_block = np.zeros(u.size, dtype=np.int64)
        else:
            # Rounding to whole ns is the only quantisation; ints keep the heap order exact.
            self._delay_block = np.rint(np.asarray(self.delay.ppf(u)) * 1e9).astype(np.int64)

    def _next_draw(self) -> tuple[bool, int]:
        if self._loss_u.refill_if_empty():
            self._map_loss()
        if self._delay_u.refill_if_empty():
            self._map_delay()
        dropped = bool(self._drop_block[self._loss_u.pos])
        delay_ns = int(self._delay_block[self._delay_u.pos])
        self._loss_u.pos += 1
        self._delay_u.pos += 1
        return dropped, delay_ns

    # -- sans-IO interface ------------------------------------------------------------------

    def receive_datagram(self, data: bytes, now_ns: int) -> PacketRecord:
        """Accept one datagram arriving at ``now_ns``; return its (scheduled) fate."""
        now_ns = int(now_ns)
        seq = self._seq
        self._seq += 1
        # Both draws happen even for a dropped datagram, to keep the streams aligned.
        dropped, delay_ns = self._next_draw()
        if dropped:
            rec = PacketRecord(self.direction, seq, now_ns, None, None, True)
            self._dropped += 1
        else:
            release = now_ns + delay_ns
            rec = PacketRecord(self.direction, seq, now_ns, release, delay_ns, False)
            # Released before an earlier-received datagram: ties go by seq, so not reordered.
            if self._max_release_ns is not None and release < self._max_release_ns:
                self._reordered += 1
            else:
                self._max_release_ns = release
            heapq.heappush(self._heap, (release, seq, rec, bytes(data)))
            self._delays_ns.append(delay_ns)
        if self.keep_records:
            self.records.append(rec)
        return rec

    def get_timer(self) -> int | None:
        """The earliest pending release time in ns, or None if nothing is pending."""
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_ns: int) -> list[tuple[PacketRecord, bytes]]:
        """Like :meth:`handle_timer` but returns the records (shells need seq and schedule)."""
        out: list[tuple[PacketRecord, bytes]] = []
        heap = self._heap
        while heap and heap[0][0] <= now_ns:
            _, _, rec, data = heapq.heappop(heap)
            out.append((rec, data))
        self._delivered += len(out)
        return out

    def handle_timer(self, now_ns: int) -> list[tuple[int, bytes]]:
        """Release all datagrams due at ``now_ns``, ordered by (release_ns, seq)."""
        return [(rec.t_out_ns, data) for rec, data in self.pop_due(now_ns)]  # type: ignore[misc]

    def pending(self) -> Iterable[tuple[PacketRecord, bytes]]:
        """The datagrams not yet released, in release order (for shutdown accounting)."""
        return [(rec, data) for _, _, rec, data in sorted(self._heap)]

    def reconfigure(
        self,
        *,
        eta_s: float | None = None,
        phi_s: float | None = None,
        cap_s: float | None = ...,  # type: ignore[assignment]
        loss: float | None = None,
    ) -> None:
        """Change the models live; datagrams already received keep their fate.

        ``None`` (or, for ``cap_s``, omission) leaves a parameter unchanged; ``cap_s=None``
        removes the cap.  Validation happens before anything changes, so a bad value leaves the
        link as it was (ValueError).
        """
        new_delay = self.delay
        if eta_s is not None or phi_s is not None or cap_s is not ...:
            cur = self.delay or ShiftedExponentialDelay(0.0, 0.0)
            new_delay = ShiftedExponentialDelay(
                cur.eta_s if eta_s is None else eta_s,
                cur.phi_s if phi_s is None else phi_s,
                cur.cap_s if cap_s is ... else cap_s,
            )
        new_loss = self.loss if loss is None else BernoulliLoss(loss)
        self.delay, self.loss = new_delay, new_loss
        # Re-map the current block from the same uniforms: datagram k still uses uniform k.
        if self._delay_u.block.size:
            self._map_delay()
        if self._loss_u.block.size:
            self._map_loss()

    # -- reporting --------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters and the sampled-delay summary (ms) of the datagrams not dropped.

        ``received`` counts datagrams handed to the link, ``sent``/``delivered`` those released
        so far, ``reordered`` those released before a datagram received earlier.
        """
        received = self._seq
        d = np.frombuffer(self._delays_ns, dtype=np.int64) if len(self._delays_ns) else None
        if d is None:
            delay_ms: dict[str, float | None] = dict.fromkeys(("mean", "p50", "p99", "max"))
        else:
            ms = d / 1e6
            delay_ms = {
                "mean": float(ms.mean()),
                "p50": float(np.percentile(ms, 50)),
                "p99": float(np.percentile(ms, 99)),
                "max": float(ms.max()),
            }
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
        }

    def config(self) -> dict[str, Any]:
        """The current model parameters (seconds, probability)."""
        d = self.delay
        return {
            "eta": d.eta_s if d else 0.0,
            "phi": d.phi_s if d else 0.0,
            "cap": d.cap_s if d else None,
            "loss": self.loss.p if self.loss else 0.0,
            "seed": self.seed,
            "stream": self.stream,
        }
