"""An in-memory loop for tests: a sensor node and a base station joined by two links.

Like h11's ``ConnectionPair``, :class:`Loop` wires the two sans-IO endpoints together
with no socket and no clock, so a test can drive a run to any instant, look at every
datagram that crossed each link, inject its own datagrams and carry on. It uses only
public interfaces: ``SensorNode`` and ``BaseStation`` through their contract
(``receive_datagram``, ``datagrams_to_send``, ``get_timer``, ``next_event``; the node's
``sample`` and ``actuate``), ``netem.Link``, the station's ``InputsRebuilt`` events and the
node's ``SlotPlayed`` and ``SampleTaken`` and the station's ``StationStep`` events
(``slots``, ``samples``, ``steps``).

The event order at one instant is the virtual-time runner's (``wsn_ugv.app.sim``):
sensing, then network releases and base-station sends, then actuation; ``tests/wsn_ugv/
app/test_sim.py::test_the_test_loop_is_the_virtual_runner`` checks that a Loop run is the
simulator's, bit for bit.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from base_station.station import BaseStation
from common.events import InputsRebuilt, PacketFate, SampleTaken, SlotPlayed, StationStep
from common.system import T_NS_PER_S, System
from common.wire import Decoder, Measurement
from netem.link import Link
from sensor_node.node import SensorNode
from wsn_ugv.app.sim import make_links

PRIO_SAMPLE, PRIO_NET, PRIO_ACT = 0, 1, 2


def _fate(link: Link) -> PacketFate:
    """The fate of the datagram ``link`` just received (its first PacketFate event)."""
    return next(ev for ev in iter(link.next_event, None) if type(ev) is PacketFate)


@dataclass(frozen=True)
class Rebuild:
    """One rebuild by the station of the inputs the actuator applied at slots s0..s1-1."""

    s0: int
    s1: int
    u: np.ndarray  # (s1 - s0) x 2
    gap: bool  # the station said it could not know some slot's input


class Loop:
    """A SensorNode and a BaseStation over two netem Links, in virtual time (int ns).

    ``sc_link`` / ``ca_link`` replace the scenario's links (``make_links``).
    ``lose_sample(k)``, if given, loses measurement k on the way to the station on top
    of the link's own model (a deterministic outage); the measurement still counts as
    sent. Times are nanoseconds; :meth:`run` takes seconds and can be called again to
    go on.
    """

    def __init__(
        self,
        system: System,
        seed: int,
        *,
        sc_link: Link | None = None,
        ca_link: Link | None = None,
        lose_sample: Callable[[int], bool] | None = None,
    ) -> None:
        self.system = system
        self.node = SensorNode(system, seed)
        self.station = BaseStation(system)
        sc, ca = make_links(system, seed)
        self.sc = sc_link or sc
        self.ca = ca_link or ca
        self.lose_sample = lose_sample
        net = system.cfg["network"]
        self.compute_ns = (
            round(net["compute_delay"] * T_NS_PER_S) if system.scenario.network else 0
        )
        self.now = 0
        # Every datagram with its time: put on a link (sent) and handed to the far end.
        self.sc_sent: list[tuple[int, bytes]] = []
        self.sc_delivered: list[tuple[int, bytes]] = []
        self.ca_sent: list[tuple[int, bytes]] = []
        self.ca_delivered: list[tuple[int, bytes]] = []
        self.rebuilds: list[Rebuild] = []
        self.slots: list[SlotPlayed] = []  # every slot the node played
        self.samples: list[SampleTaken] = []  # every sample it took
        self.steps: list[StationStep] = []  # every step of the station
        self._decoder = Decoder(Measurement)
        self._q: list[tuple[int, int, int, Callable[[int], None]]] = []
        self._n = 0
        self._at(0, PRIO_SAMPLE, self._slot)

    # -- what a test reads --------------------------------------------------------
    def delivered_k(self) -> list[int]:
        """The sample index of every measurement handed to the station, in order."""
        return [self._decoder.decode(d).k for _, d in self.sc_delivered]

    # -- driving ------------------------------------------------------------------
    def run(self, t_end_s: float) -> Loop:
        """Handle every event before t_end_s (seconds); the rest stays queued."""
        t_end = round(t_end_s * T_NS_PER_S)
        while self._q and self._q[0][0] < t_end:
            t, _, _, fn = heapq.heappop(self._q)
            self.now = t
            fn(t)
        return self

    def to_station(self, data: bytes, now_ns: int) -> list[bytes]:
        """Hand the station a datagram of the test's own; its answers are not sent on."""
        self.station.receive_datagram(data, now_ns)
        self._take()
        return [d for d, _ in self.station.datagrams_to_send(now_ns)]

    # -- the wiring (the order of wsn_ugv.app.sim.VirtualRunner) -------------------
    def _at(self, t: int, prio: int, fn: Callable[[int], None]) -> None:
        heapq.heappush(self._q, (t, prio, self._n, fn))
        self._n += 1

    def _take(self) -> None:
        """The station's events after a call: its steps and rebuilds of the actuator's
        inputs."""
        for ev in iter(self.station.next_event, None):
            if type(ev) is StationStep:
                self.steps.append(ev)
            elif isinstance(ev, InputsRebuilt):
                s0, u = ev.first_slot, ev.inputs
                self.rebuilds.append(Rebuild(s0, s0 + len(u), np.array(u, copy=True), ev.gap))

    def _take_node(self) -> None:
        """The node's events after a call: the slots it played and the samples it took."""
        for ev in iter(self.node.next_event, None):
            if type(ev) is SlotPlayed:
                self.slots.append(ev)
            elif type(ev) is SampleTaken:
                self.samples.append(ev)

    def _slot(self, t: int) -> None:
        self.node.sample(t)
        self._take_node()
        for data, _ in self.node.datagrams_to_send(t):
            self.sc_sent.append((t, data))
            lost = self.lose_sample is not None and self.lose_sample(self.node.k_sampled)
            if not lost:
                self.sc.receive_datagram(data, t)
                rec = _fate(self.sc)
                if not rec.dropped:
                    self._at(rec.t_out_ns, PRIO_NET, self._release_sc)
        self._at(t, PRIO_ACT, self._actuate)

    def _actuate(self, t: int) -> None:
        self.node.actuate(t)
        self._take_node()
        self._at(self.node.get_timer(), PRIO_SAMPLE, self._slot)

    def _release_sc(self, t: int) -> None:
        for data, _ in self.sc.datagrams_to_send(t):
            self.sc_delivered.append((t, data))
            self.station.receive_datagram(data, t)
            self._take()
            for out, _ in self.station.datagrams_to_send(t):
                self._at(t + self.compute_ns, PRIO_NET, lambda tt, out=out: self._send_ca(tt, out))

    def _send_ca(self, t: int, data: bytes) -> None:
        self.ca_sent.append((t, data))
        self.ca.receive_datagram(data, t)
        rec = _fate(self.ca)
        if not rec.dropped:
            self._at(rec.t_out_ns, PRIO_NET, self._release_ca)

    def _release_ca(self, t: int) -> None:
        for data, _ in self.ca.datagrams_to_send(t):
            self.ca_delivered.append((t, data))
            self.node.receive_datagram(data, t)
            self._take_node()
