"""Deterministic discrete-event runner in virtual time.

It wires the sans-IO sensor node, the two network links (the same ``netem.Link`` the UDP
proxy uses) and the sans-IO base station together in memory; real encoded datagrams cross
the links. Event order at one instant: sensing (0), network releases and base-station sends
(1), actuation (2), so that with a zero-delay network (scenarios a, b, c) a measurement taken
at kNT is answered before the actuation at kNT, as the paper's delay-free loops assume. Time
is integer nanoseconds, so a run is bit-for-bit deterministic.

``faults=`` (:mod:`wsn_ugv.app.faults`) kills and restarts the emulated processes, as
``demo --fault`` does on the wall clock (docs/design.md, "Failure semantics").

The node and the station are driven through their :class:`common.core.Core` contract
(``receive_datagram``, ``datagrams_to_send``, ``next_event``; the node's slot in its two
halves, ``sample`` and ``actuate``, for the order above), and everything the run reports
comes from their events, never their lists: :class:`RunRecords` keeps them. Memory: a
one-lap run keeps every record (tests and ``--trace`` read them); a run of several laps
keeps rings, and what the indexes need streams into compact arrays, from which
:func:`summarize_run` computes the same numbers.
"""

from __future__ import annotations

import heapq
from array import array
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from base_station.station import BaseStation
from common import plugins
from common.auth import virtual_key
from common.config import ConfigError, Scenario, run_t_max
from common.costs import Costs
from common.energy import energy_summary, expand_sizes
from common.events import (
    DHatFinal,
    DHatRevised,
    MeasurementSent,
    MissionRestarted,
    OdometryRecorded,
    PacketFate,
    SampleTaken,
    SlotPlayed,
    StationStep,
)
from common.limits import RING
from common.link_params import LinkParams
from common.records import RecordLog
from common.system import T_NS_PER_S, System, build_system
from netem.link import Link, link_from_params
from sensor_node.node import SensorNode
from wsn_ugv.app.faults import Fault, Timeline, fault_effects
from wsn_ugv.app.summary import RunData, RunStats, figure_values, summarize_run, units

PRIO_FAULT, PRIO_SAMPLE, PRIO_NET, PRIO_ACT = -1, 0, 1, 2


def make_links(system: System, seed: int, keep_records: bool = True) -> tuple[Link, Link]:
    """The sensor-to-controller and controller-to-actuator links of a scenario: eq. (2)
    delays and eqs. (3)-(4) losses, and the impairments beyond the paper that
    ``network.sc``/``network.ca`` turn on (the same classes as the proxy's)."""
    net = system.cfg["network"]
    lk = system.cfg["link"]
    links = []
    for stream, d in enumerate(("sc", "ca")):
        if not system.scenario.network:
            links.append(
                Link(d, None, None, seed=seed, stream=stream, keep_records=keep_records)
            )
            continue
        try:
            params = LinkParams.from_toml(net[d])
            # The delay and loss laws: the plug-in [link] selects (the paper's (2), (3)-(4)
            # by default), built by the same call as the proxy's.
            model = plugins.build_link(lk["kind"], lk["params"], d, {
                k: getattr(params, k) for k in ("eta", "phi", "cap", "loss")
            })
            links.append(link_from_params(params, d, seed=seed, stream=stream, model=model,
                                          keep_records=keep_records))
        except ValueError as e:
            raise ConfigError(f"network.{d}: {e}") from None
    return links[0], links[1]


def _fates(link: Link) -> list[PacketFate]:
    """The fates of the datagram a link just received (its events: the releases of earlier
    calls are there too, and need nothing here)."""
    return [ev for ev in iter(link.next_event, None) if type(ev) is PacketFate]


