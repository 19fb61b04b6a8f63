"""Deterministic discrete-event runner in virtual time.

It wires the sans-IO sensor node, the two network links (the same ``netem.Link`` the UDP
proxy uses) and the sans-IO base station together in memory; real encoded datagrams cross
the links. Event order at one instant: sensing (0), network releases and base-station sends
(1), actuation (2), so that with a zero-delay network (scenarios a, b, c) a measurement taken
at kNT is answered before the actuation at kNT, as the paper's delay-free loops assume. Time
is integer nanoseconds, so a run is bit-for-bit deterministic.

``faults=`` (:mod:`wsn_ugv.app.faults`) kills and restarts the emulated processes, as
``demo --fault`` does on the wall clock (docs/design.md, "Failure semantics"). Memory: a
one-lap run keeps every record of the cores (tests and ``--trace`` read them); a run of
several laps keeps rings, and what the indexes need streams into compact arrays
(:class:`_Recorder`), from which :func:`summarize_run` computes the same numbers.
"""

from __future__ import annotations

import heapq
from array import array
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from base_station.station import BaseStation
from common import plugins
from common.auth import virtual_key
from common.config import ConfigError, Scenario, run_t_max
from common.costs import Costs, cost_indexes
from common.energy import energy_summary, expand_sizes
from common.events import DHatFinal, MeasurementSent, OdometryRecorded, PacketFate, SlotPlayed
from common.link_params import LinkParams
from common.system import T_NS_PER_S, System, build_system
from netem.link import Link, link_from_params
from sensor_node.node import SensorNode
from wsn_ugv.app.faults import Fault, Timeline, fault_effects

PRIO_FAULT, PRIO_SAMPLE, PRIO_NET, PRIO_ACT = -1, 0, 1, 2


# Records kept in memory by a bounded run: the newest this many slots, samples, steps and
# sensing periods of odometry and d-hat.
RING = 64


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
    """One virtual-time run: its indexes, packets and the node and station it ran."""

    scenario: str
    seed: int
    completed: bool
    reached: bool  # the base station declared the path end
    t_done: float | None
    t_start: float | None  # first command applied (the start-up wait over the network)
    costs: Costs
    costs_true: Costs
    packets: dict[str, dict[str, int]]
    disturbance_rms_error_ratio: float | None
    max_path_error_m: float | None = None
    dry_slots: int = 0
    late_fraction: float | None = None
    lateness_ns: list[int] = field(default_factory=list)
    node: SensorNode | None = None
    station: BaseStation | None = None
    links: tuple[Link, Link] | None = None
    system: System | None = None
    energy: dict[str, Any] | None = None
    safe_stops: int = 0  # times the actuator's watchdog took over (every boot)
    safe_stop_s: float = 0.0  # time under the watchdog, s
    faults: list[dict[str, Any]] | None = None  # fault_effects, when faults were injected

    def summary(self) -> dict[str, Any]:
        """The JSON of `wsn-ugv simulate --json` (keys as documented in the README)."""
        extra: dict[str, Any] = {"safe_stops": self.safe_stops, "safe_stop_s": self.safe_stop_s}
        if self.faults is not None:
            extra["faults"] = self.faults
        if self.node is not None and self.station is not None:
            # Every refusal by reason (the last boot of each, as the wall-clock summaries).
            extra["refused"] = {"sensor": self.node.refused(), "base": self.station.refused()}
        return {
            "scenario": self.scenario,
            "seed": self.seed,
            **index_fields(self.costs, self.costs_true),
            "completed": self.completed,
            "reached_end": self.reached,
            "t_done": self.t_done,
            "t_start": self.t_start,
            "packets": self.packets,
            "disturbance_rms_error_ratio": self.disturbance_rms_error_ratio,
            "max_path_error_m": self.max_path_error_m,
            "dry_slots": self.dry_slots,
            "late_fraction": self.late_fraction,
            "energy": self.energy,
            **extra,
        }


def index_fields(costs: Costs, costs_true: Costs) -> dict[str, Any]:
    """The cost-index keys of every summary, virtual or wall clock (one place, one spelling)."""
    return {
        "J1": costs.J1,
        "J2": costs.J2,
        "J3": costs.J3,
        "J4": costs.J4,
        "J1_true": costs_true.J1,
        "J2_true": costs_true.J2,
        "l": costs.l,
        "NoT": costs.NoT,
        "NoT_TTC": costs.NoT_TTC,
        "units": {"J1": "mm", "J2": "mm", "J3": "s", "J4": "%"},
    }


