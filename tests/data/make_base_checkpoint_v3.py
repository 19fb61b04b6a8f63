"""Writes tests/data/base_checkpoint_v3.msgpack: the station of base_checkpoint_v2.msgpack
(its sidecar's configuration, robot, key and keep) restored and written again by the code
whose format is version 3 (``base_station.shell.checkpoint_bytes``, at the v2 file's time,
sealed with the same key).

Run once, by that code: tests/base_station/test_checkpoint_compat.py checks that a later
version still reads the file into the same station as the v2 one; running it again with a
later format defeats that test.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    from base_station import checkpoint
    from base_station.shell import checkpoint_bytes, station_from_checkpoint
    from common.config import resolve_scenario
    from common.system import build_system

    assert checkpoint.VERSION == 3, "this writes a version-3 file; run it with that code"
    side = json.loads((HERE / "base_checkpoint_v2.json").read_text())
    raw = (HERE / "base_checkpoint_v2.msgpack").read_bytes()
    key = bytes.fromhex(side["key"])
    system = build_system(resolve_scenario(side["config"], side["scenario"]))
    station, t_ns = station_from_checkpoint(raw, system, side["robot"], side["restored_epoch"],
                                            key, keep=side["keep"])
    (HERE / "base_checkpoint_v3.msgpack").write_bytes(checkpoint_bytes(station, t_ns, key))


if __name__ == "__main__":
    sys.path.insert(0, str(HERE.parents[1]))
    main()