@dataclass
class RunResult:
    """One virtual-time run: its figures (:mod:`wsn_ugv.app.summary`), the counters behind
    the ``"counts"`` ones, and the node, station and links it ran (for traces and tests)."""

    scenario: str
    seed: int
    stats: RunStats  # the "run" figures and the costs behind them
    t_start: float | None  # first command applied (the start-up wait over the network)
    packets: dict[str, dict[str, int]]
    dry_slots: int = 0
    round_trips: int = 0  # the actuator's, and those that came too late for their slot
    late_round_trips: int = 0
    lateness_ns: list[int] = field(default_factory=list)
    node: SensorNode | None = None
    station: BaseStation | None = None
    #: What the cores reported (their events): the traces and the report read these.
    records: RunRecords | None = None
    links: tuple[Link, Link] | None = None
    system: System | None = None
    energy: dict[str, Any] | None = None
    safe_stops: int = 0  # times the actuator's watchdog took over (every boot)
    safe_stop_s: float = 0.0  # time under the watchdog, s
    faults: list[dict[str, Any]] | None = None  # fault_effects, when faults were injected

    @property
    def costs(self) -> Costs:
        """J1-J4 (40)-(43) on the odometry pose."""
        return self.stats.costs

    @property
    def costs_true(self) -> Costs:
        """J1-J4 on the true pose."""
        return self.stats.costs_true

    @property
    def completed(self) -> bool:
        """Reached the path end within run.end_tolerance."""
        return self.stats.completed

    @property
    def reached(self) -> bool:
        """The base station declared the path end."""
        return self.stats.reached

    @property
    def t_done(self) -> float | None:
        """When the base station declared the path end, s."""
        return self.stats.t_done

    @property
    def disturbance_rms_error_ratio(self) -> float | None:
        """RMS(d-hat - d) / RMS(d) after 2 s, or None."""
        return self.stats.disturbance_rms_error_ratio

    @property
    def max_path_error_m(self) -> float | None:
        """The true robot's largest distance from the path, m."""
        return self.stats.max_path_error_m

    def counts(self) -> dict[str, Any]:
        """The counters of the ``"counts"`` figures (:data:`wsn_ugv.app.summary.COUNTS`)."""
        return {
            "dry_slots": self.dry_slots,
            "round_trips": self.round_trips,
            "late_round_trips": self.late_round_trips,
            "safe_stops": self.safe_stops,
            "safe_stop_s": self.safe_stop_s,
            "packets": self.packets,
        }

    def summary(self) -> dict[str, Any]:
        """The JSON of `wsn-ugv simulate --json`: every summary figure, then the sections
        (keys as documented in docs/usage.md, "Using it")."""
        extra: dict[str, Any] = {}
        if self.faults is not None:
            extra["faults"] = self.faults
        if self.node is not None and self.station is not None:
            # Every refusal by reason (the last boot of each, as the wall-clock summaries).
            extra["refused"] = {"sensor": self.node.refused(), "base": self.station.refused()}
        return {
            "scenario": self.scenario,
            "seed": self.seed,
            **figure_values(self.stats, self.counts()),
            "units": units(),
            "packets": self.packets,
            "energy": self.energy,
            **extra,
        }


