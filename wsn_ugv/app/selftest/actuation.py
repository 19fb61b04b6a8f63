"""The actuation section: how late the sensor node acts, and whose the lateness is.

The real sensor node and base station (UDP on loopback, free ports) run for
``SECONDS * ctx.scale`` s of slots. At each slot deadline the node's timer wakes (a timerfd
then a spin, wsn_io/rtclock.py: the host's share) and the slot's own work follows before
the actuation (the control packets due, the buffer: the product's share); the sensor's
summary has both, beside the host probe it ran in the same run (``host``: the timer
wake-up of a probe at the actuator's policy, one level above it, on its CPUs). The
per-slot lateness comes from sensor_slots.csv; the split is read from the summary's
percentiles, as benchmarks/bench_demo.py reads it.

The long budget adds what the suite's wall-clock tests measured before they became gross
guards (docs/testing.md): what the spin's reads buy, the slots a control packet reached in
the spin against those none did, with a relay that holds each packet until just before a
deadline (tests/sensor_node/test_shell_spin.py); the DeadlineTimer's lateness and the
spin's poll count beside a probe in the same process (tests/wsn_io/test_rtclock.py); and
the share of samples the Zenoh spin reads catch (tests/wsn_io/test_transport.py).
"""

from __future__ import annotations

import asyncio
import bisect
import csv
import json
import os
import selectors
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from wsn_io.hostprobe import HostProbe
from wsn_io.sockets import free_ports
from wsn_ugv.app.selftest import Context
from wsn_ugv.app.selftest.report import Figure, Section, host_figures

NAME = "actuation"
TITLE = "The sensor node: actuation lateness and the spin's reads"
#: Nominal seconds of slots of the sensor node (times the budget's scale).
SECONDS = 8.0
#: The DeadlineTimer's and the spin's tries (times the scale), long budget only.
TIMER_TRIES = 100
#: The Zenoh spin tries (times the scale), long budget only.
ZENOH_TRIES = 20
ROOT = Path(__file__).resolve().parents[3]


