"""`wsn-ugv sensor`: the sensor node as an asyncio process on the wall clock.

The shell owns the transport (a UDP socket or a Zenoh session, wsn_io/transport.py)
and the clock; the :class:`SensorNode` owns everything else. Slot s is due at
``start + s T`` on CLOCK_MONOTONIC (absolute deadlines, so lateness never accumulates).
The shell waits on a timerfd armed with the absolute deadline and spins the last
``--spin-ms`` (the default loop wakes ~1 ms late), reading the transport every 100 us
of the spin, and once more at the instant, so that a packet that arrived before the
instant is in the buffer when the instant comes (and the read at the instant is a warm,
empty one).

Traces stream to ``--out`` (one flushed CSV row per slot, per sample and per
measurement sent), and a summary JSON is written on exit (SIGINT/SIGTERM,
``--duration`` or ``--stop-when FILE``). Memory stays bounded however long the run: the node
keeps rings of its records, the percentiles come from bounded reservoirs, and the
summary's per-slot truth and send times are read back from the traces at exit.

The shell drives the node through its :class:`common.core.Core` contract (``get_timer``,
``receive_datagram``, ``datagrams_to_send``, ``next_event``), with the slot split in the
node's three parts so that the actuation comes first: ``act``, ``sample``, ``advance``.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import gc
import json
import os
import signal
import sys
import time
from collections import Counter, deque
from dataclasses import fields
from pathlib import Path

from common.auth import auth_status
from common.config import load_config, resolve_scenario, run_t_max
from common.events import (
    EVENT_QUEUE_LEN,
    ControlReceived,
    MeasurementSent,
    SafeStop,
    SampleTaken,
    SlotPlayed,
)
from common.stats import Reservoir, percentiles_ms
from common.system import build_system
from sensor_node.node import SensorNode
from wsn_io.files import CsvStream, flatten, next_boot_epoch, write_json_atomic
from wsn_io.hostprobe import HostProbe, apply_realtime, host_ratio, undo_realtime
from wsn_io.keyfiles import key_from_args
from wsn_io.lifecycle import (
    StopFile,
    add_process_arguments,
    add_stop_when_argument,
    run_process,
)
from wsn_io.rtclock import DeadlineTimer, StallMonitor, set_gil_switch_interval
from wsn_io.transport import make_transport
from wsn_io.viz import sink_from_args

DEFAULT_LISTEN = "127.0.0.1:47100"
DEFAULT_PEER = "127.0.0.1:47101"
EPOCH_NAME = "sensor_boot_epoch"
REFUSED_EVERY_NS = 500_000_000  # the live view's refusal counts, at most this often
# A datagram read during the spin is handed to the node at once only while the deadline is
# at least this far: its decode, MAC check and buffer update must not delay the actuation
# (a control packet of the default plan took 0.3-0.6 ms here, its code cold after the idle
# slot, against well under 0.1 ms in a virtual run's hot loop).
EARLY_RECEIVE_GUARD_NS = 800_000
# At most this many datagrams are handed to the node between the deadline and the actuation
# (the rest right after it): a stream of control packets brings about one per period.
MAX_BEFORE_ACT = 8
# The actuator's SCHED_FIFO priority where permitted: its spin is short (--spin-ms per slot).
DEFAULT_RT_PRIORITY = 10


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of `wsn-ugv sensor` (and `python -m sensor_node`)."""
    add_process_arguments(
        p,
        DEFAULT_LISTEN,
        DEFAULT_PEER,
        "address for control packets",
        "where measurements go: the netem proxy or the base station",
        "folder for traces and sensor_summary.json",
        rt_default=DEFAULT_RT_PRIORITY,
    )
    p.add_argument("--seed", type=int, default=None, help="seed (default: run.seed)")
    p.add_argument(
        "--start-ns",
        type=int,
        default=None,
        help="CLOCK_MONOTONIC time of slot 0 (default: ready + --start-delay)",
    )
    p.add_argument(
        "--start-delay",
        type=float,
        default=0.5,
        help="seconds from start-up to slot 0 when --start-ns is not given (default 0.5)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="stop after this many seconds from slot 0 (default laps x run.t_max + 5)",
    )
    p.add_argument(
        "--epoch-file",
        default=None,
        metavar="FILE",
        help=f"where the last boot epoch is kept, so that epochs only go forward whatever the "
        f"clock does (default OUT/{EPOCH_NAME} with --out; none: the clock)",
    )
    add_stop_when_argument(p, "checked after a slot's work, at most every 0.2 s")
    p.add_argument(
        "--spin-ms",
        type=float,
        default=1.5,
        help="busy-wait the last this many ms before each slot (default 1.5)",
    )


