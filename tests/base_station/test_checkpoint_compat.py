"""A checkpoint file written by an earlier version restores, and the station goes on as the
one that wrote it would have (tests/data/base_checkpoint_v2.*, written by
tests/data/make_base_checkpoint_v2.py before the station was split into its parts).

The file is the shell's (format version 2, sealed with the checkpoint MAC) of a keyed
scenario-e station mid-run; beside it, the configuration it was made with, the measurements
delivered after it with the control datagrams the restored station answered to each, and the
digest of the state at the end. This code writes version 3 (base_station/checkpoint.py) and
reads version 2 by migrating it: the v2 file loads, answers and ends as then, and a v3 file
written from it (and base_checkpoint_v3.msgpack, written so once) reads back to the same
station. The end state is compared with the recorded (v2) one as this code reads both.

The answers carry floats, whose last bits depend on the numerical environment (tests/
goldens.py). The recording records none (it was written before environments were
recorded), so it is compared by the fields of each datagram, within the tolerance. Beside
it, ``witnesses``: what the writer's code (the commit that added the file, run by
``make_base_checkpoint_v2.py --witness``) answered from the same checkpoint in other
environments, with each environment and the end state; in a witness's environment the
answers and the end state are compared bit for bit, elsewhere field by field.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from base_station import checkpoint
from base_station.shell import checkpoint_bytes, station_from_checkpoint
from common.auth import checkpoint_key, direction_key, open_file, seal, seal_file, verify
from common.config import resolve_scenario
from common.system import build_system
from common.wire import ControlPacket, WireError, decode, encode
from tests.cores import Tap
from tests.goldens import Golden, drift, fields_of, here

DATA = Path(__file__).resolve().parents[1] / "data"
SIDE = "tests/data/base_checkpoint_v2.json"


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


def _replay(written, station=None) -> tuple[list[list[bytes]], bytes]:
    """The restored station's answers to the recorded measurements, and its end state."""
    station = _restore(written) if station is None else station
    station = station if isinstance(station, Tap) else Tap(station)
    assert station.committed is not None
    answers = [station.answer(bytes.fromhex(data), t)
               for t, data, _ in written[0]["after"]]
    return answers, station.snapshot()


def _as_v2(snapshot: bytes) -> bytes:
    """A snapshot of this code as the station's bytes of version 2 (v2's fields, in its
    order, after its own kind and version): what the recorded digests were taken of."""
    state = checkpoint.read(snapshot).state
    return msgpack.packb({"kind": checkpoint.KIND, "v": 2,
                          **{name: state[name] for name in checkpoint.V2_FIELDS}},
                         use_bin_type=True)


def _v2_body(side: dict, raw: bytes) -> dict:
    """The station's fields in a v2 file, read as its format says (not by the migration)."""
    outer = msgpack.unpackb(open_file(checkpoint_key(bytes.fromhex(side["key"])), raw),
                            raw=False)
    assert (outer["kind"], outer["v"]) == ("wsn-ugv/base-process", 2)
    body = msgpack.unpackb(outer["station"], raw=False)
    assert (body.pop("kind"), body.pop("v")) == (checkpoint.KIND, 2)
    return body


def _opener(side: dict):
    """A control datagram's fields: its MAC checked, then the wire codec's decode."""
    key = direction_key(bytes.fromhex(side["key"]), "ctrl")
    return lambda data: decode(verify(key, data))


def _state(snapshot: bytes) -> Any:
    """A snapshot's state (of any version: checkpoint.read migrates it) as plain values: its
    arrays
    ([shape, little-endian float64 bytes]) as nested lists of floats, the wire messages it
    holds as their decoded fields, so that each float can be compared within a tolerance."""

    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if (isinstance(v, list) and len(v) == 2 and isinstance(v[0], list)
                and all(type(n) is int for n in v[0]) and isinstance(v[1], bytes)
                and len(v[1]) == 8 * math.prod(v[0])):
            return np.frombuffer(v[1], "<f8").reshape(v[0]).tolist()
        if isinstance(v, list):
            return [plain(x) for x in v]
        if isinstance(v, bytes):
            try:
                return fields_of(decode(v))
            except WireError:
                return v
        return v

    return plain(checkpoint.read(snapshot).state)


