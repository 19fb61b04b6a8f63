"""The netem engine: the emulated network of one proxy or relay, sans-IO.

A :class:`NetemEngine` holds the :class:`netem.link.Link` of each direction (``sc``, ``ca``,
or one named link) and is what the UDP proxy and the Zenoh relay drive, as a
:class:`common.core.Core` whose source is the direction: datagrams go in with their arrival
time (:meth:`~NetemEngine.receive_datagram`), the earliest release comes out of
:meth:`~NetemEngine.get_timer`, the due datagrams out of
:meth:`~NetemEngine.datagrams_to_send`, and the live reconfiguration of ``netem-ctl`` goes
through :meth:`~NetemEngine.handle_command`. What became of each datagram comes out as typed
events (:mod:`common.events`: :class:`~common.events.PacketFate` at arrival,
:class:`~common.events.PacketReleased`, :class:`~common.events.Oversize`), pulled with
:meth:`~NetemEngine.next_event`. It never reads a clock or touches a socket; the ports pass
time and bytes in.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from common.events import EventQueue, EventSource, Oversize, PacketFate, PacketReleased
from common.limits import MAX_DATAGRAM
from common.link_params import SET_FIELDS, LinkParamError, LinkParams
from netem.link import Link

__all__ = ["NetemEngine", "NetemEvent", "SET_FIELDS"]

#: The events a :class:`NetemEngine` emits (:meth:`NetemEngine.next_event`).
NetemEvent = PacketFate | PacketReleased | Oversize


def _error(msg: str) -> dict[str, Any]:
    return {"ok": False, "error": msg}


class NetemEngine(EventSource[NetemEvent]):
    """The links of one emulator, keyed by direction, with the control protocol.

    Datagrams longer than :data:`common.limits.MAX_DATAGRAM` never reach a link: they are
    dropped and counted (``oversize`` in each link's statistics), so they take no sequence
    number and no random draw.
    """

    def __init__(self, links: Iterable[Link]) -> None:
        self.links: dict[str, Link] = {}
        for link in links:
            if link.direction in self.links:
                raise ValueError(f"two links named {link.direction!r}")
            self.links[link.direction] = link
        if not self.links:
            raise ValueError("an engine needs at least one link")
        self.oversize: dict[str, int] = dict.fromkeys(self.links, 0)
        self._events: EventQueue[NetemEvent] = EventQueue()
        self._outbox: list[tuple[bytes, str]] = []

    # -- data path ------------------------------------------------------------------------

    def _link(self, source: str | None) -> Link:
        if source is None:
            if len(self.links) != 1:
                raise ValueError(f"an engine of {len(self.links)} links needs the datagram's "
                                 f"direction, one of {sorted(self.links)}")
            return next(iter(self.links.values()))
        return self.links[source]

    def receive_datagram(self, data: bytes, now_ns: int, source: str | None = None) -> None:
        """Accept one datagram of direction ``source`` (None: the only link) arriving at
        ``now_ns``. Its fate is an event at once (:class:`~common.events.PacketFate`, then
        its copy's; :class:`~common.events.Oversize` for an oversize datagram, which never
        reaches the link); the ones not dropped leave through :meth:`datagrams_to_send`.
        KeyError for an unknown direction.

        Parameters
        ----------
        data : bytes
            The datagram.
        now_ns : int
            When it arrived, ns.
        source : str or None
            Its direction (``sc``, ``ca``); None for an engine of one link.
        """
        link = self._link(source)
        if len(data) > MAX_DATAGRAM:
            self.oversize[link.direction] += 1
            self._events.push(Oversize(link.direction, now_ns, len(data)))
            return
        link.receive_datagram(data, now_ns)
        push = self._events.push
        for ev in iter(link.next_event, None):
            push(ev)

    def set_lead(self, direction: str, lead_ns: int) -> None:
        """Release ``direction``'s datagrams ``lead_ns`` before their scheduled time (a
        shell releasing early by its own send cost; :meth:`Link.set_lead`).

        Parameters
        ----------
        direction : str
            The link's direction.
        lead_ns : int
            How early to release, ns (>= 0).
        """
        self.links[direction].set_lead(lead_ns)

    def get_timer(self) -> int | None:
        """When the earliest pending release of all links is due (less its link's lead),
        ns, or None if nothing is pending.

        Returns
        -------
        int or None
            The deadline, ns, or None when nothing is pending.
        """
        t: int | None = None
        for link in self.links.values():
            lt = link.get_timer()
            if lt is not None and (t is None or lt < t):
                t = lt
        return t

    def handle_timer(self, now_ns: int) -> None:
        """Release every datagram due by ``now_ns`` (plus its link's lead) into what
        :meth:`datagrams_to_send` returns, in (release time, direction order, seq) order,
        each a :class:`~common.events.PacketReleased` event in that order.

        Parameters
        ----------
        now_ns : int
            The time now, ns.
        """
        due = [
            (rec.t_out_ns, i, rec.seq, rec, data)
            for i, link in enumerate(self.links.values())
            for rec, data in link.pop_due(now_ns)
        ]
        if not due:
            return
        if len(due) > 1:
            due.sort(key=lambda x: x[:3])  # type: ignore[arg-type, return-value]
        push, outbox = self._events.push, self._outbox
        for *_, rec, data in due:
            push(PacketReleased(rec, now_ns))
            outbox.append((data, rec.direction))

    def datagrams_to_send(self, now_ns: int) -> list[tuple[bytes, str]]:
        """Every datagram due by ``now_ns`` (plus its link's lead), as ``(data,
        direction)``, in (release time, direction order, seq) order.

        Parameters
        ----------
        now_ns : int
            The time now, ns.

        Returns
        -------
        list of tuple of (bytes, str)
            The datagrams and their directions, in release order.
        """
        self.handle_timer(now_ns)
        out, self._outbox = self._outbox, []
        return out

    def pending(self) -> list[PacketFate]:
        """The records not yet released, each link's in release order (shutdown accounting).

        Returns
        -------
        list of PacketFate
            The fates of the datagrams still held.
        """
        return [rec for link in self.links.values() for rec, _ in link.pending()]

    # -- control --------------------------------------------------------------------------

    def handle_command(self, req: Any, now_ns: int) -> dict[str, Any]:  # noqa: ANN401
        """Apply one control request (a decoded JSON object) at ``now_ns``; return the reply.

        ``{"cmd": "set", "direction": D, "eta": .., "phi": .., "cap": .., "loss": ..}``
        changes the named link (or all, when ``direction`` is omitted, ``both`` or ``all``)
        for the datagrams that arrive afterwards, all or nothing; ``{"cmd": "config"}``
        returns the configuration; ``{"cmd": "stats"}`` the engine's statistics.  Beyond
        the paper, ``set`` takes every other :class:`~common.link_params.LinkParams` field
        under its name: ``"gemodel": [p, r, 1-h, 1-k]`` (1 to 4 values, tc's defaults;
        null = off), ``"duplicate": P``, ``"delay_trace": FILE`` (read now, each link
        keeping its own direction's rows; null = back to eq. (2)),
        ``"delay_trace_mode": "replay" | "sample"``, ``"rate_kbit": R`` and
        ``"queue_packets": N`` (null = off). Each field goes to the stage of each link that
        declares it (:mod:`netem.stages`).

        Parameters
        ----------
        req : Any
            The decoded request (refused with a reply if it is not an object).
        now_ns : int
            The time now, ns.

        Returns
        -------
        dict
            The reply (``ok`` true with the result, or false with the error).
        """
        if not isinstance(req, dict):
            return _error("request must be a JSON object")
        cmd = req.get("cmd")
        if cmd == "stats":
            return {"ok": True, "cmd": "stats", "stats": self.stats()}
        if cmd in ("config", "get"):
            return {"ok": True, "cmd": cmd, "config": self.configs()}
        if cmd != "set":
            return _error(f"unknown cmd {cmd!r} (use set, stats, config)")
        direction = req.get("direction", "all")
        if direction in (None, "both", "all"):
            targets = list(self.links.values())
        elif isinstance(direction, str) and direction in self.links:
            targets = [self.links[direction]]
        else:
            return _error(f"unknown direction {direction!r}; links: {sorted(self.links)}")
        unknown = set(req) - {"cmd", "direction", *SET_FIELDS}
        if unknown:
            return _error(f"unknown fields {sorted(unknown)}")
        # Each field is checked by the one validator of the flags and the config
        # (common.link_params), then by every target's stages before changing any, so a set
        # is all or nothing.
        try:
            changes = LinkParams.changes_from_json(req)
        except LinkParamError as e:
            return _error(str(e))
        commits = []
        try:
            for link in targets:
                try:
                    new = link.params().changed(**changes)
                except LinkParamError as e:
                    raise ValueError(f"{link.direction}: {e}") from None
                commits.append(link.prepare(new, changes))
        except ValueError as e:
            return _error(str(e))
        for commit in commits:
            commit()
        return {
            "ok": True,
            "cmd": "set",
            "from_seq": {link.direction: link.received for link in targets},
            "t_ns": int(now_ns),
            "config": self.configs(),
        }

    def configs(self) -> dict[str, Any]:
        """Each link's current model parameters, by direction.

        Returns
        -------
        dict
            Direction -> :meth:`netem.link.Link.config`.
        """
        return {d: link.config() for d, link in self.links.items()}

    # -- reporting ------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """``{"links": {direction: Link.stats() + oversize}}``.

        Returns
        -------
        dict
            ``{"links": {direction: stats}}``.
        """
        out = {}
        for d, link in self.links.items():
            st = link.stats()
            st["oversize"] = self.oversize[d]
            out[d] = st
        return {"links": out}

