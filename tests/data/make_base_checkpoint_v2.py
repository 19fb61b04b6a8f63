"""Writes tests/data/base_checkpoint_v2.msgpack and its sidecar base_checkpoint_v2.json.

The checkpoint file of a keyed base station (``base_station.shell.checkpoint_bytes``:
msgpack, the station's state format version 2, sealed with the checkpoint MAC) in the middle
of a scenario-e run over the scenario's lossy, delaying links, and beside it what a later
version must reproduce from it: the configuration it was made with (a checkpoint restores
only into a station of the same configuration), the measurements delivered after it with the
control datagrams the station answered to each, and the digest of the state at the end.

Run once, by the code whose format is to be kept (tests/base_station/test_checkpoint_compat.py
reads the files); running it again after a change of the format defeats the test.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from base_station.shell import checkpoint_bytes, station_from_checkpoint
from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.system import build_system
from sensor_node.node import SensorNode
from tests.harness import Loop

KEY = bytes(range(1, 33))
SEED = 7
EPOCH = 1
RESTORED_EPOCH = 5
T_CHECKPOINT_S = 12.0
T_END_S = 16.0
HERE = Path(__file__).resolve().parent


def main() -> None:
    cfg = load_config()
    system = build_system(resolve_scenario(cfg, "e"))
    lp = Loop(system, SEED)
    lp.node = SensorNode(system, SEED, epoch=EPOCH, key=KEY)
    lp.station = BaseStation(system, epoch=EPOCH, key=KEY, keep=64)
    lp.run(T_CHECKPOINT_S)
    st = lp.station
    ckpt = checkpoint_bytes(st, lp.now, KEY)
    n0 = len(lp.sc_delivered)
    # The continuation: a station restored as a new boot answers the same measurements.
    lp.station, _ = station_from_checkpoint(ckpt, system, "ugv1", RESTORED_EPOCH, KEY, keep=64)
    answers: list[list] = []
    orig = lp.station.receive_datagram

    def recording(data: bytes, now_ns: int) -> list[bytes]:
        out = orig(data, now_ns)
        answers.append([now_ns, data.hex(), [o.hex() for o in out]])
        return out

    lp.station.receive_datagram = recording  # type: ignore[method-assign]
    lp.run(T_END_S)
    assert len(answers) == len(lp.sc_delivered) - n0
    end = lp.station.snapshot()
    (HERE / "base_checkpoint_v2.msgpack").write_bytes(ckpt)
    side = {
        "what": "tests/data/make_base_checkpoint_v2.py",
        "scenario": "e",
        "robot": "ugv1",
        "key": KEY.hex(),
        "keep": 64,
        "restored_epoch": RESTORED_EPOCH,
        "config": cfg,
        "station_stats": dict(vars(st.stats)),
        "after": answers,
        "end_snapshot_sha256": hashlib.sha256(end).hexdigest(),
    }
    (HERE / "base_checkpoint_v2.json").write_text(json.dumps(side, indent=1, sort_keys=True) + "\n")
    print(f"checkpoint {len(ckpt)} bytes at k={st.committed.k}, stats {side['station_stats']}, "
          f"history {len(st._history)}, sent {len(st.sent)}, "
          f"{len(answers)} measurements after it, "
          f"{sum(len(a[2]) for a in answers)} answered", file=sys.stderr)


if __name__ == "__main__":
    main()
