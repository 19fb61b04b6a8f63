"""Restarts without a way in (issue 16): replays of authentic datagrams around a restart of
the base station, checkpoints that are changed or come from another host, a backlog after a
stall, and the robot's refusal of a plan made before the watchdog stopped it.

Driven on the sans-IO cores with a key, over an ideal network (40 ms each way) in virtual
time; tests/wsn_ugv/app/test_restart_attack.py does the same with real processes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from base_station.checkpoint import V2_FIELDS, VERSION
from base_station.shell import checkpoint_bytes, station_from_checkpoint
from base_station.station import BaseStation
from common.auth import checkpoint_key, open_file, seal_file
from common.wire import decode
from sensor_node.node import SensorNode
from tests.base_station.test_station import _system
from tests.cores import Tap, answer_batch
from wsn_io.keyfiles import read_key_file, write_secret

KEY = bytes(range(1, 33))
MS = 1_000_000
S = 1_000_000_000


class Run:
    """A keyed sensor node and base station; the base can be killed, restarted (fresh or from
    its last checkpoint) and fed datagrams of the test's own (an attacker's replays)."""

    def __init__(self, name: str = "e", seed: int = 1, sensor_clock_s: float = 0.0) -> None:
        self.system = _system(name)
        # The robot's clock reads sensor_clock_s at slot 0; the base host's clock reads 0.
        self.sensor_clock = int(sensor_clock_s * S)
        self.node = Tap(SensorNode(self.system, seed, t0_ns=self.sensor_clock, epoch=1, key=KEY))
        self.late_ns = 0  # the robot's process runs this late (a stalled sensor node)
        self.base: BaseStation | None = Tap(BaseStation(self.system, epoch=1, key=KEY))
        self.boots = 1
        self.slot = 0
        self.sent: list[tuple[int, bytes]] = []  # every measurement the robot sent
        self.snap: bytes | None = None
        self.fresh: list[int] = []  # times at which the robot accepted a fresh command
        self.clock_offset = 0  # the base host's clock minus the robot's

    def run_until(self, t_s: float) -> Run:
        T = self.system.T_ns
        while self.slot * T < t_s * S:
            t = self.slot * T
            late = max(0, self.late_ns - t)  # a stall until late_ns: the slots run then
            robot = self.sensor_clock + t + late
            data = self.node.sample(robot)
            self.node.actuate(robot)
            if data is not None:
                self.sent.append((t, data))
                if self.base is not None:
                    at = t + late + 40 * MS + self.clock_offset
                    for pkt in self.base.answer(data, at):
                        self.to_node(pkt, robot + 80 * MS)
                    self.snap = checkpoint_bytes(self.base, t + self.clock_offset, KEY)
            self.slot += 1
        return self

    def to_node(self, pkt: bytes, t: int) -> None:
        """A control packet to the robot at ``t`` on the robot's clock."""
        st = self.node.stats
        before = st.round_trips - st.control_stale - st.control_expired - st.control_outdated
        self.node.receive_datagram(pkt, t)
        if st.round_trips - st.control_stale - st.control_expired - st.control_outdated > before:
            self.fresh.append(t)

    def kill(self) -> None:
        self.base = None

    def restart(self, resume: bool) -> None:
        self.boots += 1
        if resume:
            assert self.snap is not None
            station, _ = station_from_checkpoint(
                self.snap, self.system, "ugv1", self.boots, KEY, keep=64
            )
            self.base = Tap(station)
        else:
            self.base = Tap(BaseStation(self.system, epoch=self.boots, key=KEY))

    def replay(self, datagrams: list[bytes], t: int) -> None:
        assert self.base is not None
        for d in datagrams:
            for pkt in self.base.answer(d, t + self.clock_offset):
                self.to_node(pkt, self.sensor_clock + t + 40 * MS)

    def now(self) -> int:
        return self.slot * self.system.T_ns


