"""Writes tests/data/base_checkpoint_v2.msgpack and its sidecar base_checkpoint_v2.json.

The checkpoint file of a keyed base station (``base_station.shell.checkpoint_bytes``:
msgpack, the station's state format version 2, sealed with the checkpoint MAC) in the middle
of a scenario-e run over the scenario's lossy, delaying links, and beside it what a later
version must reproduce from it: the configuration it was made with (a checkpoint restores
only into a station of the same configuration), the measurements delivered after it with the
control datagrams the station answered to each, the state at the end (its digest, and the
snapshot itself so that another environment can compare it field by field) and the
numerical environment all this was computed in (``wsn_ugv.app.provenance``: within it the
answers are compared bit for bit, elsewhere within a tolerance, tests/goldens.py).

Run once, by the code whose format is to be kept (tests/base_station/test_checkpoint_compat.py
reads the files); running it again after a change of the format defeats the test. The code
since writes version 3 (base_station/checkpoint.py, which reads these files by migrating
them); ``--witness`` runs the writer's commit, so it still adds version-2 witnesses.

``--witness [COMMIT]`` adds to the sidecar what the code that wrote the files (COMMIT, by
default the commit that added the checkpoint file, taken from git into a scratch directory)
answers to the recorded measurements from the recorded checkpoint in *this* process's
numerical environment, with that environment: the bytes a later version must reproduce
here. The recording itself is left as it is; a witness whose answers do not agree with it
within the tolerance is refused (not the writer's code, or a changed checkpoint).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

KEY = bytes(range(1, 33))
SEED = 7
EPOCH = 1
RESTORED_EPOCH = 5
T_CHECKPOINT_S = 12.0
T_END_S = 16.0
HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SIDE = HERE / "base_checkpoint_v2.json"
CKPT = HERE / "base_checkpoint_v2.msgpack"

# Run by the writer's code (on sys.path first) in a child process: restore the recorded
# checkpoint, answer the recorded measurements, print the answers and the end snapshot.
REPLAY = """
import json, sys
from base_station.shell import station_from_checkpoint
from common.config import resolve_scenario
from common.system import build_system
side = json.loads(open(sys.argv[1]).read())
raw = open(sys.argv[2], "rb").read()
system = build_system(resolve_scenario(side["config"], side["scenario"]))
st, _ = station_from_checkpoint(raw, system, side["robot"], side["restored_epoch"],
                                bytes.fromhex(side["key"]), keep=side["keep"])
def answer(d, t):
    out = st.receive_datagram(d, t)
    if out is None:  # the Core contract (issue 24): the answers are pulled
        out = [g for g, _ in st.datagrams_to_send(t)]
    return out
answers = [[g.hex() for g in answer(bytes.fromhex(d), t)] for t, d, _ in side["after"]]
print(json.dumps({"answers": answers, "end_snapshot": st.snapshot().hex()}))
"""


def main() -> None:
    from base_station.shell import checkpoint_bytes, station_from_checkpoint
    from base_station.station import BaseStation
    from common.config import load_config, resolve_scenario
    from common.system import build_system
    from sensor_node.node import SensorNode
    from tests.harness import Loop
    from wsn_ugv.app.environment import environment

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
    orig, orig_pull = lp.station.receive_datagram, lp.station.datagrams_to_send

    def recording(data: bytes, now_ns: int) -> None:
        answers.append([now_ns, data.hex(), []])
        orig(data, now_ns)

    def pulled(now_ns: int) -> list[tuple[bytes, str]]:
        # The loop pulls the answers right after each measurement.
        out = orig_pull(now_ns)
        answers[-1][2] = [o.hex() for o, _ in out]
        return out

    lp.station.receive_datagram = recording  # type: ignore[method-assign]
    lp.station.datagrams_to_send = pulled  # type: ignore[method-assign]
    lp.run(T_END_S)
    assert len(answers) == len(lp.sc_delivered) - n0
    end = lp.station.snapshot()
    CKPT.write_bytes(ckpt)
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
        "end_snapshot": end.hex(),
        "environment": environment(),
    }
    SIDE.write_text(json.dumps(side, indent=1, sort_keys=True) + "\n")
    print(f"checkpoint {len(ckpt)} bytes at k={st.committed.k}, stats {side['station_stats']}, "
          f"history {len(st._history)}, sent {len(st.sent)}, "
          f"{len(answers)} measurements after it, "
          f"{sum(len(a[2]) for a in answers)} answered", file=sys.stderr)


def witness(commit: str | None) -> None:
    """Add the writer's answers in this environment to the sidecar (the module docstring)."""
    from common.auth import direction_key, verify
    from common.wire import decode
    from tests.goldens import Golden
    from wsn_ugv.app.environment import environment

    def git(*args: str) -> bytes:
        return subprocess.run(["git", "-C", str(ROOT), *args], check=True,
                              capture_output=True).stdout

    if commit is None:
        commit = git("log", "--diff-filter=A", "--format=%H", "--",
                     str(CKPT.relative_to(ROOT))).decode().split()[-1]
    commit = git("rev-parse", commit).decode().strip()
    side = json.loads(SIDE.read_text())
    with tempfile.TemporaryDirectory() as tree:
        tarfile.open(fileobj=BytesIO(git("archive", commit))).extractall(tree, filter="data")
        env = {**os.environ, "PYTHONPATH": tree}
        out = subprocess.run([sys.executable, "-c", REPLAY, str(SIDE), str(CKPT)], env=env,
                             cwd=tree, check=True, capture_output=True, text=True).stdout
    got = json.loads(out)
    end = bytes.fromhex(got["end_snapshot"])
    here = environment()
    recording = Golden(str(SIDE.relative_to(ROOT)), side.get("environment"))
    key = direction_key(bytes.fromhex(side["key"]), "ctrl")
    diff = []
    for i, ((_, _, want), answer) in enumerate(zip(side["after"], got["answers"], strict=True)):
        diff += recording.datagram_differences(
            [bytes.fromhex(a) for a in answer], [bytes.fromhex(w) for w in want],
            lambda d: decode(verify(key, d)), f"answer {i}")
    if diff:
        sys.exit(f"{commit[:12]}'s answers are not the recording's ({recording.describe()}):\n"
                 + "\n".join(diff[:20]))
    entry = {"code": commit, "environment": here, "answers": got["answers"],
             "end_snapshot_sha256": hashlib.sha256(end).hexdigest(), "end_snapshot": end.hex()}
    side["witnesses"] = [w for w in side.get("witnesses", []) if w["environment"] != here]
    side["witnesses"].append(entry)
    SIDE.write_text(json.dumps(side, indent=1, sort_keys=True) + "\n")
    print(f"witness of {commit[:12]} added for {here['blas']}, {here['numpy_simd']}: "
          f"agrees with the recording ({recording.describe()})", file=sys.stderr)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--witness", nargs="?", const="", default=None, metavar="COMMIT")
    a = ap.parse_args()
    if a.witness is None:
        main()
    else:
        witness(a.witness or None)
