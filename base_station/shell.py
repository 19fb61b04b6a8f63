"""`wsn-ugv base`: the base station as an asyncio process on the wall clock.

Event-driven: it waits for measurements (it has no deadlines of its own, so it needs no
precise timer), feeds each to the :class:`BaseStation` with its arrival time (a backlog
read at once as one batch) and sends the control packet the station has to send
(``datagrams_to_send``, the :class:`common.core.Core` pull) at once. It stops by itself
``run.t_after_done`` seconds after the path end (or on SIGINT/SIGTERM, or after
``--duration``), writing
``base_summary.json``. The per-measurement trace, the final odometry poses, the d-hat values
and the send times stream to ``base_steps.csv``, ``base_odometry.csv``, ``base_d_hat.csv``
and ``base_sends.csv``; the station keeps rings, so memory stays bounded however long the run.

Checkpoints: with ``--out`` (or ``--checkpoint FILE``) the whole state of the station
(:meth:`BaseStation.state`, in the file of :mod:`base_station.checkpoint`) is written
atomically after a measurement, at most once per NT, to ``OUT/base_checkpoint.msgpack``.
``--resume`` starts from it as a new boot epoch and appends to the traces: ``kill -9`` loses
at most the last NT (docs/design.md, "Failure semantics").
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import gc
import json
import os
import signal
import stat
import sys
import time
from collections import Counter
from pathlib import Path

from base_station import checkpoint
from base_station.station import BaseStation
from common.auth import auth_status
from common.config import load_config, resolve_scenario, run_t_max
from common.errors import CheckpointError, UsageError
from common.events import DHatFinal, OdometryRecorded, StationStep
from common.limits import RING
from common.stats import Reservoir, percentiles_ms
from common.system import System, build_system
from wsn_io.files import (
    CsvStream,
    flatten,
    next_boot_epoch,
    write_bytes_atomic,
    write_json_atomic,
)
from wsn_io.hostprobe import HostProbe, apply_realtime, undo_realtime
from wsn_io.keyfiles import key_from_args
from wsn_io.lifecycle import add_process_arguments, run_process
from wsn_io.transport import Transport, make_transport
from wsn_io.viz import sink_from_args

DEFAULT_LISTEN = "127.0.0.1:47103"
DEFAULT_PEER = "127.0.0.1:47102"
CHECKPOINT_NAME = "base_checkpoint.msgpack"
EPOCH_NAME = "base_boot_epoch"
REFUSED_EVERY_NS = 500_000_000  # the live view's refusal counts, at most this often


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of `wsn-ugv base` (and `python -m base_station`)."""
    add_process_arguments(
        p,
        DEFAULT_LISTEN,
        DEFAULT_PEER,
        "address for measurements",
        "where control packets go: the netem proxy or the sensor node",
        "folder for base_steps.csv, base_summary.json",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="give up after this many seconds (default laps x run.t_max + 10)",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=None,
        help="seconds to go on after the path end (default run.t_after_done)",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="FILE",
        help=f"checkpoint file, written at most once per NT (default OUT/{CHECKPOINT_NAME} "
        "with --out; none without)",
    )
    p.add_argument(
        "--epoch-file",
        default=None,
        metavar="FILE",
        help=f"where the last boot epoch is kept, so that epochs only go forward (default "
        f"OUT/{EPOCH_NAME} with --out, else FILE.epoch beside --checkpoint; none: the clock)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from the checkpoint (after a crash or kill -9); a missing checkpoint "
        "starts afresh with a warning",
    )


def checkpoint_bytes(station: BaseStation, now_ns: int, key: bytes | None) -> bytes:
    """The checkpoint file of ``station`` at ``now_ns`` (:func:`base_station.checkpoint.write`:
    with the pre-shared ``key``, sealed with the checkpoint key derived from it)."""
    return checkpoint.write(station.state(), now_ns, key)


def station_from_checkpoint(
    raw: bytes,
    system: System,
    robot: str,
    epoch: int,
    key: bytes | None,
    keep: int | None = RING,
) -> tuple[BaseStation, int | None]:
    """The station of a checkpoint file (any version :func:`base_station.checkpoint.read`
    reads) and the time it was written (informational: the writer's monotonic clock then).
    ValueError, with the reason, for any file that is not an intact checkpoint of this
    configuration and robot, whatever its bytes: with a key, a MAC that does not verify (any
    changed byte); then every field checked for type and range."""
    try:
        ck = checkpoint.read(raw, key)
        station = BaseStation(system, robot, epoch, key, keep=keep)
        station.load_state(checkpoint.from_plain(ck.state, station))
    except ValueError:
        raise
    except Exception as e:  # whatever the bytes: one clear line and exit 2, no traceback
        raise CheckpointError(f"not a checkpoint: {type(e).__name__}: {e}") from None
    return station, ck.t_ns