def _pick(run: Run, which: str, t_kill: float, t_up: float) -> list[bytes]:
    early = [d for t, d in run.sent if t < 2 * S]
    down = [d for t, d in run.sent if t_kill * S <= t < t_up * S]
    rng = np.random.default_rng(3)
    return {
        "early": [early[len(early) // 2]],
        "down": [down[len(down) // 2]],
        "newest_down": [down[-1]],
        "all_shuffled": [run.sent[i][1] for i in rng.permutation(len(run.sent))],
    }[which]


@pytest.mark.parametrize("restart", ["fresh", "resume"])
@pytest.mark.parametrize("which", ["early", "down", "newest_down", "all_shuffled"])
def test_no_replay_at_a_restart_stops_fresh_commands_for_more_than_1_s(restart, which):
    # The base station dies at 5 s and comes back at 15 s; as it comes back, an attacker
    # replays authentic measurements it recorded (before the fix: none of the first, a
    # downtime one, or everything, left the robot braked for good: 0 fresh commands).
    run = Run().run_until(5.0)
    run.kill()
    run.run_until(15.0)
    run.restart(resume=restart == "resume")
    run.replay(_pick(run, which, 5.0, 15.0), run.now())
    t_end = run.now()
    n0 = len(run.fresh)
    run.run_until(30.0)
    after = [t for t in run.fresh[n0:] if t >= t_end]
    assert after, f"no fresh command after the replay; refused {run.base.refused()}"
    assert after[0] - t_end <= 1 * S, (after[0] - t_end) / S
    # And they keep coming, as in a run without the replay (30-40 in 15 s).
    assert len(after) >= 25, (len(after), run.base.refused())


@pytest.mark.parametrize("sensor_clock_s", [0.0, 86400.0])
def test_a_stalled_robot_or_a_robot_clock_ahead_never_makes_live_measurements_implausible(
    sensor_clock_s,
):
    # The robot's process stalls 7 s (its samples of then are taken late, all at once), and
    # its clock may read a day more than the base host's: the bound is on the robot's clock
    # and bounded by its earliest samples, so neither refuses what comes after.
    run = Run(sensor_clock_s=sensor_clock_s).run_until(4.0)
    run.late_ns = 11 * S
    run.run_until(12.0)
    n0 = len(run.fresh)
    run.run_until(20.0)
    assert run.base.stats.implausible == 0, run.base.refused()
    assert len(run.fresh) - n0 >= 12  # about 2 a second, as without the stall


def test_a_late_sample_replayed_first_after_a_restart_is_corrected_by_live_traffic():
    # The robot stalled 7 s (its samples of then carry late timestamps); later the base
    # restarts without a checkpoint and the attacker replays first the latest-taken sample
    # of the stall. Taken as
    # the time reference it makes the live samples look early; the second live one
    # corrects it.
    run = Run().run_until(3.0)
    run.late_ns = 10 * S
    run.run_until(10.0)
    run.kill()
    run.run_until(20.0)
    run.restart(resume=False)
    stalled = [d for t, d in run.sent if 3 * S <= t < 10 * S]
    late = max(stalled, key=lambda d: decode(d[:-18]).t_ns - decode(d[:-18]).k * 200 * MS)
    run.replay([late], run.now())
    t_end = run.now()
    n0 = len(run.fresh)
    run.run_until(30.0)
    after = [t for t in run.fresh[n0:] if t >= t_end]
    assert after and after[0] - t_end <= 1 * S, (after[:1], run.base.refused())
    assert len(after) >= 20 and run.base.stats.implausible <= 1, run.base.refused()


def test_replays_to_a_station_that_never_restarted_are_no_ops():
    run = Run().run_until(10.0)
    answered = len(run.fresh)
    run.replay([d for _, d in run.sent], run.now())
    assert len(run.fresh) == answered  # nothing the robot takes
    assert run.base.refused()["replay"] + run.base.refused()["stale"] >= len(run.sent) - 1
    t_end = run.now()
    run.run_until(13.0)
    assert run.fresh[-1] > t_end and run.fresh[len(run.fresh) - 5] > t_end


@pytest.mark.parametrize("old_s, new_s", [(0.0, 3600.0), (3600.0, 0.0), (0.0, 86400.0 * 365)])
def test_a_checkpoint_means_the_same_on_a_host_whose_clock_differs(old_s, new_s):
    # A checkpoint restored after a reboot or on another machine: the arrival times of the
    # new host are an hour (or a year) off the old one's. Before the fix, +1 h answered 0 of
    # 15 measurements (the checkpoint's CLOCK_MONOTONIC anchored the plausibility check).
    run = Run()
    run.clock_offset = int(old_s * S)
    run.run_until(6.0)
    run.kill()
    run.run_until(7.0)
    run.restart(resume=True)
    run.clock_offset = int(new_s * S)
    n0, k0, s0 = len(run.fresh), run.base.stats.received, len(run.sent)
    run.run_until(10.0)
    assert run.base.stats.implausible == 0
    # Every measurement sent since is acted on, and commands flow.
    assert run.base.stats.received - k0 == len(run.sent) - s0 >= 8
    assert len(run.fresh) - n0 >= 5


def test_the_replay_window_survives_in_the_checkpoint():
    run = Run().run_until(6.0)
    run.kill()
    run.restart(resume=True)
    assert run.base is not None and run.base.decoder.window.top >= 0
    seen = [d for t, d in run.sent if t < 5.5 * S]
    received = run.base.stats.received
    run.replay(seen[-10:], run.now())
    assert run.base.decoder.rejected["replay"] == 10 and run.base.stats.received == received


# -- checkpoints ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def checkpoint() -> tuple[Run, bytes]:
    run = Run().run_until(8.0)
    return run, run.snap


@settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_no_changed_checkpoint_is_accepted(checkpoint, data):
    # Before the fix 2,404 of 3,000 random single-byte changes were accepted silently.
    run, snap = checkpoint
    b = bytearray(snap)
    n = data.draw(st.integers(1, 4), label="bytes changed")
    for _ in range(n):
        i = data.draw(st.integers(0, len(b) - 1), label="offset")
        b[i] = data.draw(st.integers(0, 255).filter(lambda v, i=i: v != snap[i]), label="value")
    if bytes(b) == snap:
        return
    with pytest.raises(ValueError):
        station_from_checkpoint(bytes(b), run.system, "ugv1", 9, KEY)


def test_a_truncated_or_extended_checkpoint_or_another_key_is_refused(checkpoint):
    run, snap = checkpoint
    for bad in (snap[:-1], snap[: len(snap) // 2], snap + b"\0", b"", snap[:-16]):
        with pytest.raises(ValueError):
            station_from_checkpoint(bad, run.system, "ugv1", 9, KEY)
    with pytest.raises(ValueError, match="does not verify"):
        station_from_checkpoint(snap, run.system, "ugv1", 9, bytes(range(2, 34)))
    station, _ = station_from_checkpoint(snap, run.system, "ugv1", 9, KEY)
    assert station.committed is not None and station.committed.k == run.base.committed.k


def _resealed(snap: bytes, change) -> bytes:
    """The checkpoint with its station state changed by ``change`` (a dict edit) and sealed
    again with the right key: what only validation can refuse."""
    outer = msgpack.unpackb(open_file(checkpoint_key(KEY), snap), raw=False)
    change(outer["state"])
    return seal_file(checkpoint_key(KEY), msgpack.packb(outer, use_bin_type=True))


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("stats", {"received": "many"}, "stats"),
        ("stats", [1, 2], "stats"),
        ("sensor_epoch", "x", "sensor_epoch"),
        ("sensor_epoch", -1, "sensor_epoch"),
        ("seq", 2**64 - 1, "seq"),
        ("t0_ns", 1.5, "t0_ns"),
        ("window", {"epoch": 1, "top": 5, "bits": -1}, "bits"),
        ("window", None, "replay window"),
        ("done_k", 10**12, "done_k"),
        ("last_y", [[2], b"\0" * 8], "bytes for shape"),
        ("u_bar", [[2], b"\xff" * 16], "not finite"),
        ("sent", [[3, [[40, 2], b"\0" * 640]]] * 2 + [["a", None]], "sent"),
        ("switches", [[5, 3], [1, 1]], "increasing"),
        ("extra", 1, "unknown"),
    ],
)
def test_every_checkpoint_field_is_validated_with_a_clear_error(checkpoint, field, value,
                                                                  message):
    run, snap = checkpoint

    def change(state):
        state[field] = value

    with pytest.raises(ValueError, match=message):
        station_from_checkpoint(_resealed(snap, change), run.system, "ugv1", 9, KEY)


def test_a_stats_counter_of_the_wrong_type_is_refused(checkpoint):
    # Before the fix a stats field of the wrong type crashed --resume with a traceback.
    run, snap = checkpoint
    for bad in ("many", -1, 1.5, None, [1]):
        def change(state, bad=bad):
            state["stats"] = {**state["stats"], "received": bad}

        with pytest.raises(ValueError, match="stats.received"):
            station_from_checkpoint(_resealed(snap, change), run.system, "ugv1", 9, KEY)


_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=4)
    | st.binary(max_size=24),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=3), inner,
                                                                max_size=3),
    max_leaves=8,
)


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_a_checkpoint_with_any_field_replaced_loads_or_is_refused_never_a_traceback(
    checkpoint, data
):
    # Without a key (--insecure) nothing but validation stands between the bytes and the
    # station; with one, a checkpoint sealed by a buggy writer. ValueError or a working
    # station, never another exception, and a station that loaded answers a measurement.
    run, snap = checkpoint
    state = msgpack.unpackb(snap[:-18], raw=False)["state"]
    field = data.draw(st.sampled_from(sorted(state)), label="field")
    value = data.draw(_values, label="value")

    def change(s):
        s[field] = value

    try:
        station, _ = station_from_checkpoint(_resealed(snap, change), run.system, "ugv1", 9, KEY)
    except ValueError:
        return
    # It loaded (the value was valid for the field): it must work.
    station.receive_datagram(run.sent[-1][1], run.now())


