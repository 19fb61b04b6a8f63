"""The Zenoh relay's section: the netem models between Zenoh keys, to within what error?

The real relay (``python -m netem.shell.zenoh_relay``, its defaults) on free loopback
ports, between a sensor and a base station session of this process (raw Zenoh transports,
as tests/netem/test_zenoh_relay.py has them), :data:`RATE_HZ` datagrams a second each way
through the paper's link (section 2.1: eta = 20 ms, phi = 10 ms, p_sc = 0.1, p_ca = 0.3):

- ``added_error``: the relay's own error, actual publish - scheduled release (its
  statistics), beside the host timer's wake-up lateness its host probe measured in the same
  run (p99.9 in the facts: a few hundred releases meet the host's rarer wake-ups);
- ``released_from_spin``: the share of the releases sent from the release spin rather than
  the timer's bare wake-up (at this rate the spin's budget covers nearly every release; a
  wake-up later than the spin window has nothing left to spin for);
- ``held_delay``: per direction, what the relay held each sample (publish - arrival, the
  emulated delay: eq. (2) plus the relay's error) against eq. (2), with the KS statistic
  against the model beside that of the delays drawn (seeded);
- ``beyond_model``: per direction, the receiver's delay less the drawn delay: the two Zenoh
  hops and the relay's error, what an application sees beyond the model.

A measurement, never a pass/fail (docs/testing.md).
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from wsn_io.sockets import free_ports
from wsn_ugv.app.selftest import Context
from wsn_ugv.app.selftest.proxy import (
    ETA_S,
    PHI_S,
    SEED,
    ks,
    model_quantiles,
    read_trace,
    start_netem,
    stop_netem,
)
from wsn_ugv.app.selftest.report import Figure, Section, host_figures

__all__ = ["RATE_HZ", "SECONDS", "LOSS", "measure"]

TITLE = "The Zenoh relay: added error"
#: Datagrams per second each way (a control loop's rate) and nominal seconds of it.
RATE_HZ = 200.0
SECONDS = 3.0
#: The paper's loss per direction (the relay test's).
LOSS = {"sc": 0.1, "ca": 0.3}


async def _until(cond: Callable[[], bool], timeout: float, every: float, what: str) -> None:
    t_end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t_end:
            raise TimeoutError(f"zenoh relay: {what} within {timeout:g} s")
        await asyncio.sleep(every)


def _relay_received(control: str) -> dict[str, int]:
    host, port = control.rsplit(":", 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
        c.settimeout(5)
        c.sendto(b'{"cmd": "stats"}', (host, int(port)))
        links = json.loads(c.recv(65535))["stats"]["links"]
    return {d: link["received"] for d, link in links.items()}


def _exchange(ports: dict[str, int], robot: str, control: str, n: int
              ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """n datagrams each way at RATE_HZ; per direction (seq, receiver delay s) of what came."""
    from wsn_io.transport import ZenohSettings, ZenohTransport

    async def main() -> dict[str, list[tuple[bytes, int]]]:
        loop = asyncio.get_running_loop()
        zs = ZenohSettings(ports=ports)
        base = ZenohTransport(robot, "base", zs, raw=True)
        sensor = ZenohTransport(robot, "sensor", zs, raw=True)
        got: dict[str, list[tuple[bytes, int]]] = {"sc": [], "ca": []}
        try:
            base.start(loop, lambda d, t: got["sc"].append((d, t)))
            sensor.start(loop, lambda d, t: got["ca"].append((d, t)))
            await _until(lambda: sensor.matched() and base.matched()
                         and len(sensor.peers()) == 2 and len(base.peers()) == 2,
                         15.0, 0.005, "the sessions did not mesh")
            await asyncio.sleep(0.2)  # the relay's own publishers learn the subscribers
            period = int(1e9 / RATE_HZ)
            nxt = time.monotonic_ns()
            for i in range(n):
                nxt += period
                await asyncio.sleep(max(0.0, (nxt - time.monotonic_ns()) / 1e9))
                for tr in (sensor, base):
                    t = time.monotonic_ns()
                    tr.send(i.to_bytes(4, "little") + t.to_bytes(8, "little") + b"p" * 60)
            await asyncio.sleep(0.4)  # the tail of eq. (2)
            asked = [0]

            def has_all() -> bool:
                asked[0] += 1
                return _relay_received(control) == {"sc": n, "ca": n}

            await _until(has_all, 10.0, 0.2, "the relay did not receive every sample")
            if asked[0] > 1:  # the last came in late: their delays run from then
                await asyncio.sleep(0.4)
        finally:
            sensor.close()
            base.close()
        return got

    out = {}
    for d, items in asyncio.run(main()).items():
        seq = np.array([int.from_bytes(x[:4], "little") for x, _ in items], dtype=np.int64)
        sent = np.array([int.from_bytes(x[4:12], "little") for x, _ in items], dtype=np.int64)
        arr = np.array([t for _, t in items], dtype=np.int64)
        out[d] = (seq, (arr - sent) / 1e9)
    return out


def _run(n: int, workdir: Path) -> tuple[dict[str, Any], list[dict[str, str]], dict[str, Any]]:
    ports = dict(zip(("sensor", "base", "relay"), free_ports(3), strict=True))
    trace, stats = workdir / "trace.csv", workdir / "stats.json"
    robot = "selftest"
    p, ready = start_netem("netem.shell.zenoh_relay", [
        "--robot", robot, "--zenoh-listen", f"tcp/127.0.0.1:{ports['relay']}",
        "--eta", str(ETA_S), "--phi", str(PHI_S), "--sc-loss", str(LOSS["sc"]),
        "--ca-loss", str(LOSS["ca"]), "--seed", str(SEED), "--trace", str(trace),
        "--stats", str(stats), "--control", "127.0.0.1:0", "--quiet"])
    try:
        res = _exchange(ports, robot, ready["control"], n)
    finally:
        stop_netem(p)
    return json.loads(stats.read_text()), read_trace(trace), {"res": res, "ready": ready}


def measure(ctx: Context) -> Section:
    """The relay for ``SECONDS * ctx.scale`` s at :data:`RATE_HZ` each way."""
    try:
        import zenoh  # noqa: F401
    except ImportError as e:
        return Section("relay", TITLE, error=f"zenoh not available: {e}")
    n = int(RATE_HZ * SECONDS * ctx.scale)
    st, rows, extra = _run(n, ctx.workdir)
    res = extra["res"]
    host = st.get("host") or {}
    hp50, hp99 = host_figures(host)
    on_host = {"baseline": "host timer wake-up", "base_p50": hp50, "base_p99": hp99}
    cond = {"rate_per_s": f"{RATE_HZ:g} each way"}
    e = st["added_error_us"]
    figs = [Figure("added_error", "us", e["n"], e["p50"], e["p99"], e["max"],
                   context=dict(cond), **on_host,
                   note="the relay's own error: actual publish - scheduled release (arrival "
                        "+ the sampled delay), both directions; baseline: the host's timer "
                        "wake-up lateness measured beside the relay (same CPUs and policy, "
                        "same run); the relay's tail adds its publish through zenoh")]
    spun = st.get("spun") or 0
    figs.append(Figure("released_from_spin", "share", int(e["n"] or 0),
                       spun / e["n"] if e["n"] else None, None, None, baseline="-",
                       context={**cond, "spin_us": st.get("release_spin_us"),
                                "spin_skipped": st.get("spin_skipped")},
                       note="the share of releases (p50 column) sent from the release spin, "
                            "not the timer's bare wake-up: the spin is what keeps the timer's "
                            "wake-up jitter (the baseline of added_error) out of the delays"))
    m50, m99 = model_quantiles()
    facts: dict[str, Any] = {
        "model": f"eta {ETA_S * 1e3:g} ms, phi {PHI_S * 1e3:g} ms (eq. (2)), loss p_sc "
                 f"{LOSS['sc']:g}, p_ca {LOSS['ca']:g} (eqs. (3)-(4)), seed {SEED}; {n} "
                 "datagrams each way",
        "host p99.9 us": (host.get("timer_wake_us") or {}).get("p99_9"),
        "relay policy": (f"SCHED_FIFO {extra['ready']['rt_priority']}"
                         if extra["ready"].get("rt_priority")
                         else "normal (SCHED_FIFO not permitted here)"),
        "sends in host stalls": st.get("sends_in_host_stalls"),
    }
    for d in ("sc", "ca"):
        sent = [r for r in rows if r["direction"] == d and r["dropped"] == "0"]
        t_in = np.array([int(r["t_in_ns"]) for r in sent], dtype=np.int64)
        t_out = np.array([int(r["t_out_ns"]) for r in sent], dtype=np.int64)
        drawn = np.array([int(r["delay_ns"]) for r in sent], dtype=np.int64)
        held = (t_out - t_in) / 1e9
        d_app, p_app = ks(held)
        d_smp, _ = ks(drawn / 1e9)
        figs.append(Figure.of("held_delay", "ms", held * 1e3, baseline="eq. (2) model",
                              base_p50=m50, base_p99=m99,
                              context={"direction": d, "ks_D": round(d_app, 4),
                                       "ks_p": float(f"{p_app:.3g}"),
                                       "ks_D_sampled": round(d_smp, 4)},
                              note="what the relay held each sample (publish - arrival: the "
                                   "emulated delay) against eq. (2); ks_D, ks_p: the "
                                   "Kolmogorov-Smirnov statistic and p-value against the "
                                   "model's CDF, ks_D_sampled that of the delays drawn "
                                   "(seeded): D beyond it is the host's and the relay's"))
        seq, delays = res[d]
        by_seq = {int(r["seq"]): int(r["delay_ns"]) for r in sent}
        # The link numbers arrivals, which TCP keeps in the sender's order.
        known = np.array([int(s) in by_seq for s in seq], dtype=bool)
        beyond = (delays[known] * 1e9 - np.array([by_seq[int(s)] for s in seq[known]])) / 1e3
        figs.append(Figure.of("beyond_model", "us", beyond, context={"direction": d},
                              **on_host,
                              note="per sample, the receiver's delay (its callback - the "
                                   "sender's stamp) less the delay drawn for it: the two "
                                   "Zenoh hops and the relay's error"))
        ls = st["links"][d]
        facts[f"{d} loss"] = (f"{ls['dropped']} of {ls['received']} dropped by the model "
                              f"(configured {LOSS[d]:g}); {len(seq)} reached the receiver")
    facts["released from spin"] = f"{spun} of {e['n']}"
    return Section("relay", TITLE, figs, host=host, facts=facts)