def _differences(golden: Golden, answers: list[list[bytes]], want: list[list[str]],
                 open_: Any) -> list[str]:
    out = [] if len(answers) == len(want) else [f"{len(answers)} answers != {len(want)}"]
    for i, (got, w) in enumerate(zip(answers, want, strict=False)):
        out += golden.datagram_differences(got, [bytes.fromhex(x) for x in w], open_,
                                           f"measurement {i} after the checkpoint")
    return out


def _end_differences(golden: Golden, end: bytes, sha256: str, snapshot_hex: str | None
                     ) -> list[str]:
    """The end state against a golden's, both read by this code (a v2 one migrated): exactly
    in the golden's environment, field by field elsewhere. A golden that holds only the
    digest (of v2 bytes) is compared by it, on the end state in v2's layout."""
    if snapshot_hex is None:
        if not golden.exact or hashlib.sha256(_as_v2(end)).hexdigest() == sha256:
            return []
        return ["the end state's digest differs"]
    want = bytes.fromhex(snapshot_hex)
    if hashlib.sha256(want).hexdigest() != sha256:
        return ["the golden's end state is not the one its digest names"]
    if golden.exact:
        same = checkpoint.read(end).state == checkpoint.read(want).state
        return [] if same else ["the end state differs"]
    return golden.differences(_state(end), _state(want), "end state")


def test_an_old_checkpoint_snapshots_back_to_the_same_fields(written):
    # Every field of the v2 file migrated, restored and written again (v3) as it was: a
    # field the migration or the restore forgets or reads into the wrong place comes back
    # different. No arithmetic: exact anywhere. And in v2's layout, its bytes exactly.
    side, _, raw = written
    assert checkpoint.read(raw, bytes.fromhex(side["key"])).version == 2
    snap = _restore(written).snapshot()
    ck = checkpoint.read(snap)
    assert ck.version == checkpoint.VERSION and ck.t_ns is None
    v2 = _v2_body(side, raw)
    assert tuple(v2) == checkpoint.V2_FIELDS
    assert [(k, ck.state[k]) for k in v2] == list(v2.items())
    inner = msgpack.unpackb(open_file(checkpoint_key(bytes.fromhex(side["key"])), raw),
                            raw=False)["station"]
    assert _as_v2(snap) == inner


def test_an_old_checkpoint_written_again_answers_the_same(written):
    # The v2 file restored, written in this version (sealed) and read back: the same
    # station, which answers the recorded measurements with the same bytes and ends the same.
    side, system, raw = written
    key = bytes.fromhex(side["key"])
    t_ns = checkpoint.read(raw, key).t_ns
    assert type(t_ns) is int
    v3 = checkpoint_bytes(_restore(written), t_ns, key)
    assert msgpack.unpackb(open_file(checkpoint_key(key), v3), raw=False)["v"] == \
        checkpoint.VERSION
    again, t_back = station_from_checkpoint(v3, system, side["robot"], side["restored_epoch"],
                                            key, keep=side["keep"])
    assert t_back == t_ns
    assert again.snapshot() == _restore(written).snapshot()
    assert _replay(written, again) == _replay(written)


def test_the_v3_file_reads_into_the_station_of_the_v2_file(written):
    # tests/data/base_checkpoint_v3.msgpack: the v2 file's station written by the v3 code
    # (make_base_checkpoint_v3.py). Whatever version this code writes, both files read into
    # the same station.
    side, system, raw = written
    key = bytes.fromhex(side["key"])
    v3 = (DATA / "base_checkpoint_v3.msgpack").read_bytes()
    a, b = checkpoint.read(v3, key), checkpoint.read(raw, key)
    assert (a.version, b.version) == (3, 2) and a.t_ns == b.t_ns
    assert a.state == b.state
    station, _ = station_from_checkpoint(v3, system, side["robot"], side["restored_epoch"],
                                         key, keep=side["keep"])
    assert station.snapshot() == _restore(written).snapshot()