# -- a backlog after a stall, and plans made before the watchdog stopped the robot ------------


def test_a_station_that_wakes_up_with_a_backlog_answers_the_newest_only():
    # The base was stopped (SIGSTOP) for 6 s: 28 measurements were queued. Before the fix it
    # answered each, and the robot played a plan for a 2 s old sample.
    run = Run().run_until(5.0)
    base = run.base
    run.kill()
    run.run_until(11.0)
    queued = [(d, run.now()) for t, d in run.sent if t >= 5 * S]
    assert len(queued) >= 25
    # The network may have reordered them: the newest is not necessarily the last.
    queued = [queued[i] for i in np.random.default_rng(2).permutation(len(queued))]
    out = answer_batch(base, queued)
    assert len(out) == 1
    newest = max(decode(d[:-18]).k for d, _ in queued)
    assert decode(out[0][:-18]).k == newest
    assert base.stats.superseded == len(queued) - 1
    assert base.refused()["superseded"] == len(queued) - 1


def test_the_robot_does_not_play_a_plan_made_before_the_watchdog_stopped_it():
    run = Run().run_until(5.0)
    base = run.base
    run.kill()
    run.run_until(11.0)  # the watchdog stopped the robot 3.5 s after the last command
    node = run.node
    assert node.watchdog.active and node.watchdog.stopped_at is not None
    stop = node.watchdog.stopped_at
    before = [d for t, d in run.sent if 5 * S <= t < stop * run.system.T_ns]
    after = [d for t, d in run.sent if t > stop * run.system.T_ns]
    # The old station answers a sample of before the stop: refused, the robot stays braked.
    (pkt,) = base.answer(before[-1], run.now())
    run.to_node(pkt, run.now())
    assert node.stats.control_outdated == 1 and node.watchdog.active
    assert node.refused()["control_outdated"] == 1
    # One answering a sample taken since the stop is a command again.
    (pkt,) = base.answer(after[-1], run.now())
    n = len(run.fresh)
    run.to_node(pkt, run.now())
    assert len(run.fresh) == n + 1