class _Recorder:
    """What :func:`summarize_run` needs from a run, streamed into compact arrays.

    The node's slots and the station's odometry and final d-hat arrive as the cores'
    events (:meth:`take`); only numbers are kept (no record objects), so a run of many laps costs
    about 90 bytes per fast slot, and :meth:`data` rebuilds the very arrays
    :meth:`RunData.from_objects` would.
    """

    def __init__(self) -> None:
        self.slot = array("q")
        self.pose = array("d")
        self.d = array("d")
        self.u = array("d")
        self.w = array("d")
        self.odo_k = array("q")
        self.odo_p = array("d")
        self.dh_s = array("q")
        self.dh_v = array("d")
        self._take = {SlotPlayed: self._slot, OdometryRecorded: self._odometry,
                      DHatFinal: self._d_hat}

    def take(self, ev: object) -> None:
        """One event of the node or the station (the others are not needed here)."""
        f = self._take.get(type(ev))
        if f is not None:
            f(ev)

    def _slot(self, rec: SlotPlayed) -> None:
        self.slot.append(rec.slot)
        self.pose.extend(rec.pose)
        self.d.append(rec.d)
        self.u.extend(rec.u)
        self.w.extend(rec.w)

    def motor_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The applied voltages, true wheel speeds and disturbance per slot (the energy)."""
        u = np.frombuffer(self.u, dtype=float).reshape(-1, 2).copy()
        w = np.frombuffer(self.w, dtype=float).reshape(-1, 2).copy()
        return u, w, np.array(self.d, dtype=float)

    def _odometry(self, ev: OdometryRecorded) -> None:
        self.odo_k.append(ev.k)
        self.odo_p.extend(ev.pose)

    def _d_hat(self, ev: DHatFinal) -> None:
        self.dh_s.append(ev.slot)
        self.dh_v.append(ev.d_hat)

    def data(
        self,
        node: SensorNode,
        station: BaseStation,
        sc_sends: Any,
        ca_sends: Any,
        t_end_ns: int,
    ) -> RunData:
        station.flush_records()
        for ev in iter(station.next_event, None):
            self.take(ev)
        poses = np.frombuffer(self.odo_p, dtype=float).reshape(-1, 3)
        odometry = {int(k): tuple(map(float, p)) for k, p in zip(self.odo_k, poses, strict=True)}
        d_hat = {int(s): float(v) for s, v in zip(self.dh_s, self.dh_v, strict=True)}
        ts = node.t_start_ns
        return RunData(
            odometry=odometry,
            done_k=station.done_k,
            d_hat=d_hat,
            slot=np.array(self.slot, dtype=int),
            true_pose=np.frombuffer(self.pose, dtype=float).reshape(-1, 3).copy(),
            true_d=np.array(self.d, dtype=float),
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
    ``keep_records``: keep every record of the cores in memory (the default for a
    one-lap run or a run with faults), or only rings of them (the default with
    ``run.laps`` > 1).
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
        keep = None if keep_records else RING
        self.node = SensorNode(system, seed, robot, key=self.key, keep=keep)
        self.station = BaseStation(system, robot, key=self.key, keep=keep)
        self.recorder = None if keep_records else _Recorder()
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

    def _take(self, core: SensorNode | BaseStation) -> None:
        """A core's events after a call: the send times, and the recorder's numbers."""
        rec = self.recorder
        for ev in iter(core.next_event, None):
            if type(ev) is MeasurementSent:
                self.sc_sends.append(ev.t_ns)
            elif rec is not None:
                rec.take(ev)

    # -- the wiring ---------------------------------------------------------------
    # Each event is bound to the boot of the process (node, station) or the links it
    # belongs to: after a kill it finds another object (or none) and does nothing.
    def _slot(self, t: int, node: SensorNode | None = None) -> None:
        node = node or self.node
        if node is not self.node or not self.alive["sensor"]:
            return
        data = node.sample(t)
        self._take(node)
        if data is not None:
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
        self._take(node)
        self._at(node.get_timer(), PRIO_SAMPLE, lambda tt, nd=node: self._slot(tt, nd))

    def _release_sc(self, t: int, link: Link) -> None:
        if link is not self.sc_link:
            return  # the proxy that held it was killed
        for data, _ in link.datagrams_to_send(t):
            self.sizes["sc_delivered"][len(data)] += 1
            if not self.alive["base"]:
                continue  # nobody listens
            station = self.station
            answers = station.receive_datagram(data, t)
            self._take(station)
            for out in answers:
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
                self._take(self.node)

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
            else:
                st = BaseStation.restore(
                    self.system, self.checkpoint, self.robot, epoch=boot, key=self.key
                )
            self.station = st
            self.stations.append(st)
        elif f.proc == "sensor":
            # A reboot: a new robot at the path start, a new epoch, slot 0 now.
            node = SensorNode(
                self.system, self.seed, self.robot, t0_ns=t, epoch=len(self.nodes), key=self.key
            )
            self.node = node
            self.nodes.append(node)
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
            sizes=self.sizes,
            recorder=self.recorder,
        )
        res.safe_stops = sum(n.watchdog.safe_stops for n in self.nodes)
        res.safe_stop_s = sum(n.watchdog.safe_stop_s for n in self.nodes)
        if self.faults:
            res.faults = fault_effects(self.faults, self.timeline())
        return res

    def timeline(self) -> Timeline:
        """Every boot's slots and every station's measurements, for fault_effects."""
        rows = [(s, b) for b, n in enumerate(self.nodes) for s in n.slots]
        return Timeline(
            t=np.array([s.t_ns / T_NS_PER_S for s, _ in rows]),
            boot=np.array([b for _, b in rows], dtype=int),
            kp=np.array([-1 if s.kp is None else s.kp for s, _ in rows], dtype=int),
            w=np.array([s.w for s, _ in rows]).reshape(-1, 2),
            safe=np.array([s.safe_stop for s, _ in rows], dtype=bool),
            meas_t=np.array(
                sorted(r.t_ns / T_NS_PER_S for st in self.stations for r in st.steps)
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


@dataclass
class RunData:
    """What one run leaves behind, as plain data, whichever shell ran it.

    The virtual runner builds it from the sans-IO objects; the wall-clock demo
    builds it from the processes' summaries. :func:`summarize_run` turns it into
    the indexes, so both modes compute them with the same code. Times are seconds
    on the sensor node's timeline (slot 0 at t = 0).
    """

    odometry: dict[int, tuple[float, float, float]]  # base station's final pose per sample k
    done_k: int | None  # sample at which the base station reached the path end
    d_hat: dict[int, float]  # final disturbance estimate per fast slot
    slot: np.ndarray  # fast-slot indices of the truth trace
    true_pose: np.ndarray  # (S, 3) true pose at each slot start
    true_d: np.ndarray  # (S,) true disturbance at each slot
    final_xy: tuple[float, float]  # true position when the run ended
    t_start: float | None  # first command applied
    sc_sends: np.ndarray  # measurement send times
    ca_sends: np.ndarray  # control send times
    t_end: float

    @classmethod
    def from_objects(
        cls,
        node: SensorNode,
        station: BaseStation,
        sc_sends: list[int],
        ca_sends: list[int],
        t_end_ns: int,
    ) -> RunData:
        """What a run left in a node and a station (and the send times), as plain data."""
        slots = node.slots
        ts = node.t_start_ns
        return cls(
            odometry=dict(station.odometry),
            done_k=station.done_k,
            d_hat=dict(station.d_hat),
            slot=np.array([x.slot for x in slots], dtype=int),
            true_pose=np.array([x.pose for x in slots]) if slots else np.zeros((0, 3)),
            true_d=np.array([x.d for x in slots]),
            final_xy=tuple(node.truth()[:2]),
            t_start=None if ts is None else (ts - node.t0_ns) / T_NS_PER_S,
            sc_sends=np.array(sc_sends, dtype=float) / T_NS_PER_S,
            ca_sends=np.array(ca_sends, dtype=float) / T_NS_PER_S,
            t_end=t_end_ns / T_NS_PER_S,
        )


@dataclass(frozen=True)
class RunStats:
    """J1-J4 (40)-(43) on the odometry and on the true pose, completion, the d-hat metric."""

    costs: Costs
    costs_true: Costs
    completed: bool
    reached: bool
    t_done: float | None
    disturbance_rms_error_ratio: float | None
    max_path_error_m: float | None = None  # the true robot's largest distance from the path


def summarize_run(system: System, data: RunData) -> RunStats:
    """J1-J4 on both poses, completion and the disturbance metric, for any shell."""
    cfg = system.cfg
    period = cfg["run"]["cost_period"]
    Tk = system.T * system.N
    t_done = None if data.done_k is None else data.done_k * Tk
    odo_k = sorted(data.odometry)
    if odo_k:
        odo_t = np.array([k * Tk for k in odo_k])
        odo_p = np.array([data.odometry[k] for k in odo_k])
    else:
        odo_t, odo_p = np.zeros(1), np.array([system.pose0])
    true_t = data.slot * system.T
    send_t = np.concatenate([data.sc_sends, data.ca_sends])
    args = (t_done, period, send_t, system.T, data.t_end, data.t_start)
    costs = cost_indexes(system.path, odo_t, odo_p, *args)
    costs_true = cost_indexes(system.path, true_t, data.true_pose, *args)
    reached = t_done is not None
    err = float(np.hypot(*(np.asarray(data.final_xy) - system.path.end)))
    completed = reached and err <= cfg["run"]["end_tolerance"]
    ratio = None
    if system.scenario.filter and system.scenario.disturbance:
        ratio = disturbance_error_ratio(data, system, t_skip=2.0)
    max_err = (
        float(np.max(system.path.distance(data.true_pose[:, :2])))
        if len(data.true_pose)
        else None
    )
    return RunStats(costs, costs_true, completed, reached, t_done, ratio, max_err)


def collect(
    system: System,
    seed: int,
    node: SensorNode,
    station: BaseStation,
    links: tuple[Link, Link],
    sc_sends: Any,
    ca_sends: Any,
    t_end_ns: int,
    sizes: dict[str, Counter[int]] | None = None,
    recorder: _Recorder | None = None,
) -> RunResult:
    """The virtual runner's result: the shared statistics plus the objects for traces."""
    if recorder is None:
        data = RunData.from_objects(node, station, sc_sends, ca_sends, t_end_ns)
    else:
        data = recorder.data(node, station, sc_sends, ca_sends, t_end_ns)
    st = summarize_run(system, data)
    rt = node.stats.round_trips
    energy = None
    if sizes is not None:
        energy = run_energy(system, sizes, node, t_end_ns / T_NS_PER_S, recorder)
    return RunResult(
        scenario=system.scenario.name,
        seed=seed,
        completed=st.completed,
        reached=st.reached,
        t_done=st.t_done,
        t_start=data.t_start,
        costs=st.costs,
        costs_true=st.costs_true,
        packets={"sc": _packets(links[0], len(sc_sends)), "ca": _packets(links[1], len(ca_sends))},
        disturbance_rms_error_ratio=st.disturbance_rms_error_ratio,
        max_path_error_m=st.max_path_error_m,
        dry_slots=node.buffer.dry_slots,
        late_fraction=node.stats.late_round_trips / rt if rt else None,
        lateness_ns=[x.now_ns - x.t_ns for x in node.slots],
        node=node,
        station=station,
        links=links,
        system=system,
        energy=energy,
    )