class RunRecords:
    """What the cores of a virtual run said, kept from their events (never their lists).

    ``full`` (a one-lap run, or one with faults): every record, as the objects the events
    are: ``slots`` and ``samples`` of the last sensor boot (``boot_slots`` of each boot),
    ``steps`` of the last station (``station_steps`` of each), and the last mission's
    ``odometry`` (sample k -> pose) and ``d_hat`` (fast slot -> V) with every later value of
    a k or a slot replacing the earlier one, as the station's own dicts hold them. Otherwise
    rings of the newest :data:`RING` slots, samples and steps, and what
    :func:`summarize_run` needs as compact arrays (about 90 bytes per fast slot, no record
    objects); there a d-hat value is the one reported final (a re-run's revision is not
    applied, as in the wall-clock traces), and one recorder follows every boot.

    The runner feeds it with :meth:`take_node` and :meth:`take_station` after each call,
    and tells it of a new boot (:meth:`new_node`, :meth:`new_station`, with the station's
    view of a checkpoint restored from :meth:`station_view`).
    """

    def __init__(self, full: bool) -> None:
        self.full = full
        self._keep = None if full else RING
        self.boot_slots: list[RecordLog[SlotPlayed]] = []
        self.station_steps: list[RecordLog[StationStep]] = []
        self.samples: RecordLog[SampleTaken] = RecordLog(self._keep)
        self.odometry: dict[int, tuple[float, float, float]] = {}
        self.d_hat: dict[int, float] = {}
        self.slot = array("q")
        self.pose = array("d")
        self.d = array("d")
        self.u = array("d")
        self.w = array("d")
        self.odo_k = array("q")
        self.odo_p = array("d")
        self.dh_s = array("q")
        self.dh_v = array("d")
        self.new_node()
        self.new_station()

    # -- boots ------------------------------------------------------------------------
    def new_node(self) -> None:
        """A sensor boot: its slots and samples from now on are the last boot's."""
        self.boot_slots.append(RecordLog(self._keep))
        self.samples = RecordLog(self._keep)

    def new_station(
        self, view: tuple[dict[int, tuple[float, float, float]], dict[int, float]] | None = None
    ) -> None:
        """A station boot: its mission's results start from ``view`` (those of the checkpoint
        it restored, from :meth:`station_view` then) or afresh."""
        self.station_steps.append(RecordLog(self._keep))
        if self.full:
            odometry, d_hat = view if view is not None else ({}, {})
            self.odometry, self.d_hat = dict(odometry), dict(d_hat)

    def station_view(self) -> tuple[dict[int, tuple[float, float, float]], dict[int, float]]:
        """The mission's odometry and d-hat as the events said so far (a copy)."""
        return dict(self.odometry), dict(self.d_hat)

    # -- events -----------------------------------------------------------------------
    def take_node(self, events: Iterator[object]) -> Iterator[object]:
        """Keep the node's events; each is passed on (for the runner's own counts)."""
        full = self.full
        for ev in events:
            kind = type(ev)
            if kind is SlotPlayed:
                self.boot_slots[-1].append(ev)
                if not full:
                    self.slot.append(ev.slot)
                    self.pose.extend(ev.pose)
                    self.d.append(ev.d)
                    self.u.extend(ev.u)
                    self.w.extend(ev.w)
            elif kind is SampleTaken:
                self.samples.append(ev)
            yield ev

    def take_station(self, events: Iterator[object]) -> None:
        """Keep the station's events."""
        full = self.full
        for ev in events:
            kind = type(ev)
            if kind is StationStep:
                self.station_steps[-1].append(ev)
            elif kind is OdometryRecorded:
                if full:
                    self.odometry[ev.k] = ev.pose
                else:
                    self.odo_k.append(ev.k)
                    self.odo_p.extend(ev.pose)
            elif kind is DHatFinal or (kind is DHatRevised and full):
                if full:
                    self.d_hat[ev.slot] = ev.d_hat
                else:
                    self.dh_s.append(ev.slot)
                    self.dh_v.append(ev.d_hat)
            elif kind is MissionRestarted and full:
                # The station restarted its mission from a fresh state (a sensor reboot).
                self.odometry, self.d_hat = {}, {}

    # -- what the run reports ---------------------------------------------------------
    @property
    def slots(self) -> RecordLog[SlotPlayed]:
        """The last sensor boot's slots (all, or the newest :data:`RING`)."""
        return self.boot_slots[-1]

    @property
    def steps(self) -> RecordLog[StationStep]:
        """The last station's steps (all, or the newest :data:`RING`)."""
        return self.station_steps[-1]

    def motor_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The applied voltages, true wheel speeds and disturbance per slot (the energy):
        the last boot's, or (compact) every slot made."""
        if self.full:
            slots = self.slots
            if not slots:
                return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
            return (np.array([x.u for x in slots]), np.array([x.w for x in slots]),
                    np.array([x.d for x in slots]))
        u = np.frombuffer(self.u, dtype=float).reshape(-1, 2).copy()
        w = np.frombuffer(self.w, dtype=float).reshape(-1, 2).copy()
        return u, w, np.array(self.d, dtype=float)

    def data(
        self,
        node: SensorNode,
        station: BaseStation,
        sc_sends: Any,
        ca_sends: Any,
        t_end_ns: int,
    ) -> RunData:
        """The run as plain data for :func:`summarize_run`; first the station reports its
        d-hat values not final yet (the end of the run makes them so)."""
        station.flush_records()
        self.take_station(iter(station.next_event, None))
        if self.full:
            slots = self.slots
            odometry, d_hat = dict(self.odometry), dict(self.d_hat)
            slot = np.array([x.slot for x in slots], dtype=int)
            true_pose = np.array([x.pose for x in slots]) if slots else np.zeros((0, 3))
            true_d = np.array([x.d for x in slots])
        else:
            poses = np.frombuffer(self.odo_p, dtype=float).reshape(-1, 3)
            odometry = {int(k): tuple(map(float, p))
                        for k, p in zip(self.odo_k, poses, strict=True)}
            d_hat = {int(s): float(v) for s, v in zip(self.dh_s, self.dh_v, strict=True)}
            slot = np.array(self.slot, dtype=int)
            true_pose = np.frombuffer(self.pose, dtype=float).reshape(-1, 3).copy()
            true_d = np.array(self.d, dtype=float)
        ts = node.t_start_ns
        return RunData(
            odometry=odometry,
            done_k=station.done_k,
            d_hat=d_hat,
            slot=slot,
            true_pose=true_pose,
            true_d=true_d,
            final_xy=tuple(node.truth()[:2]),
            t_start=None if ts is None else (ts - node.t0_ns) / T_NS_PER_S,
            sc_sends=np.array(sc_sends, dtype=float) / T_NS_PER_S,
            ca_sends=np.array(ca_sends, dtype=float) / T_NS_PER_S,
            t_end=t_end_ns / T_NS_PER_S,
        )