def split_at_instant(
    items: list[tuple[bytes, int]], deadline_ns: int, most: int = MAX_BEFORE_ACT
) -> tuple[list[tuple[bytes, int]], list[tuple[bytes, int]]]:
    """The datagrams read at an actuation instant, in arrival order: those the node gets
    before it acts (arrived by the deadline, as in virtual time) and those after. At most
    ``most`` go before: a flood that arrived during the spin is handled after the
    actuation, so it costs the flood's slots their lateness bound, not the actuation."""
    before: list[tuple[bytes, int]] = []
    for i, item in enumerate(items):
        if item[1] > deadline_ns or len(before) >= most:
            return before, items[i:]
        before.append(item)
    return before, []


class SensorProcess:
    """The sensor node's shell: a :class:`SensorNode` driven slot by slot at T on
    CLOCK_MONOTONIC, its measurements (13) sent and its control packets received."""

    def __init__(self, args: argparse.Namespace) -> None:
        cfg = load_config(args.config)
        self.scenario = resolve_scenario(cfg, args.scenario)
        self.system = build_system(self.scenario)
        self.seed = cfg["run"]["seed"] if args.seed is None else args.seed
        self.args = args
        self.out = Path(args.out) if args.out else None
        self._receipts_csv: CsvStream | None = None
        # The events of the datagrams received since the last slot's tracing, each with the
        # time the shell read its datagram (bounded as the node's own queue).
        self._received: deque[tuple[object, int]] = deque(maxlen=EVENT_QUEUE_LEN)
        self.slots = 0  # slots played (the node keeps none: its events say each one)
        self.watchdog: list[dict] = []  # the watchdog's stops and resumes, from its events
        # Before any socket: no key (and no --insecure) is a usage error, exit 2.
        self.key = key_from_args(args, "sensor")
        self.lateness_ns = Reservoir()
        self.host: dict | None = None
        self.realtime: dict = {}
        self._sleeping = False
        self._refused_logged_ns = -REFUSED_EVERY_NS
        self._refused_last: dict[str, int] = {}
        # Datagram sizes sent and received, for the radio energy (common/energy.py): a
        # histogram, so it stays a few entries long however long the run.
        self.sizes: dict[str, Counter[int]] = {"sent": Counter(), "received": Counter()}

    async def run(self) -> int:
        """Run the slots until the duration ends or a signal comes; 0, or 2 on a bad start."""
        args = self.args
        loop = asyncio.get_running_loop()
        transport = make_transport(args, "sensor")
        self.transport = transport
        # The live view first: opening it imports rerun (seconds on a loaded machine), and
        # slot 0 is --start-delay after the process is ready, not after it started.
        sink = sink_from_args(args, "sensor", self.system.path.points, n=self.system.N)
        self.sink = sink
        now = time.monotonic_ns()
        start = args.start_ns if args.start_ns is not None else now + int(args.start_delay * 1e9)
        if start < now:
            print(
                f"sensor: error: --start-ns is {(now - start) / 1e6:.1f} ms in the past",
                file=sys.stderr,
            )
            sink.close()
            transport.close()
            return 2
        # A new boot epoch at every start (a robot reboot), larger than every earlier one
        # (persisted): the base station answers it from a fresh state, and packets computed
        # for an earlier boot are never played.
        epoch_file = args.epoch_file or (self.out / EPOCH_NAME if self.out else None)
        try:
            self.epoch = next_boot_epoch(epoch_file, time.time_ns())
        except (ValueError, OSError) as e:
            print(f"sensor: error: {e}", file=sys.stderr)
            sink.close()
            transport.close()
            return 2
        node = SensorNode(self.system, self.seed, args.robot, t0_ns=start, epoch=self.epoch,
                          key=self.key)
        self.node = node
        duration = (
            args.duration if args.duration is not None else (run_t_max(self.system.cfg) + 5.0)
        )
        end_ns = start + int(duration * 1e9)
        spin_ns = int(args.spin_ms * 1e6)
        slots_csv = samples_csv = sends_csv = None
        if self.out:
            slots_csv = CsvStream(self.out / "sensor_slots.csv", list(flatten(_blank(SlotPlayed))))
            samples_csv = CsvStream(
                self.out / "sensor_samples.csv", list(flatten(_blank(SampleTaken)))
            )
            sends_csv = CsvStream(self.out / "sensor_sends.csv", ["t_ns"])
            # When each control packet reached the robot (t_ns: the kernel's receive stamp)
            # and when the shell handed it to the node (read_ns: the slot it plays from is
            # the first actuation after it): with the proxy's and the base station's
            # timestamps, this explains every slot of a wall-clock run.
            self._receipts_csv = CsvStream(self.out / "sensor_receipts.csv",
                                           ["t_ns", "k", "seq", "read_ns"])
        stop = asyncio.Event()
        stop_file = StopFile(args.stop_when)
        me = asyncio.current_task()

        def on_signal() -> None:
            # Cancel the sleep at once; a slot being processed finishes first.
            stop.set()
            if me is not None and self._sleeping:
                me.cancel()

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal)
        self._csv = {k: f for k, f in ((SlotPlayed, slots_csv), (SampleTaken, samples_csv)) if f}
        self._sends_csv = sends_csv
        transport.start(loop, self._receive)
        self.realtime = apply_realtime("sensor", args.rt_priority, args.cpus)
        set_gil_switch_interval()
        timer = DeadlineTimer(loop)
        # The summary lists the first 100 stalls and counts them all; keep no more.
        monitor = StallMonitor(period_s=0.01, threshold_ms=5.0, max_stalls=100)
        monitor.start()
        probe = HostProbe() if args.host_probe else None
        if probe is not None:
            probe.start()
        # Start-up garbage is long-lived; a full collection mid-run costs ~20 ms.
        gc.collect()
        gc.freeze()
        ready = {
            "listen": transport.local,
            "transport": transport.info(),
            "start_ns": start,
            "pid": os.getpid(),
            "timer": timer.backend,
            "epoch": self.epoch,
            "gil_switch_interval_s": sys.getswitchinterval(),
        }
        print("sensor: ready " + json.dumps(ready), file=sys.stderr, flush=True)
        try:
            while not stop.is_set():
                deadline = node.get_timer()
                if deadline >= end_ns:
                    break
                # Awaited inline (not through asyncio.wait): when the spin ends, this code
                # runs at once instead of one loop iteration (~0.1 ms) later.
                self._sleeping = True
                early: list[tuple[bytes, int]] = []

                def poll(now: int, deadline: int = deadline,
                         early: list[tuple[bytes, int]] = early) -> None:
                    # The loop is blocked while spinning: read what arrives meanwhile with
                    # its time, and hand it to the node at once while the deadline is far
                    # enough for its cost; nearer, it waits for the actuation instant.
                    for item in transport.drain():
                        if not early and (deadline - time.monotonic_ns()
                                          > EARLY_RECEIVE_GUARD_NS):
                            self._receive(*item)
                        else:
                            early.append(item)

                try:
                    now = await timer.sleep_until(deadline, spin_ns, poll)
                except asyncio.CancelledError:
                    break
                finally:
                    self._sleeping = False
                # The actuation instant first: packets that arrived before it must be in
                # the buffer; one that arrived after it is for the next slot, as in
                # virtual time.
                before, later = split_at_instant(early + transport.drain(), deadline)
                for d, t_arrival in before:
                    self._receive(d, t_arrival)
                t_act = time.monotonic_ns()
                node.act(t_act)
                # Then the sample of the same instant (the plant is still at the slot
                # start) and the rest of the slot's work.
                node.sample(now)
                for data, _ in node.datagrams_to_send(now):
                    transport.send(data)
                    self.sizes["sent"][len(data)] += 1
                node.advance()
                for d, t_arrival in later:
                    self._receive(d, t_arrival)
                # The slot's events (the datagrams are out): traces and the live view.
                self._consume()
                if stop_file.due(t_act):
                    print(f"sensor: {args.stop_when} written: stopping", file=sys.stderr)
                    break
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
            monitor.stop()
            self.host = probe.stop() if probe is not None else None
            undo_realtime(self.realtime)
            timer.close()
            transport.close()
            self._consume()  # what came in after the last slot
            sink.close()
            for f in (slots_csv, samples_csv, sends_csv, self._receipts_csv):
                if f:
                    f.close()
        self._wake_late = timer.lateness_ns
        summary = self.summary(start, monitor)
        if self.out:
            write_json_atomic(self.out / "sensor_summary.json", summary)
        lat = summary["lateness_ms"]
        if summary["auth"]["key_mismatch"]:
            print(
                "sensor: error: auth.key_mismatch: no control packet passed the MAC check; "
                "the base station has another key (or none)",
                file=sys.stderr,
            )
        print(
            f"sensor: {self.slots} slots, lateness p50 {lat['p50']:.3f} ms "
            f"p99 {lat['p99']:.3f} ms max {lat['max']:.3f} ms; "
            f"{summary['stalls']['stalls']} host stalls > 5 ms; "
            f"{_host_line(summary['host'], summary['lateness_over_host_p99'])}; "
            f"rejected {sum(summary['rejected'].values())} datagrams",
            file=sys.stderr,
        )
        return 0

    def _consume(self) -> None:
        """The node's events since the last call: to the traces and the live view (those
        of the datagrams received first, in the order the node made them)."""
        received = self._received
        while received:
            self._trace(*received.popleft())
        for ev in iter(self.node.next_event, None):
            self._trace(ev, None)

    def _trace(self, ev: object, read_ns: int | None) -> None:
        """One event of the node; ``read_ns``: when the shell read the datagram it is of."""
        self.sink.log(ev)
        kind = type(ev)
        out = self._csv.get(kind)
        if out is not None:
            out.write(flatten(ev))
        if kind is SlotPlayed:
            self.slots += 1
            self.lateness_ns.append(ev.now_ns - ev.t_ns)
        elif kind is MeasurementSent and self._sends_csv:
            self._sends_csv.write({"t_ns": ev.t_ns})
        elif kind is ControlReceived and self._receipts_csv:
            # When each control packet reached the robot, played or not.
            read = ev.t_ns if read_ns is None else read_ns
            self._receipts_csv.write({"t_ns": ev.t_ns, "k": ev.k, "seq": ev.seq,
                                      "read_ns": read})
        elif kind is SafeStop:
            t = ev.slot * self.node.T_ns / 1e9
            self.watchdog.append({"slot": ev.slot, "t": t, "kind": ev.kind, "reason": ev.reason})
            print(f"sensor: watchdog {ev.kind} ({ev.reason}) at t = {t:.1f} s", file=sys.stderr)

    def _receive(self, data: bytes, now: int) -> None:
        """A datagram arrived: hand it to the node (its events go out with the slot's)."""
        node = self.node
        # Every datagram that reached the radio costs its reception, whatever it holds.
        self.sizes["received"][len(data)] += 1
        read_ns = time.monotonic_ns()
        node.receive_datagram(data, now)
        # Its events now, with the time it was read (for sensor_receipts.csv); they are
        # traced with the slot's. A stamp before the instant does not make a packet read
        # before it (the kernel stamps it before its receive path runs, which a loaded host
        # may defer).
        self._received.extend((ev, read_ns) for ev in iter(node.next_event, None))
        if now - self._refused_logged_ns >= REFUSED_EVERY_NS:
            refused = node.refused()
            if refused != self._refused_last:
                self._refused_logged_ns, self._refused_last = now, refused
                self.sink.log_refused(now, refused)

    def summary(self, start: int, monitor: StallMonitor) -> dict:
        """The content of sensor_summary.json: timing, packets, RTT (1) and the true path."""
        node = self.node
        truth, sends = self._read_back(start)
        ts = node.t_start_ns
        return {
            "process": "sensor",
            "scenario": self.scenario.name,
            "seed": self.seed,
            "robot": node.robot,
            "start_ns": start,
            "slots": self.slots,
            "lateness_ms": percentiles_ms(self.lateness_ns),
            # The timer's own part of it: from the deadline to the end of the wait.
            "wake_lateness_ms": percentiles_ms(self._wake_late),
            "stalls": monitor.summary(),
            # The host's own timer beside the actuator, same policy and CPUs, same run.
            "host": self.host,
            "lateness_over_host_p99": (
                None if self.host is None
                else host_ratio(_p99_us(self.lateness_ns), self.host)
            ),
            "realtime": self.realtime,
            "rtt_ms": percentiles_ms(node.stats.rtt_ns),
            "round_trips": node.stats.round_trips,
            "late_round_trips": node.stats.late_round_trips,
            "sent": node.stats.sent,
            "control_received": node.stats.control_received,
            "control_stale": node.stats.control_stale,
            "control_implausible": node.stats.control_implausible,
            "control_expired": node.stats.control_expired,
            "control_outdated": node.stats.control_outdated,
            # Control packets answering an earlier boot of this node (never played).
            "old_epoch": node.stats.control_old_epoch,
            "epoch": node.epoch,
            "safe_stops": node.watchdog.safe_stops,
            "safe_stop_s": node.watchdog.safe_stop_s,
            "watchdog": self.watchdog,
            "dry_slots": node.buffer.dry_slots,
            "superseded": node.buffer.superseded,
            "rejected": dict(node.decoder.rejected),
            # Every refusal by reason: the decoder's and the node's own (control_*).
            "refused": node.refused(),
            "auth": auth_status(node.decoder),
            "t_start": None if ts is None else (ts - start) / 1e9,
            "sends": sends,
            "datagram_bytes": {k: dict(sorted(c.items())) for k, c in self.sizes.items()},
            "truth": {**truth, "final_xy": list(node.truth()[:2])},
            "listen": self.transport.local,
            "transport": self.transport.info(),
            "rerun": self.sink.stats,
        }


    def _read_back(self, start: int) -> tuple[dict[str, list], list[float]]:
        """The per-slot truth and the send times, from the traces (not kept in memory)."""
        truth: dict[str, list] = {"slot": [], "pose": [], "d": [], "u": [], "w": []}
        sends: list[float] = []
        if self.out is None:
            return truth, sends
        with open(self.out / "sensor_slots.csv", newline="") as f:
            for row in csv.DictReader(f):
                truth["slot"].append(int(row["slot"]))
                truth["pose"].append([float(row[f"pose_{c}"]) for c in ("x", "y", "theta")])
                truth["d"].append(float(row["d"]))
                truth["u"].append([float(row["u_r"]), float(row["u_l"])])
                truth["w"].append([float(row["w_r"]), float(row["w_l"])])
        with open(self.out / "sensor_sends.csv", newline="") as f:
            sends = [(int(row["t_ns"]) - start) / 1e9 for row in csv.DictReader(f)]
        return truth, sends