def run_energy(
    system: System,
    sizes: dict[str, Counter[int]],
    node: SensorNode,
    duration_s: float,
    recorder: _Recorder | None = None,
) -> dict[str, Any]:
    """The ``energy`` section of a run: the radios from the datagram sizes, the motors from
    the per-slot truth (common/energy.py), from the records or the compact recorder."""
    if recorder is not None:
        u, w, d = recorder.motor_arrays()
    else:
        slots = node.slots
        u = np.array([x.u for x in slots]) if slots else np.zeros((0, 2))
        w = np.array([x.w for x in slots]) if slots else np.zeros((0, 2))
        d = np.array([x.d for x in slots]) if slots else np.zeros(0)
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


def disturbance_error_ratio(data: RunData, system: System, t_skip: float) -> float | None:
    """RMS(d-hat - d) / RMS(d) over the fast slots after t_skip, d-hat as finally estimated."""
    skip = round(t_skip / system.T)
    d_true = {int(s): float(d) for s, d in zip(data.slot, data.true_d, strict=True) if s >= skip}
    common = [s for s in sorted(data.d_hat) if s in d_true]
    if not common:
        return None
    d = np.array([d_true[s] for s in common])
    dh = np.array([data.d_hat[s] for s in common])
    rms_d = float(np.sqrt(np.mean(d * d)))
    if rms_d == 0:
        return None
    return float(np.sqrt(np.mean((dh - d) ** 2)) / rms_d)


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
