"""Driving a sans-IO core in a test as a driver does: through its contract (common/core.py).

A core keeps no record of its slots, samples or steps: they are its events. :class:`Tap`
wraps a core and pulls every event after each call, so that a test can read them back by
kind, and :func:`answer` / :func:`receive` give the test what one call produced (the
datagrams to send, what became of a control packet).
"""

from __future__ import annotations

from typing import Any

from common.events import (
    ControlReceived,
    Event,
    Refused,
    SampleTaken,
    SlotPlayed,
    StationStep,
)

#: The calls after which :class:`Tap` pulls the core's events.
CALLS = frozenset({
    "receive_datagram", "receive_batch", "handle_timer", "sample", "act", "advance", "actuate",
    "flush_records",
})


def answer(core: Any, data: bytes, now_ns: int) -> list[bytes]:  # noqa: ANN401 - any core
    """Hand ``core`` a datagram at ``now_ns``; the datagrams it has to send by then."""
    core.receive_datagram(data, now_ns)
    return [d for d, _ in core.datagrams_to_send(now_ns)]


def answer_batch(station: Any, batch: list[tuple[bytes, int]]) -> list[bytes]:  # noqa: ANN401
    """Hand the station (or its :class:`Tap`) a backlog; the datagrams it has to send."""
    station.receive_batch(batch)
    if isinstance(station, Tap):
        return station.last_sent
    return [d for d, _ in station.datagrams_to_send(ALL_DUE)]


def sample(node: Any, now_ns: int) -> bytes | None:  # noqa: ANN401 - a node or its Tap
    """The node's sample at ``now_ns``; the measurement it sends, or None."""
    node.sample(now_ns)
    out = node.datagrams_to_send(now_ns)
    assert len(out) <= 1 and all(dest == "base" for _, dest in out), out
    return out[0][0] if out else None


#: A time past every datagram's: pulls all a core has made.
ALL_DUE = 2**63 - 1


class Tap:
    """A core driven as a driver does: after every call its datagrams to send are pulled
    (``last_sent``: those of the last call; ``outgoing``: all) and its events too, kept
    (``events``, and by kind: ``slots``, ``samples``, ``steps``,
    ``refusals``). Every other attribute is the core's."""

    def __init__(self, core: Any) -> None:  # noqa: ANN401 - any core
        object.__setattr__(self, "core", core)
        object.__setattr__(self, "events", [])
        object.__setattr__(self, "_by_kind", {})
        object.__setattr__(self, "outgoing", [])
        object.__setattr__(self, "last_sent", [])

    def __getattr__(self, name: str) -> Any:  # noqa: ANN401
        attr = getattr(self.core, name)
        if name not in CALLS:
            return attr

        def call(*args: Any, **kwargs: Any) -> Any:  # noqa: ANN401
            out = attr(*args, **kwargs)
            got = [d for d, _ in self.core.datagrams_to_send(ALL_DUE)]
            object.__setattr__(self, "last_sent", got)
            self.outgoing.extend(got)
            self.pull()
            return out

        return call

    def __setattr__(self, name: str, value: Any) -> None:  # noqa: ANN401
        setattr(self.core, name, value)

    def pull(self) -> list[Event]:
        """The events the core has not given yet (kept too)."""
        new = list(iter(self.core.next_event, None))
        self.events.extend(new)
        for ev in new:
            self._by_kind.setdefault(type(ev), []).append(ev)
        return new

    def of(self, kind: type) -> list[Any]:
        """The events of one kind so far, in order."""
        return self._by_kind.get(kind, [])

    @property
    def slots(self) -> list[SlotPlayed]:
        return self.of(SlotPlayed)

    @property
    def samples(self) -> list[SampleTaken]:
        return self.of(SampleTaken)

    @property
    def steps(self) -> list[StationStep]:
        return self.of(StationStep)

    @property
    def refusals(self) -> list[Refused]:
        return self.of(Refused)

    def receive(self, data: bytes, now_ns: int) -> ControlReceived | None:
        """Hand the node a control packet; its ControlReceived (None: refused as undecodable
        or implausible, which a Refused event says)."""
        n = len(self.events)
        self.receive_datagram(data, now_ns)
        got = [ev for ev in self.events[n:] if type(ev) is ControlReceived]
        assert len(got) <= 1, got
        return got[0] if got else None

    def play(self, now_ns: int) -> SlotPlayed:
        """The node's :meth:`actuate` at ``now_ns``; the slot it played."""
        self.actuate(now_ns)
        return self.slots[-1]

    def answer(self, data: bytes, now_ns: int) -> list[bytes]:
        """The datagrams the core has to send after ``data`` at ``now_ns``."""
        self.receive_datagram(data, now_ns)
        return self.last_sent

    def sample(self, now_ns: int) -> bytes | None:
        """The node's sample at ``now_ns``; the measurement it sends, or None."""
        self.core.sample(now_ns)
        out = self.core.datagrams_to_send(now_ns)
        assert len(out) <= 1 and all(dest == "base" for _, dest in out), out
        self.pull()
        return out[0][0] if out else None


class SinkLog:
    """A shell's event sink that keeps what it is given (``events``), for the tests that
    drive a shell's receive path without Rerun or traces."""

    def __init__(self) -> None:
        self.events: list = []

    def log(self, ev: object) -> None:
        """Keep one event."""
        self.events.append(ev)

    def log_refused(self, now: int, refused: dict) -> None:
        """The refusal counts: not kept."""

