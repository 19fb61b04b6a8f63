"""The datagrams a sans-IO core has made and its driver has not pulled yet.

A core that answers at once (the sensor node's measurement at kNT, the base station's
control packet) queues what it made here; :meth:`common.core.Core.datagrams_to_send` pulls
it. Bounded like the event queue (:class:`common.events.EventQueue`): a driver that never
pulls cannot make a core grow, and what it lost is counted.
"""

from __future__ import annotations

from collections import deque

from common.core import Outgoing

__all__ = ["OUTBOX_LEN", "Outbox"]

#: Datagrams a core keeps until they are pulled: one per sensing period is made, and a
#: driver pulls after every call, so only a driver that never pulls reaches it.
OUTBOX_LEN = 64


class Outbox:
    """Datagrams to send, oldest first, each due at the instant it was made.

    Parameters
    ----------
    maxlen : int
        At most this many are kept; the oldest goes first (counted in ``dropped``).
    """

    __slots__ = ("_q", "maxlen", "dropped")

    def __init__(self, maxlen: int = OUTBOX_LEN) -> None:
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self._q: deque[tuple[int, bytes, str]] = deque()
        self.maxlen = maxlen
        self.dropped = 0  # datagrams lost because nobody pulled them

    def push(self, data: bytes, destination: str, due_ns: int) -> None:
        """A datagram for ``destination``, to leave at ``due_ns`` (ns, the core's clock)."""
        q = self._q
        if len(q) >= self.maxlen:
            q.popleft()
            self.dropped += 1
        q.append((due_ns, data, destination))

    def pop_due(self, now_ns: int) -> list[Outgoing]:
        """The datagrams due by ``now_ns``, as ``(data, destination)``, in the order made.

        Parameters
        ----------
        now_ns : int
            The caller's time (ns, the clock the core was called with).

        Returns
        -------
        list of (bytes, str)
            Those due; the rest stay queued.
        """
        q = self._q
        out: list[Outgoing] = []
        while q and q[0][0] <= now_ns:
            _, data, dest = q.popleft()
            out.append((data, dest))
        return out

    def __len__(self) -> int:
        return len(self._q)
