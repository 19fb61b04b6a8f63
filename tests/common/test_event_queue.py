"""A core's event queue (common/events.py ``EventQueue``, ``EventSource``): bounded, the
oldest dropped when full and every drop counted, so ``events_dropped`` says how much a
shell that pulled too slowly missed; pulled oldest first."""

from __future__ import annotations

import pytest

from common.events import EventQueue, EventSource


class _Core(EventSource[int]):
    def __init__(self, maxlen: int) -> None:
        self._events = EventQueue(maxlen)


def test_a_full_queue_drops_the_oldest_and_counts_each():
    core = _Core(3)
    for i in range(7):
        core._events.push(i)
    assert len(core._events) == 3 and core.events_dropped == 4
    assert [core.next_event() for _ in range(4)] == [4, 5, 6, None]
    core._events.push(7)
    assert core.next_event() == 7 and core.events_dropped == 4


def test_a_queue_never_full_drops_nothing():
    q = EventQueue(5)
    for i in range(5):
        q.push(i)
    assert q.dropped == 0 and len(q) == 5
    assert [q.pop() for _ in range(5)] == list(range(5)) and q.pop() is None


def test_a_queue_must_hold_something():
    with pytest.raises(ValueError):
        EventQueue(0)
