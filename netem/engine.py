"""The netem engine: the emulated network of one proxy or relay, sans-IO.

A :class:`NetemEngine` holds the :class:`netem.link.Link` of each direction (``sc``, ``ca``,
or one named link) and is what the UDP proxy and the Zenoh relay drive: datagrams go in with
their arrival time (:meth:`~NetemEngine.receive_datagram`), the earliest release comes out of
:meth:`~NetemEngine.get_timer`, the due datagrams out of :meth:`~NetemEngine.handle_timer`,
and the live reconfiguration of ``netem-ctl`` goes through :meth:`~NetemEngine.handle_command`.
What became of each datagram comes out as typed events (:mod:`common.events`:
:class:`~common.events.PacketFate` at arrival, :class:`~common.events.PacketReleased`,
:class:`~common.events.Oversize`), pulled with :meth:`~NetemEngine.next_event`.
It never reads a clock or touches a socket; the ports pass time and bytes in.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from common.events import EventQueue, EventSource, Oversize, PacketFate, PacketReleased
from common.limits import MAX_DATAGRAM
from common.link_params import SET_FIELDS, LinkParamError, LinkParams
from netem.delay_trace import TraceDelay
from netem.link import Link

__all__ = ["NetemEngine", "NetemEvent", "Release", "SET_FIELDS"]

#: One released datagram: its direction, its bytes and its record (t_out_ns = scheduled).
Release = tuple[str, bytes, PacketFate]

#: The events a :class:`NetemEngine` emits (:meth:`NetemEngine.next_event`).
NetemEvent = PacketFate | PacketReleased | Oversize

#: The paper's parameters, which a plug-in link model replaces.
PAPER_FIELDS = frozenset(n for n, p in LinkParams.params().items() if p.paper)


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

    # -- events ---------------------------------------------------------------------------

    # -- data path ------------------------------------------------------------------------

    def receive_datagram(self, direction: str, data: bytes, now_ns: int) -> list[PacketFate]:
        """Accept one datagram of ``direction`` arriving at ``now_ns``.

        Returns the records it produced (empty for an oversize datagram): a dropped record
        is final at once, the others are released later by :meth:`handle_timer`. Each is
        also an event, and so is an oversize datagram (:class:`common.events.Oversize`).
        """
        link = self.links[direction]
        if len(data) > MAX_DATAGRAM:
            self.oversize[direction] += 1
            self._events.push(Oversize(direction, now_ns, len(data)))
            return []
        recs = link.receive(data, now_ns)
        push = self._events.push
        for rec in recs:
            push(rec)
        return recs

    def get_timer(self) -> int | None:
        """The earliest pending release of all links, ns, or None if nothing is pending."""
        t: int | None = None
        for link in self.links.values():
            lt = link.get_timer()
            if lt is not None and (t is None or lt < t):
                t = lt
        return t

    def handle_timer(self, now_ns: int, lead_ns: dict[str, int] | None = None) -> list[Release]:
        """Every datagram due by ``now_ns`` (by ``now_ns + lead_ns[direction]`` for the
        directions in ``lead_ns``: a shell releasing early by its own send cost), in (release
        time, direction order, seq) order."""
        lead = lead_ns or {}
        due = [
            (rec.t_out_ns, i, rec.seq, (rec.direction, data, rec))
            for i, (d, link) in enumerate(self.links.items())
            for rec, data in link.pop_due(now_ns + lead.get(d, 0))
        ]
        if len(due) > 1:
            due.sort(key=lambda x: x[:3])
        out = [x[3] for x in due]
        push = self._events.push
        for _, _, rec in out:
            push(PacketReleased(rec, now_ns))
        return out

    def pending(self) -> list[PacketFate]:
        """The records not yet released, each link's in release order (shutdown accounting)."""
        return [rec for link in self.links.values() for rec, _ in link.pending()]

    # -- control --------------------------------------------------------------------------

    def handle_command(self, req: Any, now_ns: int) -> dict[str, Any]:
        """Apply one control request (a decoded JSON object) at ``now_ns``; return the reply.

        ``{"cmd": "set", "direction": D, "eta": .., "phi": .., "cap": .., "loss": ..}``
        changes the named link (or all, when ``direction`` is omitted, ``both`` or ``all``)
        for the datagrams that arrive afterwards, all or nothing; ``{"cmd": "config"}``
        returns the configuration; ``{"cmd": "stats"}`` the engine's statistics.  Beyond
        the paper, ``set`` also takes ``"gemodel": [p, r, 1-h, 1-k]`` (1 to 4 values, tc's
        defaults; null = off), ``"duplicate": P``, ``"delay_trace": FILE`` (read now, each
        link keeping its own direction's rows; null = back to eq. (2)) and
        ``"delay_trace_mode": "replay" | "sample"``.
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
        # (common.link_params), then against every target before changing any, so a set is
        # all or nothing.
        try:
            changes = LinkParams.changes_from_json(req)
        except LinkParamError as e:
            return _error(str(e))
        traces: dict[str, TraceDelay | None] = {}
        try:
            for link in targets:
                cfg = link.config()
                if "model" in cfg:  # a plug-in's delay and loss (common.plugins.LinkModel)
                    if PAPER_FIELDS & changes.keys():
                        raise ValueError(f"{link.direction}: the link model is the plug-in "
                                         f"{cfg['model']}: eta, phi, cap and loss cannot be set")
                    cfg = {k: v for k, v in cfg.items() if k not in PAPER_FIELDS}
                try:
                    new = LinkParams.from_json(cfg).changed(**changes)
                except LinkParamError as e:
                    raise ValueError(f"{link.direction}: {e}") from None
                if "delay_trace" in changes:
                    traces[link.direction] = None if new.delay_trace is None else (
                        TraceDelay.from_file(new.delay_trace, link.direction,
                                             new.delay_trace_mode))
                elif "delay_trace_mode" in changes and link.delay_trace is None:
                    raise ValueError(f"{link.direction}: no delay trace to set the mode of "
                                     "(give delay_trace too)")
        except ValueError as e:
            return _error(str(e))
        kw: dict[str, Any] = {
            arg: changes[key] for key, arg in (("eta", "eta_s"), ("phi", "phi_s"),
                                               ("cap", "cap_s"), ("loss", "loss"),
                                               ("gemodel", "gemodel"), ("duplicate", "duplicate"),
                                               ("delay_trace_mode", "delay_trace_mode"))
            if key in changes
        }
        from_seq = {}
        for link in targets:
            extra: dict[str, Any] = {}
            if link.direction in traces:
                extra["delay_trace"] = traces[link.direction]
            link.reconfigure(**kw, **extra)
            from_seq[link.direction] = link.stats()["received"]
        return {
            "ok": True,
            "cmd": "set",
            "from_seq": from_seq,
            "t_ns": int(now_ns),
            "config": self.configs(),
        }

    def configs(self) -> dict[str, Any]:
        """Each link's current model parameters, by direction."""
        return {d: link.config() for d, link in self.links.items()}

    # -- reporting ------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """``{"links": {direction: Link.stats() + oversize}}``."""
        out = {}
        for d, link in self.links.items():
            st = link.stats()
            st["oversize"] = self.oversize[d]
            out[d] = st
        return {"links": out}