def _host_line(host: dict | None, ratio: float | None) -> str:
    tw = (host or {}).get("timer_wake_us") or {}
    if tw.get("p99") is None:
        return "no host probe"
    r = "-" if ratio is None else f"{ratio:.2f}"
    return f"host timer p99 {tw['p99'] / 1e3:.3f} ms (lateness p99 / host p99 {r})"


def _p99_us(r: Reservoir) -> float | None:
    p99 = r.summary(1e-3)["p99"]
    return None if p99 is None else float(p99)


def _blank(cls: type) -> object:
    """An instance with placeholder values, to read the CSV header off flatten()."""
    vals = {}
    for f in fields(cls):
        vals[f.name] = (
            (0.0, 0.0, 0.0)
            if f.name == "pose"
            else ((0.0, 0.0) if f.name in ("u", "w", "y") else 0)
        )
    return cls(**vals)


def run(args: argparse.Namespace) -> int:
    """Run `wsn-ugv sensor` with parsed flags; the process's exit status."""
    return run_process("sensor", lambda: SensorProcess(args))


def main(argv: list[str] | None = None) -> int:
    """`python -m sensor_node`: parse ``argv`` and :func:`run`."""
    p = argparse.ArgumentParser(prog="python -m sensor_node", description=__doc__.split("\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))
