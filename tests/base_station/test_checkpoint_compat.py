"""A checkpoint file written by an earlier version restores, and the station goes on as the
one that wrote it would have (tests/data/base_checkpoint_v2.*, written by
tests/data/make_base_checkpoint_v2.py before the station was split into its parts).

The file is the shell's (format version 2, sealed with the checkpoint MAC) of a keyed
scenario-e station mid-run; beside it, the configuration it was made with, the measurements
delivered after it with the control datagrams the restored station answered to each, and the
digest of the state at the end.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import msgpack
import pytest

from base_station.shell import station_from_checkpoint
from common.auth import checkpoint_key, open_file
from common.config import resolve_scenario
from common.system import build_system

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def written():
    side = json.loads((DATA / "base_checkpoint_v2.json").read_text())
    system = build_system(resolve_scenario(side["config"], side["scenario"]))
    return side, system, (DATA / "base_checkpoint_v2.msgpack").read_bytes()


def _restore(written):
    side, system, raw = written
    station, _ = station_from_checkpoint(
        raw, system, side["robot"], side["restored_epoch"], bytes.fromhex(side["key"]),
        keep=side["keep"],
    )
    return station


def test_an_old_checkpoint_snapshots_back_to_the_same_bytes(written):
    # Every field restored and written again as it was: a field the restore forgets or
    # reads into the wrong place comes back different.
    side, _, raw = written
    inner = msgpack.unpackb(open_file(checkpoint_key(bytes.fromhex(side["key"])), raw),
                            raw=False)["station"]
    assert _restore(written).snapshot() == inner


def test_an_old_checkpoint_answers_what_it_answered_then(written):
    # The restored station gets the measurements the old one got after the checkpoint and
    # sends the same control datagrams, byte for byte, and ends in the same state.
    side = written[0]
    station = _restore(written)
    assert len(side["after"]) >= 10 and station.committed is not None
    for i, (t, data, want) in enumerate(side["after"]):
        got = station.receive_datagram(bytes.fromhex(data), t)
        assert [g.hex() for g in got] == want, f"measurement {i} after the checkpoint"
    assert hashlib.sha256(station.snapshot()).hexdigest() == side["end_snapshot_sha256"]