def _as_v2_file(good: bytes, key: bytes, change=lambda state: None) -> bytes:
    """A v3 checkpoint file as version 2 wrote it (the shell's envelope around the station's
    bytes, each with v = 2), its state changed by ``change``, sealed with ``key``."""
    ck = msgpack.unpackb(open_file(checkpoint_key(key), good), raw=False)
    state = {k: ck["state"][k] for k in V2_FIELDS}
    change(state)
    body = msgpack.packb({"kind": "wsn-ugv/base-station", "v": 2, **state}, use_bin_type=True)
    outer = {"kind": "wsn-ugv/base-process", "v": 2, "t_ns": ck["t_ns"], "station": body}
    return seal_file(checkpoint_key(key), msgpack.packb(outer, use_bin_type=True))


def test_a_v2_file_of_this_station_loads_and_its_bad_fields_are_refused(checkpoint):
    # The migration keeps every check: a v2 file is the station it was, and a v2 file with
    # a bad field (sealed with the right key: a buggy writer) is refused as a v3 one is.
    run, snap = checkpoint
    station, t_ns = station_from_checkpoint(_as_v2_file(snap, KEY), run.system, "ugv1", 9, KEY)
    again, _ = station_from_checkpoint(snap, run.system, "ugv1", 9, KEY)
    assert station.snapshot() == again.snapshot() and t_ns == msgpack.unpackb(
        open_file(checkpoint_key(KEY), snap), raw=False)["t_ns"]

    def repeated(state):
        state["switches"][0][1:2] = state["switches"][0][:1]

    for change, message in ((lambda s: s.update(sensor_epoch="x"), "sensor_epoch"),
                            (repeated, "increasing"), (lambda s: s.pop("t0_lead"), "t0_lead")):
        with pytest.raises(ValueError, match=message):
            station_from_checkpoint(_as_v2_file(snap, KEY, change), run.system, "ugv1", 9, KEY)


