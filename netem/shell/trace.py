"""CSV traces of :class:`common.events.PacketFate` (one row per datagram, and one per copy).

``duplicate`` is 1 on the row of a copy that duplication made: it has the original's ``seq``
and ``t_in_ns`` and its own ``t_out_ns`` and ``delay_ns``. The last two columns came with the
rate stage (:class:`netem.stages.RateStage`; the columns before them are as they were):
``queue_ns``, the datagram's time in the rate stage (0 without a rate limit, empty when
dropped), and ``drop_reason`` (``loss``, ``burst`` or ``queue``; empty when not dropped).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import IO

from common.events import PacketFate

__all__ = ["TRACE_HEADER", "write_trace_csv", "TraceWriter", "format_record"]

TRACE_HEADER = "direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate,queue_ns,drop_reason"


def format_record(rec: PacketFate) -> str:
    """One CSV line (no newline): empty t_out_ns/delay_ns when unknown, dropped and
    duplicate as 0/1, empty queue_ns when dropped and drop_reason when not."""
    t_out = "" if rec.t_out_ns is None else str(rec.t_out_ns)
    delay = "" if rec.delay_ns is None else str(rec.delay_ns)
    # Directions are our own short names ("sc", "ca"); no quoting needed, but refuse commas.
    if "," in rec.direction or "\n" in rec.direction:
        raise ValueError(f"direction {rec.direction!r} cannot be written to a CSV trace")
    queue = "" if rec.dropped else str(rec.queue_ns)
    return (f"{rec.direction},{rec.seq},{rec.t_in_ns},{t_out},{delay},{int(rec.dropped)},"
            f"{int(rec.duplicate)},{queue},{rec.drop_reason or ''}")


def write_trace_csv(path: str | os.PathLike[str], records: Iterable[PacketFate]) -> None:
    """Write ``records`` to ``path`` under the header :data:`TRACE_HEADER`."""
    with open(path, "w", encoding="ascii", newline="") as f:
        f.write(TRACE_HEADER + "\n")
        for rec in records:
            f.write(format_record(rec) + "\n")


class TraceWriter:
    """Streaming CSV trace writer.

    Rows are handed to the OS every ``flush_every`` rows (default: every row), so a process
    that dies, even by SIGKILL, loses at most ``flush_every - 1`` rows; the OS page cache keeps
    the rest (no fsync: surviving a machine crash is not a goal).
    """

    def __init__(self, path: str | os.PathLike[str], flush_every: int = 1) -> None:
        if flush_every < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        self.path = os.fspath(path)
        self.flush_every = flush_every
        self.rows = 0
        self._unflushed = 0
        self._f: IO[str] | None = open(self.path, "w", encoding="ascii", newline="")  # noqa: SIM115
        self._f.write(TRACE_HEADER + "\n")
        self._f.flush()

    def write(self, record: PacketFate) -> None:
        """Append one row."""
        if self._f is None:
            raise ValueError("TraceWriter is closed")
        self._f.write(format_record(record) + "\n")
        self.rows += 1
        self._unflushed += 1
        if self._unflushed >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Hand buffered rows to the OS."""
        if self._f is not None and self._unflushed:
            self._f.flush()
            self._unflushed = 0

    def close(self) -> None:
        """Flush and close; idempotent."""
        if self._f is not None:
            self.flush()
            self._f.close()
            self._f = None

    @property
    def closed(self) -> bool:
        """Whether the trace file is closed."""
        return self._f is None

    def __enter__(self) -> TraceWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