class VirtualRunner:
    """Runs one scenario in virtual time (optionally with ``faults``, see the module doc).

    The datagrams are authenticated as on the wall clock (common.auth), with a key derived
    from the seed (:func:`common.auth.virtual_key`); ``auth=False`` runs the plain format.
    ``keep_records``: keep every record the cores report in memory (:class:`RunRecords`;
    the default for a one-lap run or a run with faults), or only rings of them (the
    default with ``run.laps`` > 1).
    """

    def __init__(
        self,
        system: System,
        seed: int,
        robot: str = "ugv1",
        faults: Sequence[Fault] = (),
        auth: bool = True,
        keep_records: bool | None = None,
    ) -> None:
        self.system = system
        self.seed = seed
        self.robot = robot
        self.key = virtual_key(seed) if auth else None
        if keep_records is None:
            # The recorder follows one node and one station: a run with restarts keeps all.
            keep_records = system.cfg["run"]["laps"] == 1 or bool(faults)
        self.keep_records = keep_records
        self.node = SensorNode(system, seed, robot, key=self.key)
        self.station = BaseStation(
            system, robot, key=self.key, keep=None if keep_records else RING
        )
        self.records = RunRecords(full=keep_records)
        self._ckpt_view: tuple[dict, dict] | None = None
        self.sc_link, self.ca_link = make_links(system, seed, keep_records=keep_records)
        self.compute_ns = (
            round(system.cfg["network"]["compute_delay"] * T_NS_PER_S)
            if system.scenario.network
            else 0
        )
        self._q: list[tuple[int, int, int, Callable[[int], None]]] = []
        self._n = 0
        self.now = 0
        self.sc_sends = array("q")
        self.ca_sends = array("q")
        # Datagram sizes, for the radio energy (common/energy.py): bytes, not just packets.
        self.sizes: dict[str, Counter[int]] = {
            k: Counter() for k in ("sc_sent", "sc_delivered", "ca_sent", "ca_delivered")
        }
        # Faults: every boot of each process, whether it is up, and the base's checkpoint.
        self.faults = list(faults)
        self.nodes = [self.node]
        self.stations = [self.station]
        self.alive = {"sensor": True, "base": True, "netem": True}
        self.checkpoint: bytes | None = None
        self.checkpoints = 0
        self._ckpt_ns: int | None = None
        self._period_ns = system.N * system.T_ns
        self._base_faults = any(f.proc == "base" for f in self.faults)

    def _at(self, t: int, prio: int, fn: Callable[[int], None]) -> None:
        heapq.heappush(self._q, (t, prio, self._n, fn))
        self._n += 1

    def _take_node(self, node: SensorNode) -> None:
        """The node's events after a call: the records, and the measurements' send times."""
        sends = self.sc_sends
        for ev in self.records.take_node(iter(node.next_event, None)):
            if type(ev) is MeasurementSent:
                sends.append(ev.t_ns)

    def _take_station(self, station: BaseStation) -> None:
        """The station's events after a call, to the records."""
        self.records.take_station(iter(station.next_event, None))

    # -- the wiring ---------------------------------------------------------------
    # Each event is bound to the boot of the process (node, station) or the links it
    # belongs to: after a kill it finds another object (or none) and does nothing.
    def _slot(self, t: int, node: SensorNode | None = None) -> None:
        node = node or self.node
        if node is not self.node or not self.alive["sensor"]:
            return
        node.sample(t)
        self._take_node(node)
        for data, _ in node.datagrams_to_send(t):
            self.sizes["sc_sent"][len(data)] += 1
            if self.alive["netem"]:
                link = self.sc_link
                link.receive_datagram(data, t)
                for rec in _fates(link):  # a copy, if duplicated, has its own
                    if not rec.dropped:
                        self._at(
                            rec.t_out_ns, PRIO_NET, lambda tt, ln=link: self._release_sc(tt, ln)
                        )
        self._at(t, PRIO_ACT, lambda tt, nd=node: self._actuate(tt, nd))

    def _actuate(self, t: int, node: SensorNode) -> None:
        if node is not self.node or not self.alive["sensor"]:
            return
        node.actuate(t)
        self._take_node(node)
        self._at(node.get_timer(), PRIO_SAMPLE, lambda tt, nd=node: self._slot(tt, nd))

    def _release_sc(self, t: int, link: Link) -> None:
        if link is not self.sc_link:
            return  # the proxy that held it was killed
        for data, _ in link.datagrams_to_send(t):
            self.sizes["sc_delivered"][len(data)] += 1
            if not self.alive["base"]:
                continue  # nobody listens
            station = self.station
            station.receive_datagram(data, t)
            self._take_station(station)
            for out, _ in station.datagrams_to_send(t):
                self._at(
                    t + self.compute_ns,
                    PRIO_NET,
                    lambda tt, out=out, st=station: self._send_ca(tt, out, st),
                )
            if self._base_faults and (
                self._ckpt_ns is None or t - self._ckpt_ns >= self._period_ns
            ):
                # As base_station/shell.py: at most once per NT, after a measurement.
                self.checkpoint = station.snapshot()
                # What a station restored from it reports from: the mission's results as
                # the events said them up to this instant.
                self._ckpt_view = self.records.station_view()
                self.checkpoints += 1
                self._ckpt_ns = t

    def _send_ca(self, t: int, data: bytes, station: BaseStation | None = None) -> None:
        if station is not None and (station is not self.station or not self.alive["base"]):
            return  # the base station died while computing
        self.ca_sends.append(t)
        self.sizes["ca_sent"][len(data)] += 1
        if not self.alive["netem"]:
            return
        link = self.ca_link
        link.receive_datagram(data, t)
        for rec in _fates(link):
            if not rec.dropped:
                self._at(rec.t_out_ns, PRIO_NET, lambda tt, ln=link: self._release_ca(tt, ln))

    def _release_ca(self, t: int, link: Link) -> None:
        if link is not self.ca_link:
            return
        for data, _ in link.datagrams_to_send(t):
            self.sizes["ca_delivered"][len(data)] += 1
            if self.alive["sensor"]:
                self.node.receive_datagram(data, t)
                self._take_node(self.node)

    # -- faults -----------------------------------------------------------------------
    def _fault(self, t: int, f: Fault) -> None:
        if f.what == "kill":
            self.alive[f.proc] = False
            if f.proc == "netem":
                # Whatever the proxy held is lost with it.
                self.sc_link, self.ca_link = make_links(self.system, self.seed)
            return
        self.alive[f.proc] = True
        if f.proc == "base":
            boot = len(self.stations)
            if self.checkpoint is None:
                st = BaseStation(self.system, self.robot, epoch=boot, key=self.key)
                self.records.new_station()
            else:
                st = BaseStation.restore(
                    self.system, self.checkpoint, self.robot, epoch=boot, key=self.key
                )
                self.records.new_station(self._ckpt_view)
            self.station = st
            self.stations.append(st)
        elif f.proc == "sensor":
            # A reboot: a new robot at the path start, a new epoch, slot 0 now.
            node = SensorNode(
                self.system, self.seed, self.robot, t0_ns=t, epoch=len(self.nodes), key=self.key
            )
            self.node = node
            self.nodes.append(node)
            self.records.new_node()
            self._at(t, PRIO_SAMPLE, lambda tt, nd=node: self._slot(tt, nd))
        else:  # netem: a new proxy, its links afresh
            self.sc_link, self.ca_link = make_links(self.system, self.seed)

    # -- running ----------------------------------------------------------------------
    def run(self) -> RunResult:
        """Run the events in time order until the path end (+ run.t_after_done) or t_max."""
        cfg = self.system.cfg["run"]
        t_max = round(run_t_max(self.system.cfg) * T_NS_PER_S)
        after = round(cfg["t_after_done"] * T_NS_PER_S)
        stop_at = t_max
        for f in self.faults:
            self._at(round(f.t * T_NS_PER_S), PRIO_FAULT, lambda tt, f=f: self._fault(tt, f))
        self._at(0, PRIO_SAMPLE, self._slot)
        period_ns = self._period_ns
        while self._q:
            t, _, _, fn = heapq.heappop(self._q)
            if t >= stop_at:
                break
            self.now = t
            fn(t)
            if self.station.done_k is not None and stop_at == t_max:
                stop_at = min(t_max, self.node.t0_ns + self.station.done_k * period_ns + after)
        t0 = self.node.t0_ns
        sc_sends, ca_sends = self.sc_sends, self.ca_sends
        if t0:
            # The costs are the last boot's mission, on its own timeline.
            sc_sends = [x - t0 for x in sc_sends if x >= t0]
            ca_sends = [x - t0 for x in ca_sends if x >= t0]
        res = collect(
            self.system,
            self.seed,
            self.node,
            self.station,
            (self.sc_link, self.ca_link),
            sc_sends,
            ca_sends,
            self.now - t0,
            self.records,
            sizes=self.sizes,
        )
        res.safe_stops = sum(n.watchdog.safe_stops for n in self.nodes)
        res.safe_stop_s = sum(n.watchdog.safe_stop_s for n in self.nodes)
        if self.faults:
            res.faults = fault_effects(self.faults, self.timeline())
        return res

    def timeline(self) -> Timeline:
        """Every boot's slots and every station's measurements, for fault_effects."""
        rec = self.records
        rows = [(s, b) for b, slots in enumerate(rec.boot_slots) for s in slots]
        return Timeline(
            t=np.array([s.t_ns / T_NS_PER_S for s, _ in rows]),
            boot=np.array([b for _, b in rows], dtype=int),
            kp=np.array([-1 if s.kp is None else s.kp for s, _ in rows], dtype=int),
            w=np.array([s.w for s, _ in rows]).reshape(-1, 2),
            safe=np.array([s.safe_stop for s, _ in rows], dtype=bool),
            meas_t=np.array(
                sorted(r.t_ns / T_NS_PER_S for steps in rec.station_steps for r in steps)
            ),
            T=self.system.T,
        )


