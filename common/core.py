"""The one contract of every sans-IO core, in the style of aioquic's ``QuicConnection``.

Every core (:class:`sensor_node.node.SensorNode`, :class:`base_station.station.BaseStation`,
:class:`netem.engine.NetemEngine` and each of its :class:`netem.link.Link`) is driven the
same way by the virtual runner and by every shell:

- ``receive_datagram(data, now_ns, source=None)``: a datagram arrived at ``now_ns``
  (ns on the caller's clock). ``source`` names where it came from, for a core with several
  sources (the engine's direction); a core with one source takes ``None``.
- ``datagrams_to_send(now_ns)``: pull what the core has to send by ``now_ns``, as
  ``(data, destination)`` pairs in the order they must leave.
- ``get_timer()``: the instant (ns) at which the core must be called again with
  ``handle_timer``, or None when it waits for nothing but datagrams.
- ``handle_timer(now_ns)``: that instant has come (or passed).
- ``next_event()``: pull what happened, one :class:`Event` at a time (None when there is
  none left). Traces, summaries, the report and the live view read events, never a core's
  lists or counters.

Nothing here reads a clock, sleeps or touches a socket: time and data are arguments.
"""

from __future__ import annotations

from typing import Protocol, TypeVar, runtime_checkable

__all__ = ["Core", "Event", "Outgoing"]


class Event:
    """The base of every event a core reports (:mod:`common.events`): frozen dataclasses
    named after what happened, with ``slots=True`` (this base adds no slot)."""

    __slots__ = ()


#: A datagram a core has to send: its bytes and the name of its destination.
Outgoing = tuple[bytes, str]

E_co = TypeVar("E_co", bound=Event, covariant=True)


@runtime_checkable
class Core(Protocol[E_co]):
    """The contract of a sans-IO core (see the module's docstring)."""

    def receive_datagram(self, data: bytes, now_ns: int, source: str | None = None) -> None:
        """A datagram ``data`` arrived at ``now_ns`` from ``source``.

        Parameters
        ----------
        data : bytes
            The datagram.
        now_ns : int
            When it arrived, ns on the core's clock.
        source : str or None
            Where it came from, for a core with several sources (the engine's direction).
        """
        ...

    def datagrams_to_send(self, now_ns: int) -> list[Outgoing]:
        """The datagrams due by ``now_ns``, each as ``(data, destination)``, in send order.

        Parameters
        ----------
        now_ns : int
            The time now, ns.

        Returns
        -------
        list of Outgoing
            ``(data, destination)`` pairs, in send order (empty if none is due).
        """
        ...

    def get_timer(self) -> int | None:
        """When to call :meth:`handle_timer` next (ns), or None.

        Returns
        -------
        int or None
            The deadline, ns, or None when nothing is pending.
        """
        ...

    def handle_timer(self, now_ns: int) -> None:
        """The timer of :meth:`get_timer` expired at ``now_ns``.

        Parameters
        ----------
        now_ns : int
            The time now, ns (at or after :meth:`get_timer`'s deadline).
        """
        ...

    def next_event(self) -> E_co | None:
        """The oldest event not yet pulled, or None.

        Returns
        -------
        Event or None
            The oldest pending event, or None when there is none.
        """
        ...