@pytest.mark.live
@pytest.mark.parametrize("damage", ["byte", "unsealed", "other_key", "bad_field",
                                    "repeated_switch", "later_version", "v2_bad_field"])
def test_base_resume_refuses_a_damaged_checkpoint_with_one_line_and_exit_2(
    tmp_path, checkpoint, damage
):
    run, _ = checkpoint
    keyfile = tmp_path / "auth.key"
    write_secret(keyfile)
    key = read_key_file(keyfile)
    good = checkpoint_bytes(run.base, 1, key)
    if damage == "byte":
        raw = bytearray(good)
        raw[len(raw) // 3] ^= 0x01
        raw = bytes(raw)
    elif damage == "unsealed":
        raw = open_file(checkpoint_key(key), good)  # as written without a key
    elif damage == "other_key":
        raw = checkpoint_bytes(run.base, 1, bytes(range(3, 35)))
    elif damage == "v2_bad_field":  # a v2 file, as its code wrote it, with a bad field
        raw = _as_v2_file(good, key, lambda state: state.update(sensor_epoch="x"))
    else:  # sealed with the right key (a buggy writer, or a later wsn-ugv)
        outer = msgpack.unpackb(open_file(checkpoint_key(key), good), raw=False)
        state = outer["state"]
        if damage == "bad_field":
            state["sensor_epoch"] = "x"
        elif damage == "repeated_switch":
            assert len(state["switches"][0]) >= 2
            state["switches"][0][1] = state["switches"][0][0]
        else:
            outer["v"] = VERSION + 1
        raw = seal_file(checkpoint_key(key), msgpack.packb(outer, use_bin_type=True))
    out = tmp_path / "run"
    out.mkdir()
    (out / "base_checkpoint.msgpack").write_bytes(raw)
    r = subprocess.run(
        [sys.executable, "-m", "base_station", "--out", str(out), "--key-file", str(keyfile),
         "--resume", "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:9", "--rerun", "off"],
        capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parents[2],
    )
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "base_checkpoint.msgpack" in lines[0]
    want = {"byte": "does not verify", "unsealed": "not authenticated",
            "other_key": "does not verify", "bad_field": "sensor_epoch",
            "repeated_switch": "switches: slots not strictly increasing",
            "later_version": f"version {VERSION + 1} is newer",
            "v2_bad_field": "sensor_epoch"}[damage]
    assert want in lines[0], lines[0]


def test_refusals_are_logged_at_most_once_a_second_per_reason(caplog):
    from common.wire import Measurement, encode

    st_ = Tap(BaseStation(_system("e")))
    P = 200 * MS
    for k in range(5):
        st_.receive_datagram(encode(Measurement("ugv1", k, k, k * P, (0.1, 0.1), epoch=1)), k * P)
    caplog.clear()
    for i in range(200):  # 200 stale measurements in 0.4 s, then one more a second later
        st_.receive_datagram(encode(Measurement("ugv1", 10 + i, 1, P, (0.1, 0.1), epoch=1)),
                             5 * P + i * 2 * MS)
    st_.receive_datagram(encode(Measurement("ugv1", 300, 1, P, (0.1, 0.1), epoch=1)),
                         5 * P + 1500 * MS)
    lines = [r.getMessage() for r in caplog.records if "refused stale" in r.getMessage()]
    assert st_.stats.stale == 201 and len(lines) == 2, lines
    assert "(+199 similar suppressed)" in lines[1]


def test_corrupted_sample_indexes_far_ahead_stay_refused_and_do_not_correct_the_bound():
    # Without a key (--insecure) a bit flip can put k far ahead; two such on no common
    # timeline must not pass as "live traffic correcting the bound".
    from common.wire import Measurement, encode

    system = _system("e")
    st_ = Tap(BaseStation(system))
    P = 200 * MS

    def meas(seq, k, t):
        return encode(Measurement("ugv1", seq, k, t, (0.1, 0.1), epoch=1))

    for k in range(20):
        st_.receive_datagram(meas(k, k, k * P), k * P + 40 * MS)
    # Flipped bits of k (within run.t_max's bound: that check alone would refuse the rest).
    for seq, (k, t) in enumerate([(20 ^ 2**7, 20 * P), (21 ^ 2**8, 21 * P),
                                  (22 ^ 2**6, 22 * P)], start=20):
        assert st_.answer(meas(seq, k, t), t + 40 * MS) == []
    assert st_.stats.implausible == 3
    assert st_.answer(meas(30, 23, 23 * P), 23 * P + 40 * MS)  # answered
    assert st_.committed.k == 23
