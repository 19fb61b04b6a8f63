"""The cost of authenticating a datagram (common.auth), against the plain codec in the same run.

The datagrams are the real ones of a virtual-time run of scenario e (seed 1): every control
packet (40 rows: h N = 20 x 2) and every measurement the two ends exchanged. For each kind:

* ``mac``: seal + verify of one datagram (HMAC-SHA256-128 both ways): the MAC's own cost,
  the figure the issue sets a goal for (<= 5 us);
* ``plain``: encode + decode of the message (the baseline: what every datagram cost before);
* ``authenticated``: encode + seal + the whole authenticated receive path (MAC, decode,
  robot check, anti-replay window; ``AuthDecoder.decode``), to be set against ``plain``.

``seal`` and ``verify`` are also timed apart: each end pays one of them per datagram.

Per datagram: the median and p99 over single calls (``perf_counter_ns`` around each call,
wall clock; the timer's own cost, measured and subtracted, is reported too), and over batch
means of 100 calls on the thread's CPU clock (``thread_time_ns``: free of timer overhead
and of the time spent preempted, which on a shared 2-core machine dominates the wall-clock
p99). Prints the figures and writes JSON (default benchmarks/results/auth.json).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from common.auth import AuthDecoder, ChannelAuth, ReplayWindow
from common.config import load_config, resolve_scenario
from common.system import build_system
from common.wire import ControlPacket, Decoder, Measurement, decode, encode
from wsn_io.files import write_json_atomic
from wsn_ugv.app.sim import VirtualRunner

GOAL_US = 5.0


def real_datagrams() -> dict[str, list[bytes]]:
    """The plain encoded datagrams of a virtual run of scenario e, seed 1, by kind."""
    system = build_system(resolve_scenario(load_config(), "e"))
    r = VirtualRunner(system, 1, auth=False)
    seen: dict[str, list[bytes]] = {"ctrl": [], "meas": []}
    # Recorded where they are made: every measurement sampled, every packet the station sends.
    pull = {"meas": r.node.datagrams_to_send, "ctrl": r.station.datagrams_to_send}

    def recording(kind: str):  # noqa: ANN202
        def rec(now_ns: int) -> list[tuple[bytes, str]]:
            out = pull[kind](now_ns)
            seen[kind].extend(d for d, _ in out)
            return out

        return rec

    r.node.datagrams_to_send = recording("meas")  # type: ignore[method-assign]
    r.station.datagrams_to_send = recording("ctrl")  # type: ignore[method-assign]
    r.run()
    rows = {len(decode(d).u) for d in seen["ctrl"]}
    assert rows == {system.h * system.N}, rows
    return seen


def _timer_overhead_ns(n: int = 20000) -> float:
    clock = time.perf_counter_ns
    ts = []
    for _ in range(n):
        t0 = clock()
        ts.append(clock() - t0)
    return float(statistics.median(ts))


def measure(fn, items: list, reps: int, overhead_ns: float) -> dict[str, float]:  # noqa: ANN001
    """Per-call figures of ``fn(item)`` cycling over ``items``, in microseconds."""
    clock = time.perf_counter_ns
    single = []
    for _ in range(reps):
        for it in items:
            t0 = clock()
            fn(it)
            single.append(clock() - t0 - overhead_ns)
    cpu = time.thread_time_ns
    batches = []
    m = len(items)
    for b in range(max(1, reps * m // 100)):
        chunk = [items[(b * 100 + i) % m] for i in range(100)]
        t0 = cpu()
        for it in chunk:
            fn(it)
        batches.append((cpu() - t0) / 100)
    a = np.array(single, dtype=float) / 1e3
    c = np.array(batches, dtype=float) / 1e3
    return {
        "median_us": float(np.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "cpu_median_us": float(np.median(c)),
        "cpu_p99_us": float(np.percentile(c, 99)),
        # The least disturbed batch: what a call costs when the host leaves the core alone.
        "best_batch_us": float(c.min()),
        "n": len(single),
    }


def bench(kind: str, plain: list[bytes], reps: int, overhead_ns: float) -> dict:
    psk = os.urandom(32)
    sender = ChannelAuth(psk, "sensor" if kind == "meas" else "base")
    receiver = ChannelAuth(psk, "base" if kind == "meas" else "sensor")
    cls = Measurement if kind == "meas" else ControlPacket
    msgs = [decode(d, cls) for d in plain]
    sealed = [sender.seal(d) for d in plain]

    def mac(i: int) -> None:
        receiver.verify(sender.seal(plain[i]))

    def seal_only(i: int) -> None:
        sender.seal(plain[i])

    def verify_only(i: int) -> None:
        receiver.verify(sealed[i])

    def plain_path(i: int) -> None:
        decode(encode(msgs[i]), cls)

    dec = AuthDecoder(receiver, cls, robot="ugv1")
    plain_dec = Decoder(cls, robot="ugv1")

    def auth_path(i: int) -> None:
        dec.window = ReplayWindow()  # every datagram fresh: the accepting path is timed
        dec.decode(sender.seal(encode(msgs[i])))

    def plain_decoder_path(i: int) -> None:
        plain_dec.decode(encode(msgs[i]))

    idx = list(range(len(plain)))
    for fn in (mac, plain_path, auth_path, plain_decoder_path):  # warm up
        for i in idx[:50]:
            fn(i)
    assert dec.total_rejected == 0 and dec.accepted > 0
    out = {
        "datagrams": len(plain),
        "bytes_median": float(np.median([len(d) for d in sealed])),
        "overhead_bytes": len(sealed[0]) - len(plain[0]),
        "mac": measure(mac, idx, reps, overhead_ns),
        "seal": measure(seal_only, idx, reps, overhead_ns),
        "verify": measure(verify_only, idx, reps, overhead_ns),
        "plain": measure(plain_path, idx, reps, overhead_ns),
        "plain_decoder": measure(plain_decoder_path, idx, reps, overhead_ns),
        "authenticated": measure(auth_path, idx, reps, overhead_ns),
    }
    out["added_us"] = out["authenticated"]["cpu_median_us"] - out["plain_decoder"]["cpu_median_us"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=40, help="passes over the datagrams (default 40)")
    ap.add_argument("--json", default="benchmarks/results/auth.json")
    a = ap.parse_args()
    data = real_datagrams()
    overhead = _timer_overhead_ns()
    out: dict = {"cpu_count": os.cpu_count(), "timer_overhead_ns": overhead, "goal_us": GOAL_US}
    for kind in ("ctrl", "meas"):
        out[kind] = r = bench(kind, data[kind], a.reps, overhead)
        m, p = r["mac"], r["plain"]
        print(
            f"{kind}: {r['datagrams']} real datagrams, median {r['bytes_median']:.0f} bytes "
            f"sealed (+{r['overhead_bytes']})\n"
            f"  MAC seal+verify: median {m['median_us']:.2f} us, p99 {m['p99_us']:.2f} us "
            f"(CPU {m['cpu_median_us']:.2f} / {m['cpu_p99_us']:.2f} us); seal alone "
            f"{r['seal']['cpu_median_us']:.2f} us, verify alone "
            f"{r['verify']['cpu_median_us']:.2f} us (CPU medians); best batch: seal+verify "
            f"{m['best_batch_us']:.2f} us, seal {r['seal']['best_batch_us']:.2f} us, verify "
            f"{r['verify']['best_batch_us']:.2f} us, baseline {p['best_batch_us']:.2f} us\n"
            f"  baseline encode+decode: median {p['median_us']:.2f} us, p99 {p['p99_us']:.2f} "
            f"us (CPU {p['cpu_median_us']:.2f} us); whole authenticated path "
            f"{r['authenticated']['cpu_median_us']:.2f} us vs plain Decoder "
            f"{r['plain_decoder']['cpu_median_us']:.2f} us (+{r['added_us']:.2f} us)"
        )
    out["goal"] = {}
    for stat in ("cpu_median_us", "best_batch_us"):
        per_end = max(out[k][op][stat] for k in ("ctrl", "meas") for op in ("seal", "verify"))
        both = max(out[k]["mac"][stat] for k in ("ctrl", "meas"))
        out["goal"][stat] = {
            "per_end_us": per_end,
            "seal_plus_verify_us": both,
            "per_end_met": per_end <= GOAL_US,
            "seal_plus_verify_met": both <= GOAL_US,
        }
        print(
            f"goal MAC <= {GOAL_US} us per datagram ({stat}): one end's MAC (seal or verify) "
            f"at most {per_end:.2f} us ({'met' if per_end <= GOAL_US else 'NOT met'}); "
            f"seal+verify at most {both:.2f} us ({'met' if both <= GOAL_US else 'NOT met'})"
        )
    write_json_atomic(a.json, out)
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
