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
guards (docs/testing.md): the DeadlineTimer's lateness and the spin's poll count beside a
probe in the same process (tests/wsn_io/test_rtclock.py), and the share of a sample the
Zenoh spin reads catch (tests/wsn_io/test_transport.py).
"""

from __future__ import annotations

import asyncio
import csv
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from wsn_io.hostprobe import HostProbe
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


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct UDP ports the kernel had free on 127.0.0.1 a moment ago (port 0)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def run_pair(workdir: Path, seconds: float) -> dict[str, Any]:
    """The sensor node and the base station for ``seconds`` of slots; the sensor's summary
    and its per-slot lateness (ns, from sensor_slots.csv)."""
    from wsn_io.keyfiles import write_secret

    key = workdir / "auth.key"
    write_secret(key, overwrite=True)
    out = workdir / "run"
    p_sensor, p_base = free_udp_ports(2)

    def argv(module: str, listen: int, peer: int, *extra: str) -> list[str]:
        return [sys.executable, "-m", module, "--listen", f"127.0.0.1:{listen}",
                "--peer", f"127.0.0.1:{peer}", "--out", str(out), "--key-file", str(key),
                "--rerun", "off", *extra]

    logs = {n: tempfile.TemporaryFile("w+") for n in ("base", "sensor")}
    base = subprocess.Popen(argv("base_station", p_base, p_sensor, "--duration",
                                 str(seconds + 60), "--linger", str(seconds + 60)),
                            stderr=logs["base"], stdout=subprocess.DEVNULL, cwd=ROOT)
    try:
        sensor = subprocess.run(argv("sensor_node", p_sensor, p_base, "--duration",
                                     str(seconds), "--start-delay", "0.5"),
                                stderr=logs["sensor"], stdout=subprocess.DEVNULL, cwd=ROOT,
                                timeout=seconds + 120)
    finally:
        base.terminate()
        try:
            base.wait(30)
        except subprocess.TimeoutExpired:
            base.kill()
            base.wait(10)
    if sensor.returncode != 0:
        logs["sensor"].seek(0)
        raise RuntimeError(f"the sensor node exited {sensor.returncode}: "
                           f"{logs['sensor'].read()[-500:]}")
    summary = json.loads((out / "sensor_summary.json").read_text())
    with open(out / "sensor_slots.csv", newline="") as f:
        lateness = [int(r["now_ns"]) - int(r["t_ns"]) for r in csv.DictReader(f)]
    for f in logs.values():
        f.close()
    return {"summary": summary, "lateness_ns": lateness}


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

    p = free_tcp_ports(3)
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


def free_tcp_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports the kernel had free on 127.0.0.1 a moment ago (port 0)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def measure(ctx: Context) -> Section:
    """The sensor node with a base station for ``SECONDS * ctx.scale`` s; in the long
    budget also the DeadlineTimer, the spin's polls and the Zenoh spin reads."""
    run = run_pair(ctx.workdir, SECONDS * ctx.scale)
    figs, facts = actuation_figures(run)
    section = Section(NAME, TITLE, figs, host=run["summary"].get("host"), facts=facts)
    if ctx.budget == "long":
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