class HoldingRelay(threading.Thread):
    """Between the two: measurements pass at once; each control packet is held until
    ``lead`` before one of the sensor's slot deadlines (1.2 ms: read in the spin, ahead of
    the early-receive guard; 0.3 ms: inside the guard), alternately, so that the report
    can set the slots a packet reached in the spin against those none did."""

    LEADS_NS = (1_200_000, 300_000)
    T_NS = 100_000_000

    def __init__(self, sc: tuple[int, int], ca: tuple[int, int]) -> None:
        super().__init__(daemon=True)
        self.sel = selectors.DefaultSelector()
        self.routes: dict[socket.socket, tuple[str, int]] = {}
        for listen, to in (sc, ca):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", listen))
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ)
            self.routes[s] = ("127.0.0.1", to)
        self.ca_sock = s
        self.t0: int | None = None
        self.halt = threading.Event()

    def run(self) -> None:
        tid = threading.get_native_id()
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) > 1:  # off the sensor's CPU (cpus[0]): its spin would hold it off
            os.sched_setaffinity(tid, set(cpus[1:]))
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(10))
        except OSError:
            pass
        n = 0
        while not self.halt.is_set():
            for key, _ in self.sel.select(0.05):
                s = key.fileobj
                assert isinstance(s, socket.socket)
                while True:
                    try:
                        data = s.recv(65536)
                    except (BlockingIOError, ConnectionRefusedError):
                        break
                    if s is not self.ca_sock or self.t0 is None:
                        s.sendto(data, self.routes[s])
                        continue
                    lead = self.LEADS_NS[n % 2]
                    n += 1
                    now = time.monotonic_ns()
                    slot = -(-(now + lead + 5_000_000 - self.t0) // self.T_NS)
                    at = self.t0 + slot * self.T_NS - lead
                    time.sleep(max(0.0, (at - now - 5_000_000) / 1e9))
                    while time.monotonic_ns() < at:
                        pass
                    s.sendto(data, self.routes[s])

    def stop(self) -> None:
        """Stop holding and sending, and wait for the thread if it ran."""
        self.halt.set()
        if self.ident is not None:  # started (once the sensor was ready)
            self.join(5)
        for s in self.routes:
            s.close()


def run_pair(workdir: Path, seconds: float, relay: bool = False) -> dict[str, Any]:
    """The sensor node and the base station for ``seconds`` of slots (with ``relay``, a
    :class:`HoldingRelay` between them); the sensor's summary, its per-slot lateness (ns,
    from sensor_slots.csv) and its receipts' stamps."""
    from wsn_io.keyfiles import write_secret

    key = workdir / "auth.key"
    write_secret(key, overwrite=True)
    out = workdir / ("relay" if relay else "run")
    p_sensor, p_base, r_sc, r_ca = free_ports(4, socket.SOCK_DGRAM)
    hold = HoldingRelay((r_sc, p_base), (r_ca, p_sensor)) if relay else None
    to_base, to_sensor = (r_sc, r_ca) if relay else (p_base, p_sensor)

    def argv(module: str, listen: int, peer: int, *extra: str) -> list[str]:
        return [sys.executable, "-m", module, "--listen", f"127.0.0.1:{listen}",
                "--peer", f"127.0.0.1:{peer}", "--out", str(out), "--key-file", str(key),
                "--rerun", "off", *extra]

    logs = {n: tempfile.TemporaryFile("w+") for n in ("base",)}
    sensor_log: list[str] = []
    base = subprocess.Popen(argv("base_station", p_base, to_sensor, "--duration",
                                 str(seconds + 60), "--linger", str(seconds + 60)),
                            stderr=logs["base"], stdout=subprocess.DEVNULL, cwd=ROOT)
    extra = ["--cpus", "0"] if relay else []
    try:
        sensor = subprocess.Popen(argv("sensor_node", p_sensor, to_base, "--duration",
                                       str(seconds), "--start-delay", "0.5", *extra),
                                  stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                  text=True, cwd=ROOT)
        assert sensor.stderr is not None
        for line in sensor.stderr:
            sensor_log.append(line)
            if line.startswith("sensor: ready ") and hold is not None:
                # Slot 0's time, so that the relay knows the sensor's deadlines.
                hold.t0 = json.loads(line.split(" ready ", 1)[1])["start_ns"]
                hold.start()
                break
        sensor_log.extend(sensor.stderr)
        rc = sensor.wait(seconds + 120)
    finally:
        if hold is not None:
            hold.stop()
        base.terminate()
        try:
            base.wait(30)
        except subprocess.TimeoutExpired:
            base.kill()
            base.wait(10)
    if rc != 0:
        raise RuntimeError(f"the sensor node exited {rc}: {''.join(sensor_log)[-500:]}")
    summary = json.loads((out / "sensor_summary.json").read_text())
    with open(out / "sensor_slots.csv", newline="") as f:
        slots = [(int(r["t_ns"]), int(r["now_ns"])) for r in csv.DictReader(f)]
    with open(out / "sensor_receipts.csv", newline="") as f:
        stamps = [int(r["t_ns"]) for r in csv.DictReader(f)]
    for f in logs.values():
        f.close()
    return {"summary": summary, "lateness_ns": [b - a for a, b in slots],
            "deadlines": [a for a, _ in slots], "stamps": stamps}


def held_packet_figures(run: dict[str, Any]) -> list[Figure]:
    """The lateness of the slots a control packet reached in the spin, ahead of the
    early-receive guard (handed to the node in the spin: costs nothing) or inside it (kept
    for the instant: its cost comes before the actuation), against the slots none did,
    each slot judged on the packet's kernel stamp."""
    from sensor_node.shell import EARLY_RECEIVE_GUARD_NS

    spin_ns = 1_500_000
    deadlines, lateness = run["deadlines"], dict(zip(run["deadlines"], run["lateness_ns"],
                                                      strict=True))
    parts: dict[str, list[int]] = {"in the spin": [], "in the guard": []}
    hit = set()
    for t in run["stamps"]:
        i = bisect.bisect_left(deadlines, t)
        if i < len(deadlines):
            d = deadlines[i]
            hit.add(d)
            if d - t < spin_ns:
                parts["in the spin" if d - t > EARLY_RECEIVE_GUARD_NS
                      else "in the guard"].append(d)
    none = [v / 1e3 for d, v in lateness.items() if d not in hit]
    base = Figure.of("lateness_no_packet", "us", none, baseline="-",
                     context={"relay": "holding"}, note="slots no control packet was due at")
    out = [base]
    for part, ds in parts.items():
        out.append(Figure.of(f"lateness_packet_{part.replace(' ', '_')}", "us",
                             [lateness[d] / 1e3 for d in ds],
                             baseline="slots without a packet", base_p50=base.p50,
                             base_p99=base.p99, context={"relay": "holding"},
                             note=f"slots a control packet reached {part} (kernel stamp)"))
    return out


def _ms_figure(name: str, p: dict[str, Any], host: dict | None, note: str,
               context: dict[str, Any]) -> Figure:
    """A figure (us) from a summary's percentiles in ms (``percentiles_ms``)."""
    hp50, hp99 = host_figures(host)

    def us(v: float | None) -> float | None:
        return None if v is None else 1e3 * v

    return Figure(name, "us", int(p.get("n") or 0), us(p.get("p50")), us(p.get("p99")),
                  us(p.get("max")), base_p50=hp50, base_p99=hp99, context=context, note=note)


def actuation_figures(run: dict[str, Any]) -> tuple[list[Figure], dict[str, Any]]:
    """The lateness, its wake-up and its slot's work, beside the same-run host; and facts."""
    s = run["summary"]
    host = s.get("host")
    hp50, hp99 = host_figures(host)
    policy = (s.get("realtime") or {}).get("rt_priority")
    ctx = {"transport": "udp", "policy": f"fifo {policy}" if policy else "other",
           "spin_ms": 1.5}
    lat = Figure.of("actuation_lateness", "us", [v / 1e3 for v in run["lateness_ns"]],
                    base_p50=hp50, base_p99=hp99, context=ctx,
                    note="deadline to the actuation, every slot (sensor_slots.csv)")
    wake = _ms_figure("timer_wake", s.get("wake_lateness_ms") or {}, host,
                      "deadline to the end of the timer's wait and spin: the host's share",
                      ctx)
    figs = [lat, wake]
    w, a = s.get("wake_lateness_ms") or {}, s.get("lateness_ms") or {}
    if w.get("p50") is not None and a.get("p50") is not None:
        own = Figure("slot_work", "us", int(a.get("n") or 0), 1e3 * (a["p50"] - w["p50"]),
                     1e3 * (a["p99"] - w["p99"]), None, base_p50=hp50, base_p99=hp99,
                     context=ctx, note="lateness less wake-up, by difference of the "
                     "percentiles: the slot's own work before the actuation")
        figs.append(own)
    tw = (host or {}).get("timer_wake_us") or {}
    probe = (host or {}).get("probe") or {}
    facts: dict[str, Any] = {"slots": s.get("slots"),
                             "host timer p99.9 us": tw.get("p99_9"),
                             "lateness p99 / host p99": s.get("lateness_over_host_p99"),
                             "stalls > 5 ms": (s.get("stalls") or {}).get("stalls")}
    if probe.get("period_us") and probe.get("uptime_s") and tw.get("n") is not None:
        # The probe's wake-ups against its periods: 1 unless the host held it off.
        periods = len(probe.get("per_cpu") or {}) * probe["uptime_s"] / (
            probe["period_us"] / 1e6)
        facts["host probe wake-ups / periods"] = round(tw["n"] / periods, 3) if periods else None
    return figs, facts


async def _timer_tries(tries: int) -> dict[str, list[float]]:
    from wsn_io.rtclock import DeadlineTimer

    t = DeadlineTimer(record=False)
    plain, spun, polls = [], [], []
    try:
        for _ in range(tries):
            deadline = time.monotonic_ns() + 5_000_000
            woke = await t.sleep_until(deadline)
            plain.append((woke - deadline) / 1e3)
            calls: list[int] = []
            deadline = time.monotonic_ns() + 5_000_000
            woke = await t.sleep_until(deadline, 2_000_000, calls.append, 200_000)
            spun.append((woke - deadline) / 1e3)
            polls.append(float(len(calls)))
    finally:
        t.close()
    return {"plain": plain, "spun": spun, "polls": polls}


def timer_figures(tries: int) -> tuple[list[Figure], dict[str, Any]]:
    """The DeadlineTimer (no spin; a 2 ms spin polled every 200 us) beside a probe."""
    probe = HostProbe()
    probe.start()
    try:
        got = asyncio.run(_timer_tries(tries))
    finally:
        host = probe.stop()
    hp50, hp99 = host_figures(host)
    ctx = {"process": "this one", "policy": "other"}
    figs = [
        Figure.of("deadline_timer", "us", got["plain"], base_p50=hp50, base_p99=hp99,
                  context={**ctx, "spin_ms": 0},
                  note="DeadlineTimer.sleep_until 5 ms ahead, timerfd, no spin"),
        Figure.of("deadline_timer_spun", "us", got["spun"], base_p50=hp50, base_p99=hp99,
                  context={**ctx, "spin_ms": 2}, note="the same with a 2 ms final spin"),
        Figure.of("polls_per_spin", "1", got["polls"], baseline="10 (the period asked)",
                  context={**ctx, "spin_ms": 2, "poll_us": 200},
                  note="calls of the spin's poll; fewer when the host held the thread off"),
    ]
    return figs, {"timer host": host}


def zenoh_spin_share(tries: int) -> tuple[int, int] | None:
    """(caught, tries): how often a sample sent as a 3 ms spin begins is read by the spin's
    polls before its deadline (Zenoh's callback must stamp it meanwhile); None without
    Zenoh."""
    try:
        from wsn_io.transport import ZenohSettings, ZenohTransport
    except ImportError:
        return None
    from wsn_io.rtclock import DeadlineTimer, set_gil_switch_interval

    p = free_ports(3)
    ports = {"sensor": p[0], "base": p[1], "relay": p[2]}

    async def main() -> tuple[int, int]:
        loop = asyncio.get_running_loop()
        base = ZenohTransport("selftest", "base", ZenohSettings(ports=ports))
        sensor = ZenohTransport("selftest", "sensor", ZenohSettings(ports=ports))
        try:
            t_end = time.monotonic() + 10
            while not sensor.matched() and time.monotonic() < t_end:
                await asyncio.sleep(0.01)
            base.start(loop, lambda d, t: None)
            set_gil_switch_interval()
            timer = DeadlineTimer(loop, record=False)
            caught = 0
            for i in range(tries):
                taken: list[tuple[bytes, int]] = []
                name = b"spin%d" % i
                deadline = time.monotonic_ns() + 3_000_000
                sensor.send(name)
                await timer.sleep_until(deadline, 3_000_000,
                                        lambda now, taken=taken: taken.extend(base.drain()))
                caught += name in {d for d, _ in taken}
                base.drain()
                await asyncio.sleep(0.01)
            timer.close()
            return caught, tries
        finally:
            sensor.close()
            base.close()

    return asyncio.run(main())


def measure(ctx: Context) -> Section:
    """The sensor node with a base station for ``SECONDS * ctx.scale`` s; in the long
    budget also the held-packet slots, the DeadlineTimer, the spin's polls and the Zenoh
    spin reads."""
    run = run_pair(ctx.workdir, SECONDS * ctx.scale)
    figs, facts = actuation_figures(run)
    section = Section(NAME, TITLE, figs, host=run["summary"].get("host"), facts=facts)
    if ctx.budget == "long":
        held = run_pair(ctx.workdir, SECONDS * ctx.scale, relay=True)
        section.figures += held_packet_figures(held)
        tf, tfacts = timer_figures(int(TIMER_TRIES * ctx.scale))
        section.figures += tf
        th = tfacts["timer host"]
        section.facts["deadline_timer's host timer p50/p99 us"] = host_figures(th)
        try:
            share = zenoh_spin_share(int(ZENOH_TRIES * ctx.scale))
        except Exception as e:  # the section reports what it could not measure
            share = None
            section.facts["zenoh spin reads"] = f"not measured: {type(e).__name__}: {e}"
        if share is not None:
            caught, tries = share
            section.facts["zenoh spin reads: samples caught in the spin"] = (
                f"{caught}/{tries} ({caught / tries:.0%})")
    return section
