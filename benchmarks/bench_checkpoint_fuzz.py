"""Random single-byte changes to a base-station checkpoint file: how many are accepted.

A keyed run of scenario e in virtual time (8 s), its checkpoint file as ``wsn-ugv base``
writes it; then ``--n`` copies, each with one random byte changed, loaded as ``--resume``
does. Counted: refused with a clear error (ValueError), accepted, and crashed (any other
exception: a traceback). Printed and written to benchmarks/results/checkpoint_fuzz.json.

    .venv/bin/python benchmarks/bench_checkpoint_fuzz.py --n 3000
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import msgpack
import numpy as np

from base_station import shell as process
from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.system import build_system
from sensor_node.node import SensorNode

KEY = bytes(range(1, 33))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=3000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", default="benchmarks/results/checkpoint_fuzz.json")
    a = p.parse_args()
    system = build_system(resolve_scenario(load_config(None), "e"))
    node, base = SensorNode(system, 1, epoch=1, key=KEY), BaseStation(system, epoch=1, key=KEY)
    for slot in range(80):
        t = slot * system.T_ns
        node.sample(t)
        node.actuate(t)
        for d, _ in node.datagrams_to_send(t):
            base.receive_datagram(d, t + 40_000_000)
            for pkt, _ in base.datagrams_to_send(t + 40_000_000):
                node.receive_datagram(pkt, t + 80_000_000)
    new = hasattr(process, "checkpoint_bytes")
    if new:
        raw = process.checkpoint_bytes(base, 8 * 10**9, KEY)

        def load(b: bytes) -> object:
            return process.station_from_checkpoint(b, system, "ugv1", 2, KEY)[0]
    else:  # the code before issue 16: the file as BaseProcess wrote it, loaded as it did
        raw = msgpack.packb({"kind": process.CHECKPOINT_KIND, "v": 1, "t_ns": 8 * 10**9,
                             "station": base.snapshot()}, use_bin_type=True)

        def load(b: bytes) -> object:
            ck = msgpack.unpackb(b, raw=False)
            if not isinstance(ck, dict) or ck.get("kind") != process.CHECKPOINT_KIND:
                raise ValueError("not a base-process checkpoint")
            return BaseStation.restore(system, ck["station"], "ugv1", 2, KEY)
    rng = np.random.default_rng(a.seed)
    counts = {"refused": 0, "accepted": 0, "crashed": 0}
    crashes: dict[str, int] = {}
    for _ in range(a.n):
        b = bytearray(raw)
        i = int(rng.integers(len(b)))
        b[i] = (b[i] + int(rng.integers(1, 256))) % 256
        try:
            load(bytes(b))
        except (ValueError, KeyError, TypeError) as e:
            # What BaseProcess turned into a clear error (exit 2) before and after.
            counts["refused"] += 1
            del e
        except Exception as e:  # noqa: BLE001 - what a user would see as a traceback
            counts["crashed"] += 1
            crashes[type(e).__name__] = crashes.get(type(e).__name__, 0) + 1
        else:
            counts["accepted"] += 1
    out = {"code": "after" if new else "before", "n": a.n, "file_bytes": len(raw), **counts,
           "crashes": crashes}
    print(json.dumps(out))
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