@pytest.mark.parametrize("v", [checkpoint.VERSION + 1, 2**40])
def test_a_checkpoint_of_a_later_version_is_refused_with_what_to_do(written, v):
    side, system, raw = written
    key = bytes.fromhex(side["key"])
    ck = msgpack.unpackb(open_file(checkpoint_key(key), checkpoint_bytes(_restore(written), 1,
                                                                        key)), raw=False)
    ck["v"] = v
    later = seal_file(checkpoint_key(key), msgpack.packb(ck, use_bin_type=True))
    with pytest.raises(ValueError, match=f"version {v} is newer .*without --resume") as e:
        station_from_checkpoint(later, system, side["robot"], 2, key)
    assert "\n" not in str(e.value)


def test_an_old_checkpoint_answers_what_it_answered_then(written):
    # The restored station gets the measurements the old one got after the checkpoint and
    # sends the same control datagrams and ends in the same state: bit for bit in the
    # environment of the recording or of a witness, field by field within the tolerance
    # elsewhere (tests/goldens.py).
    side = written[0]
    assert len(side["after"]) >= 10
    answers, end = _replay(written)
    open_ = _opener(side)
    recording = Golden(SIDE, side.get("environment"))
    print(f"the recording: {recording.describe()}")
    diff = _differences(recording, answers, [w for _, _, w in side["after"]], open_)
    diff += _end_differences(recording, end, side["end_snapshot_sha256"],
                             side.get("end_snapshot"))
    if not recording.exact and "end_snapshot" not in side:
        print("the recording holds only the end state's digest, which has no tolerance: "
              "the end state is compared with the witnesses'")
    assert side.get("witnesses"), "no witness: the end state would go unchecked"
    for n, w in enumerate(side["witnesses"]):
        witness = Golden(f"{SIDE} witness {n} ({w['code'][:12]})", w["environment"])
        print(f"witness {n}: {witness.describe()}")
        diff += [f"witness {n}: {d}" for d in _differences(witness, answers, w["answers"], open_)]
        diff += [f"witness {n}: {d}" for d in _end_differences(
            witness, end, w["end_snapshot_sha256"], w["end_snapshot"])]
    assert not diff, "\n".join(diff[:20])


def test_the_witnesses_are_the_writers_code_and_agree_with_the_recording(written):
    # A witness is only as good as its provenance: the code of the commit that added the
    # checkpoint, its end state the one its digest names, and its answers the recording's
    # within the tolerance (the recording was made by the same code on another CPU).
    side = written[0]
    for w in side["witnesses"]:
        assert hashlib.sha256(bytes.fromhex(w["end_snapshot"])).hexdigest() == \
            w["end_snapshot_sha256"]
        answers = [[bytes.fromhex(a) for a in ans] for ans in w["answers"]]
        assert not _differences(Golden(SIDE, None), answers,
                                [x for _, _, x in side["after"]], _opener(side))


def test_a_moved_answer_fails_outside_the_environment_and_a_last_bit_only_inside(written):
    # The tolerance is the stated one and no looser: a control voltage moved by 1e-6
    # relative (what a changed gain does, at the least) fails anywhere; one moved in its
    # last bit passes only where the comparison is not exact.
    side = written[0]
    open_ = _opener(side)
    key = direction_key(bytes.fromhex(side["key"]), "ctrl")
    want = next(bytes.fromhex(w[0]) for _, _, w in side["after"] if w)
    msg = open_(want)

    def moved(to) -> bytes:
        u = ((to(msg.u[0][0]), msg.u[0][1]), *msg.u[1:])
        return seal(key, encode(ControlPacket(msg.robot, msg.seq, msg.k, msg.t_ns, u, msg.N,
                                              msg.epoch, msg.sensor_epoch)))

    nudged, far = moved(lambda x: math.nextafter(x, math.inf)), moved(lambda x: x * (1 + 1e-6))
    assert nudged != want and far != want
    unknown, this_one = Golden(SIDE, None), Golden(SIDE, here())
    assert not unknown.datagram_differences([nudged], [want], open_)
    assert unknown.datagram_differences([far], [want], open_)
    assert unknown.datagram_differences([], [want], open_)
    # Here as the writer's environment: exact, when the venv is the lock's.
    assert this_one.exact == (drift() == {})
    if this_one.exact:
        assert this_one.datagram_differences([nudged], [want], open_)