class BaseProcess:
    """The base station's shell: each measurement goes to :class:`BaseStation` with its
    arrival time, and the control packet it has to send (trigger (15)) is sent at once."""

    def __init__(self, args: argparse.Namespace) -> None:
        cfg = load_config(args.config)
        self.scenario = resolve_scenario(cfg, args.scenario)
        # No key (and no --insecure) is a usage error, exit 2: said before the controller
        # design (seconds of python-control), not after it.
        self.key = key_from_args(args, "base")
        self.system = build_system(self.scenario)
        self.args = args
        self.out = Path(args.out) if args.out else None
        self.checkpoint_path: Path | None = (
            Path(args.checkpoint)
            if args.checkpoint
            else (self.out / CHECKPOINT_NAME if self.out else None)
        )
        epoch_file = getattr(args, "epoch_file", None)
        if epoch_file is None:
            if self.out:
                epoch_file = self.out / EPOCH_NAME
            elif self.checkpoint_path is not None:
                epoch_file = self.checkpoint_path.with_name(self.checkpoint_path.name + ".epoch")
        # A new boot epoch at every start, resumed or not, larger than every earlier one
        # (persisted), so (epoch, seq) never repeats even if the clock steps back.
        self.epoch = next_boot_epoch(epoch_file, time.time_ns())
        self.compute_ns = Reservoir()
        # Datagram sizes, for the radio energy (common/energy.py); this boot's only.
        self.sizes: dict[str, Counter[int]] = {"sent": Counter(), "received": Counter()}
        self.checkpoints = 0
        self.checkpoint_ns = Reservoir()
        self._ckpt_ns: int | None = None
        self._period_ns = self.system.N * self.system.T_ns
        self.resumed_from: dict | None = None
        self._refused_logged_ns = -REFUSED_EVERY_NS
        self._refused_last: dict[str, int] = {}
        self.station = self._make_station(args)
        self.done_at: int | None = None
        self.sink = sink_from_args(args, "base", self.system.path.points, n=self.system.N)
        self._steps_csv: CsvStream | None = None
        self._sends_csv: CsvStream | None = None
        self._odo_csv: CsvStream | None = None
        self._dhat_csv: CsvStream | None = None

    def _consume(self) -> bool:
        """The station's events since the last call (a datagram's, after its reply went
        out): to the traces and the live view. Whether a measurement was processed."""
        # A row's epoch is the mission's (the sensor boot served): the read-back keeps the
        # last mission's rows only, as the station itself does after a resync.
        st = self.station
        epoch = st.sensor_epoch
        stepped = False
        for ev in iter(st.next_event, None):
            self.sink.log(ev)
            kind = type(ev)
            if kind is StationStep:
                stepped = True
                if self._steps_csv is not None:
                    self._steps_csv.write(flatten(ev))
            elif kind is OdometryRecorded:
                if self._odo_csv is not None:
                    p = ev.pose
                    self._odo_csv.write({"k": ev.k, "x": p[0], "y": p[1], "theta": p[2],
                                         "epoch": epoch})
            elif kind is DHatFinal and self._dhat_csv is not None:
                self._dhat_csv.write({"slot": ev.slot, "d_hat": ev.d_hat, "epoch": epoch})
        return stepped

    def _make_station(self, args: argparse.Namespace) -> BaseStation:
        """A fresh station, or (--resume) the one of the checkpoint; ValueError if unusable."""
        path = self.checkpoint_path
        if not args.resume:
            return BaseStation(self.system, args.robot, self.epoch, self.key, keep=RING)
        if path is None:
            raise UsageError("--resume needs --out or --checkpoint FILE")
        try:
            if not stat.S_ISREG(os.stat(path).st_mode):  # a FIFO would block the start
                raise CheckpointError(f"--resume: {path} is not a regular file")
            raw = path.read_bytes()
        except FileNotFoundError:
            print(f"base: warning: no checkpoint {path}: starting afresh", file=sys.stderr)
            return BaseStation(self.system, args.robot, self.epoch, self.key, keep=RING)
        except OSError as e:
            raise CheckpointError(f"--resume: cannot read {path}: {e.strerror or e}") from None
        try:
            station, t_ns = station_from_checkpoint(
                raw, self.system, args.robot, self.epoch, self.key, keep=RING
            )
        except ValueError as e:
            what = "authenticated" if self.key is not None else "unauthenticated: --insecure"
            raise CheckpointError(f"--resume: {path} ({what}): {e}; start without --resume, or "
                                  "with the key that wrote it") from None
        self.resumed_from = {
            "file": str(path),
            "checkpoint_ns": t_ns,
            "k": None if station.committed is None else station.committed.k,
        }
        return station

    def _checkpoint(self, now: int) -> None:
        """The whole state to the checkpoint file, atomically, at most once per NT."""
        if self.checkpoint_path is None:
            return
        if self._ckpt_ns is not None and now - self._ckpt_ns < self._period_ns:
            return
        t0 = time.perf_counter_ns()
        data = checkpoint_bytes(self.station, now, self.key)
        write_bytes_atomic(self.checkpoint_path, data)
        self._ckpt_ns = now
        self.checkpoints += 1
        self.checkpoint_ns.append(time.perf_counter_ns() - t0)

    def handle(
        self, data: bytes, now: int, transport: Transport, steps_csv: CsvStream | None
    ) -> None:
        """One datagram at ``now`` (ns): through the station, the reply sent, the step traced."""
        self.handle_batch([(data, now)], transport, steps_csv)

    def handle_batch(
        self, batch: list[tuple[bytes, int]], transport: Transport, steps_csv: CsvStream | None
    ) -> None:
        """Datagrams queued together (``(data, arrival_ns)``): the station answers only the
        newest measurement (:meth:`BaseStation.receive_batch`); the reply sent, the step
        traced."""
        st = self.station
        self._steps_csv = steps_csv
        for data, _ in batch:
            self.sizes["received"][len(data)] += 1
        now = batch[-1][1]
        st.receive_batch(batch)
        for pkt, _ in st.datagrams_to_send(now):
            transport.send(pkt)
            self.sizes["sent"][len(pkt)] += 1
            t = time.monotonic_ns()
            if self._sends_csv is not None:
                self._sends_csv.write({"t_ns": t})
        self.compute_ns.append(time.monotonic_ns() - now)
        # The traces after the reply, so that writing them never delays it.
        stepped = self._consume()
        if st.done_k is not None and self.done_at is None:
            self.done_at = now
        if stepped:
            # After the reply went out: the checkpoint is off the control path.
            self._checkpoint(now)
        if now - self._refused_logged_ns >= REFUSED_EVERY_NS:
            refused = st.refused()
            if refused != self._refused_last:
                self._refused_logged_ns, self._refused_last = now, refused
                self.sink.log_refused(now, refused)

    async def run(self) -> int:
        """Serve measurements until done (path end + linger), a signal or the duration."""
        args = self.args
        loop = asyncio.get_running_loop()
        cfg = self.system.cfg["run"]
        duration = (
            args.duration if args.duration is not None else run_t_max(self.system.cfg) + 10.0
        )
        linger = args.linger if args.linger is not None else cfg["t_after_done"]
        transport = make_transport(args, "base")
        self.transport = transport
        steps_csv = None
        if self.out:
            append = self.resumed_from is not None
            steps_csv = CsvStream(
                self.out / "base_steps.csv", list(flatten(_blank_step())), append=append
            )
            self._odo_csv = CsvStream(
                self.out / "base_odometry.csv", ["k", "x", "y", "theta", "epoch"], append=append
            )
            self._dhat_csv = CsvStream(
                self.out / "base_d_hat.csv", ["slot", "d_hat", "epoch"], append=append
            )
            self._sends_csv = CsvStream(self.out / "base_sends.csv", ["t_ns"], append=append)
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)

        lingering = False

        queued: list[tuple[bytes, int]] = []

        def flush() -> None:
            nonlocal lingering
            batch = queued[:]
            queued.clear()
            self.handle_batch(batch, transport, steps_csv)
            if self.done_at is not None and not lingering:
                lingering = True
                loop.call_later(linger, stop.set)

        def on_datagram(data: bytes, t_arrival: int) -> None:
            # The transport delivers what one read found, then the loop runs flush: a
            # backlog (after a stall) is one batch, answered once, for its newest sample.
            if not queued:
                loop.call_soon(flush)
            queued.append((data, t_arrival))

        transport.start(loop, on_datagram)
        self.realtime = apply_realtime("base", args.rt_priority, args.cpus)
        probe = HostProbe() if args.host_probe else None
        if probe is not None:
            probe.start()
        gc.collect()
        gc.freeze()
        t_begin = time.monotonic_ns()
        ready = {
            "listen": transport.local,
            "transport": transport.info(),
            "pid": os.getpid(),
            "epoch": self.epoch,
            "resumed": self.resumed_from,
        }
        print("base: ready " + json.dumps(ready), file=sys.stderr, flush=True)
        reason = "signal"
        try:
            await asyncio.wait_for(stop.wait(), duration)
            if self.done_at is not None:
                reason = "done"
        except TimeoutError:
            reason = "duration"
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
            transport.close()
            self.host = probe.stop() if probe is not None else None
            undo_realtime(self.realtime)
            self.sink.close()
            self.station.flush_records()
            self._consume()
            for f in (steps_csv, self._odo_csv, self._dhat_csv, self._sends_csv):
                if f:
                    f.close()
        summary = self.summary(reason, t_begin)
        if self.out:
            write_json_atomic(self.out / "base_summary.json", summary)
        st = self.station.stats
        if summary["auth"]["key_mismatch"]:
            print(
                "base: error: auth.key_mismatch: no measurement passed the MAC check; "
                "the sensor node has another key (or none)",
                file=sys.stderr,
            )
        print(
            f"base: stopped ({reason}); {st.received} measurements, {st.sent} packets sent, "
            f"rejected {sum(self.station.decoder.rejected.values())} datagrams",
            file=sys.stderr,
        )
        return 0

    def _read_back(self) -> tuple[dict[str, list], dict[str, float], list[int]]:
        """Odometry, d-hat and send times from the traces (not kept in memory)."""
        odometry: dict[str, list] = {}
        d_hat: dict[str, float] = {}
        sends: list[int] = []
        if self.out is None:
            return odometry, d_hat, sends
        # A row written again (after a resume) replaces the earlier one; a new epoch (a
        # sensor reboot: a new mission) starts afresh.
        for name, got, key, cols in (
            ("base_odometry.csv", odometry, "k", ("x", "y", "theta")),
            ("base_d_hat.csv", d_hat, "slot", ("d_hat",)),
        ):
            epoch = None
            with open(self.out / name, newline="") as f:
                for row in csv.DictReader(f):
                    if row["epoch"] != epoch:
                        got.clear()
                        epoch = row["epoch"]
                    vals = [float(row[c]) for c in cols]
                    got[row[key]] = vals if len(cols) > 1 else vals[0]
        with open(self.out / "base_sends.csv", newline="") as f:
            sends = [int(row["t_ns"]) for row in csv.DictReader(f)]
        return odometry, d_hat, sends

    def summary(self, reason: str, t_begin: int) -> dict:
        """The content of base_summary.json: why it stopped, packets, compute time, odometry."""
        st = self.station
        odometry, d_hat, sends = self._read_back()
        return {
            "process": "base",
            "scenario": self.scenario.name,
            "robot": st.robot,
            "reason": reason,
            "done_k": st.done_k,
            "received": st.stats.received,
            "stale": st.stats.stale,
            "sent": st.stats.sent,
            "input_gaps": st.stats.input_gaps,
            "watchdog_gaps": st.stats.watchdog_gaps,
            "old_epoch": st.stats.old_epoch,
            "resyncs": st.stats.resyncs,
            "out_of_order": st.stats.out_of_order,
            "play_delay_slots": st.play_delay.slots(),
            "epoch": st.epoch,
            "sensor_epoch": st.sensor_epoch,
            "resumed": self.resumed_from,
            "checkpoints": self.checkpoints,
            "checkpoint_ms": percentiles_ms(self.checkpoint_ns),
            "rejected": dict(st.decoder.rejected),
            # Every refusal by reason: the decoder's and the station's (implausible, ...).
            "refused": st.refused(),
            "superseded": st.stats.superseded,
            "auth": auth_status(st.decoder),
            "compute_ms": percentiles_ms(self.compute_ns),
            # The host's own timer beside the base station, same policy and CPUs, same run.
            "host": getattr(self, "host", None),
            "realtime": getattr(self, "realtime", None),
            "sends_ns": sends,
            "datagram_bytes": {k: dict(sorted(c.items())) for k, c in self.sizes.items()},
            "odometry": odometry,
            "d_hat": d_hat,
            "listen": self.transport.local,
            "transport": self.transport.info(),
            "rerun": self.sink.stats,
        }


def _blank_step() -> StationStep:
    return StationStep(
        k=0,
        t_ns=0,
        m=0,
        y=(0.0, 0.0),
        y_hat=(0.0, 0.0),
        d_hat=0.0,
        pose=(0.0, 0.0, 0.0),
        target=(0.0, 0.0),
        y_ref=(0.0, 0.0),
        u_first=(0.0, 0.0),
        sent=False,
        input_gap=False,
        done=False,
        epoch=0,
    )


def run(args: argparse.Namespace) -> int:
    """Run `wsn-ugv base` with parsed flags; the process's exit status."""
    return run_process("base", lambda: BaseProcess(args))


def main(argv: list[str] | None = None) -> int:
    """`python -m base_station`: parse ``argv`` and :func:`run`."""
    p = argparse.ArgumentParser(prog="python -m base_station", description=__doc__.split("\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))
