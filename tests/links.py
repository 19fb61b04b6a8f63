"""Driving a :class:`netem.link.Link` or :class:`netem.engine.NetemEngine` in the tests
through the core contract, with each datagram's fates read from the events."""

from __future__ import annotations

from typing import Any

from common.events import PacketFate, PacketReleased


def receive(core: Any, data: bytes, t: int, source: str | None = None) -> list[PacketFate]:
    """Hand ``data`` to ``core`` at ``t``; the fates it produced (its own, then its copy's).
    The other events pulled meanwhile (earlier releases) are dropped."""
    core.receive_datagram(data, t, source)
    return [ev for ev in iter(core.next_event, None) if type(ev) is PacketFate]


def release(core: Any, t: int) -> list[tuple[PacketFate, bytes]]:
    """What ``core`` sends by ``t``: each datagram's fate (from its PacketReleased event,
    in the same order) and its bytes."""
    out = core.datagrams_to_send(t)
    fates = [ev.fate for ev in iter(core.next_event, None) if type(ev) is PacketReleased]
    assert len(fates) == len(out)
    return [(rec, data) for rec, (data, _) in zip(fates, out, strict=True)]
