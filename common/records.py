"""Records kept in memory, and the refusal log of a core.

The cores keep no record of their slots, samples or steps: each is an event
(:mod:`common.events`). A driver that keeps them (the virtual runner's
:class:`wsn_ugv.app.sim.RunRecords`) appends them to a :class:`RecordLog`, which keeps only
the newest ``keep``, so a run of any length holds a fixed number of records; ``keep=None``
keeps them all: a one-lap virtual run does, so that tests and ``simulate --trace`` can read
them back. :class:`RefusalLog` rate-limits a core's log lines about refused datagrams.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from typing import Any, Generic, TypeVar

R = TypeVar("R")


class RecordLog(Generic[R]):
    """The newest ``keep`` records (all with ``None``) and how many were made."""

    def __init__(self, keep: int | None = None) -> None:
        if keep is not None and keep < 1:
            raise ValueError(f"keep must be >= 1 or None, got {keep}")
        self.keep = keep
        self._items: deque[R] = deque(maxlen=keep)
        self.count = 0  # records made so far (kept or not)

    def append(self, rec: R) -> None:
        """A new record: keep it (dropping the oldest past ``keep``)."""
        self._items.append(rec)
        self.count += 1

    def __len__(self) -> int:
        """How many records are in memory (``count`` is how many were made)."""
        return len(self._items)

    def __iter__(self) -> Iterator[R]:
        return iter(self._items)

    def __getitem__(self, i: int | slice) -> Any:
        """The i-th record in memory (negative from the newest), or a list for a slice."""
        if isinstance(i, slice):
            return list(self._items)[i]
        return self._items[i]

    def __bool__(self) -> bool:
        return bool(self._items)

    @property
    def last(self) -> R | None:
        """The newest record, or None before the first."""
        return self._items[-1] if self._items else None


class RefusalLog:
    """One log line per refusal reason per ``interval_ns`` (of the caller's clock), with the
    count of those suppressed since: a flood of refused datagrams cannot flood the log."""

    __slots__ = ("logger", "interval_ns", "_last", "_suppressed")

    def __init__(self, logger: Any, interval_ns: int = 1_000_000_000) -> None:
        self.logger = logger
        self.interval_ns = interval_ns
        self._last: dict[str, int] = {}
        self._suppressed: dict[str, int] = {}

    def refused(self, reason: str, now_ns: int, detail: str) -> None:
        """A refusal of ``reason`` at ``now_ns``: logged (warning) unless one was within the
        interval (also logged when the clock went back)."""
        last = self._last.get(reason)
        if last is not None and 0 <= now_ns - last < self.interval_ns:
            self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
            return
        self._last[reason] = now_ns
        n = self._suppressed.pop(reason, 0)
        more = f" (+{n} similar suppressed)" if n else ""
        self.logger.warning("refused %s: %s%s", reason, detail, more)