def _packets(link: Link, sent: int) -> dict[str, int]:
    """Per direction: sent, dropped, delivered (copies included), reordered, duplicated
    (the copies made); sent - dropped + duplicated = delivered + those still in flight."""
    st = link.stats()
    return {
        "sent": sent,
        "dropped": st["dropped"],
        "delivered": st["delivered"],
        "reordered": st["reordered"],
        "duplicated": st["duplicated"],
    }


def collect(
    system: System,
    seed: int,
    node: SensorNode,
    station: BaseStation,
    links: tuple[Link, Link],
    sc_sends: Any,
    ca_sends: Any,
    t_end_ns: int,
    records: RunRecords,
    sizes: dict[str, Counter[int]] | None = None,
) -> RunResult:
    """The virtual runner's result: the shared statistics, the ``records`` it kept of the
    events of ``node`` and ``station`` (for the traces), and the objects."""
    data = records.data(node, station, sc_sends, ca_sends, t_end_ns)
    st = summarize_run(system, data)
    energy = None
    if sizes is not None:
        energy = run_energy(system, sizes, t_end_ns / T_NS_PER_S, records)
    return RunResult(
        scenario=system.scenario.name,
        seed=seed,
        stats=st,
        t_start=data.t_start,
        packets={"sc": _packets(links[0], len(sc_sends)), "ca": _packets(links[1], len(ca_sends))},
        dry_slots=node.buffer.dry_slots,
        round_trips=node.stats.round_trips,
        late_round_trips=node.stats.late_round_trips,
        lateness_ns=[x.now_ns - x.t_ns for x in records.slots],
        node=node,
        station=station,
        records=records,
        links=links,
        system=system,
        energy=energy,
    )


def run_energy(
    system: System,
    sizes: dict[str, Counter[int]],
    duration_s: float,
    records: RunRecords,
) -> dict[str, Any]:
    """The ``energy`` section of a run: the radios from the datagram sizes, the motors from
    the per-slot truth (common/energy.py) in the run's records."""
    u, w, d = records.motor_arrays()
    return energy_summary(
        system.cfg,
        expand_sizes(sizes["sc_sent"]),
        expand_sizes(sizes["ca_delivered"]),
        expand_sizes(sizes["ca_sent"]),
        expand_sizes(sizes["sc_delivered"]),
        duration_s,
        sum(sizes["sc_sent"].values()),
        u,
        w,
        d,
    )


def simulate(
    scenario: Scenario,
    seed: int,
    faults: Sequence[Fault] = (),
    keep_records: bool | None = None,
) -> RunResult:
    """One run of a scenario in virtual time (with ``faults``, see :mod:`wsn_ugv.app.faults`;
    ``keep_records`` as for :class:`VirtualRunner`)."""
    return VirtualRunner(
        build_system(scenario), seed, faults=faults, keep_records=keep_records
    ).run()
