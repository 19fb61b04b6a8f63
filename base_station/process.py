"""`wsn-ugv base`: the base station as an asyncio process on the wall clock.

Event-driven: it waits for measurements (it has no deadlines of its own, so it
needs no precise timer), feeds each to the :class:`BaseStation` with its arrival
time and sends the control packet the station returns at once. It stops by
itself ``run.t_after_done`` seconds after the path end was reached (or on
SIGINT/SIGTERM, or after ``--duration``), writing ``base_summary.json``; the
per-measurement trace streams to ``base_steps.csv`` as it goes.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import os
import signal
import sys
import time
from pathlib import Path

from base_station.station import BaseStation, StepRecord
from common.config import load_config, resolve_scenario
from common.stats import percentiles_ms
from common.system import build_system
from wsn_ugv.shell.files import CsvStream, flatten, write_json_atomic
from wsn_ugv.shell.lifecycle import add_process_arguments, run_process
from wsn_ugv.shell.transport import Transport, make_transport
from wsn_ugv.shell.viz import sink_from_args

DEFAULT_LISTEN = "127.0.0.1:47103"
DEFAULT_PEER = "127.0.0.1:47102"


def add_arguments(p: argparse.ArgumentParser) -> None:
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
        help="give up after this many seconds (default run.t_max + 10)",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=None,
        help="seconds to go on after the path end (default run.t_after_done)",
    )


class BaseProcess:
    def __init__(self, args: argparse.Namespace) -> None:
        cfg = load_config(args.config)
        self.scenario = resolve_scenario(cfg, args.scenario)
        self.system = build_system(self.scenario)
        self.args = args
        self.out = Path(args.out) if args.out else None
        self.station = BaseStation(self.system, args.robot)
        self.sends_ns: list[int] = []
        self.compute_ns: list[int] = []
        self.done_at: int | None = None
        self.sink = sink_from_args(args, "base", self.system.path.points, n=self.system.N)

    def handle(
        self, data: bytes, now: int, transport: Transport, steps_csv: CsvStream | None
    ) -> None:
        st = self.station
        n = len(st.steps)
        out = st.receive_datagram(data, now)
        for pkt in out:
            transport.send(pkt)
            self.sends_ns.append(time.monotonic_ns())
        self.compute_ns.append(time.monotonic_ns() - now)
        for rec in st.steps[n:]:
            self.sink.log_step(
                rec.k, rec.t_ns, rec.y_hat, rec.y_ref, rec.d_hat, rec.pose, rec.sent, rec.m
            )
            if rec.sent:
                self.sink.log_packet(now, "ca", "sent", st.seq - 1)
            if steps_csv is not None:
                steps_csv.write(flatten(rec))
        if st.done_k is not None and self.done_at is None:
            self.done_at = now

    async def run(self) -> int:
        args = self.args
        loop = asyncio.get_running_loop()
        cfg = self.system.cfg["run"]
        duration = args.duration if args.duration is not None else cfg["t_max"] + 10.0
        linger = args.linger if args.linger is not None else cfg["t_after_done"]
        transport = make_transport(args, "base")
        self.transport = transport
        steps_csv = None
        if self.out:
            steps_csv = CsvStream(self.out / "base_steps.csv", list(flatten(_blank_step())))
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)

        lingering = False

        def on_datagram(data: bytes, t_arrival: int) -> None:
            nonlocal lingering
            self.handle(data, t_arrival, transport, steps_csv)
            if self.done_at is not None and not lingering:
                lingering = True
                loop.call_later(linger, stop.set)

        transport.start(loop, on_datagram)
        gc.collect()
        gc.freeze()
        t_begin = time.monotonic_ns()
        ready = {"listen": transport.local, "transport": transport.info(), "pid": os.getpid()}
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
            self.sink.close()
            if steps_csv:
                steps_csv.close()
        summary = self.summary(reason, t_begin)
        if self.out:
            write_json_atomic(self.out / "base_summary.json", summary)
        st = self.station.stats
        print(
            f"base: stopped ({reason}); {st.received} measurements, {st.sent} packets sent, "
            f"rejected {sum(self.station.decoder.rejected.values())} datagrams",
            file=sys.stderr,
        )
        return 0

    def summary(self, reason: str, t_begin: int) -> dict:
        st = self.station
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
            "out_of_order": st.stats.out_of_order,
            "play_delay_slots": st.play_delay.slots(),
            "rejected": dict(st.decoder.rejected),
            "compute_ms": percentiles_ms(self.compute_ns),
            "sends_ns": self.sends_ns,
            "odometry": {str(k): list(v) for k, v in st.odometry.items()},
            "d_hat": {str(k): v for k, v in st.d_hat.items()},
            "listen": self.transport.local,
            "transport": self.transport.info(),
            "rerun": self.sink.stats,
        }


def _blank_step() -> StepRecord:
    return StepRecord(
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
    )


def run(args: argparse.Namespace) -> int:
    return run_process("base", lambda: BaseProcess(args))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m base_station", description=__doc__.split("\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))
