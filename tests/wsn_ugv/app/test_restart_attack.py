"""An attacker on the path replays captured authentic datagrams around a stall and a kill -9
of the base station: real processes on loopback (issue 16).

The sensor node and the base station talk through a relay in this test (the attacker's
position on the path: it forwards everything and records the measurements). The base is
stopped (SIGSTOP) for 6 s, then killed (kill -9) and restarted with ``--resume`` 4 s later;
as soon as it is ready the attacker replays the first measurement sent while it was down and
one of the run's first seconds, holding the live ones back until then. Before issue 16 the
robot got no fresh command after that (braked for good: 0 in 5 s), and after the stall the
base answered every queued measurement at once (29 packets in 0.3 s; a plan for a 1.7 s old
sample began to play). About 35 s.
"""

from __future__ import annotations

import csv
import json
import selectors
import signal
import socket
import threading
import time
from pathlib import Path

import pytest

from tests.ports import free_ports
from tests.processes import kill_all, node_argv, ready, spawn
from wsn_io.keyfiles import write_secret

ROOT = Path(__file__).resolve().parents[3]
S = 1_000_000_000
# Gross guards (issue 23), against a robot locked out after the replays (no fresh command)
# and a backlog answered datagram by datagram (29 packets in 0.3 s before issue 16):
FIRST_FRESH_GUARD_S = 3.0
MIN_FRESH_IN_5_S = 3
# The backlog's one answer and the measurements of the next 0.3 s (one per NT = 0.2 s),
# with one more for a relay that forwards the queue in two reads.
MAX_BURST = 4
# A plan's sample age when it began to play after the stall: one round trip (0.3 s here).
MAX_AGE_GUARD_S = 3.0


class Relay(threading.Thread):
    """Forwards sensor -> base and base -> sensor, recording each measurement with its time."""

    def __init__(self, sc: tuple[int, int], ca: tuple[int, int]) -> None:
        super().__init__(daemon=True)
        self.sel = selectors.DefaultSelector()
        self.socks = []
        for listen, to in (sc, ca):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", listen))
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ, ("127.0.0.1", to))
            self.socks.append(s)
        self.sc_sock = self.socks[0]
        self.measurements: list[tuple[int, bytes]] = []
        self.halt = threading.Event()
        self.drop_sc = False  # the attacker holds back the live measurements

    def run(self) -> None:
        while not self.halt.is_set():
            for key, _ in self.sel.select(0.05):
                s, to = key.fileobj, key.data
                while True:
                    try:
                        data = s.recv(65536)
                    except BlockingIOError:
                        break
                    if s is self.sc_sock:
                        self.measurements.append((time.monotonic_ns(), data))
                        if self.drop_sc:
                            continue
                    s.sendto(data, to)

    def stop(self) -> None:
        self.halt.set()
        self.join(5)
        for s in self.socks:
            s.close()




def _sleep_until(t_ns: int) -> None:
    time.sleep(max(0.0, (t_ns - time.monotonic_ns()) / S))


@pytest.mark.wallclock
def test_replays_around_a_stall_and_a_kill_9_never_lock_the_robot_out(tmp_path):
    key = tmp_path / "auth.key"
    write_secret(key)
    out = tmp_path / "run"
    p_sensor, p_base, r_sc, r_ca = free_ports(4)
    relay = Relay((r_sc, p_base), (r_ca, p_sensor))
    relay.start()
    base_cmd = node_argv("base_station", p_base, r_ca, out, key,
                         "--duration", "300", "--linger", "300")
    logs: dict[str, list[str]] = {"base": [], "base2": [], "sensor": []}
    base = spawn(base_cmd)
    procs = [base]
    try:
        ready(base, "base", logs["base"])
        sensor = spawn(node_argv("sensor_node", p_sensor, r_sc, out, key, "--duration", "300",
                                 "--start-delay", "0.5", "--stop-when", str(tmp_path / "stop")))
        procs.append(sensor)
        t0 = ready(sensor, "sensor", logs["sensor"])["start_ns"]
        # A stall: the base is stopped for 6 s (the watchdog brakes the robot meanwhile).
        _sleep_until(t0 + 4 * S)
        base.send_signal(signal.SIGSTOP)
        _sleep_until(t0 + 10 * S)
        t_cont = time.monotonic_ns()
        base.send_signal(signal.SIGCONT)
        # kill -9, and a restart from the checkpoint.
        _sleep_until(t0 + 14 * S)
        base.kill()
        base.wait(10)
        t_kill = time.monotonic_ns()
        # From here until its replay is in, the attacker holds back the live measurements (it
        # is on the path), so that the restarted base sees the replay first; the base stays
        # down 6 s or more, longer than the plausibility check's slack (h + 2 periods).
        relay.drop_sc = True
        time.sleep(4.0)
        base2 = spawn(base_cmd + ["--resume"])
        procs.append(base2)
        ready(base2, "base", logs["base2"])
        t_up = time.monotonic_ns()
        # The attacker replays authentic measurements straight to the base's port: the oldest
        # sent while the base was down and one of the first seconds; then it lets the live
        # ones through again. (Replaying every one sent while it was down, in any order, ends
        # no better: tests/base_station/test_restarts.py.)
        early = [d for t, d in relay.measurements if t < t0 + 2 * S]
        down = [d for t, d in relay.measurements if t_kill <= t < t_up]
        replays = [down[0], early[len(early) // 2]]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for d in replays:
                s.sendto(d, ("127.0.0.1", p_base))
        time.sleep(0.05)
        relay.drop_sc = False
        t_replay = time.monotonic_ns()
        _sleep_until(t_replay + 6 * S)
        (tmp_path / "stop").write_text("stop\n")
        assert sensor.wait(30) == 0, "".join(logs["sensor"])
        base2.send_signal(signal.SIGTERM)
        assert base2.wait(30) == 0, "".join(logs["base2"])
    finally:
        kill_all(procs)
        relay.stop()

    with open(out / "sensor_slots.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    first_play: dict[int, tuple[int, int]] = {}  # kp -> (slot, slot time) it began playing
    for r in rows:
        if r["kp"] not in ("", "None") and int(r["kp"]) not in first_play:
            first_play[int(r["kp"])] = (int(r["slot"]), int(r["t_ns"]))
    N = 2
    T = 100_000_000
    fresh_after = sorted(t for _, t in first_play.values() if t > t_replay)
    in_5s = [t for t in fresh_after if t <= t_replay + 5 * S]
    # After the stall: how old was each plan's sample when it began to play?
    ages = [(slot - kp * N) * T / S for kp, (slot, t) in first_play.items() if t_cont <= t < t_kill]
    with open(out / "base_sends.csv", newline="") as f:
        sends = [int(r["t_ns"]) for r in csv.DictReader(f)]
    burst = [t for t in sends if t_cont <= t < t_cont + 300_000_000]
    base_summary = json.loads((out / "base_summary.json").read_text())
    sensor_summary = json.loads((out / "sensor_summary.json").read_text())
    figures = {
        "replayed": len(replays),
        "first_fresh_command_after_replay_s": (
            None if not fresh_after else (fresh_after[0] - t_replay) / S
        ),
        "fresh_commands_in_5_s_after_replay": len(in_5s),
        "after_stall_max_sample_age_at_first_play_s": max(ages, default=None),
        "packets_sent_in_0.3_s_after_the_stall": len(burst),
        "base_refused": base_summary.get("refused"),
        "base_superseded": base_summary.get("superseded"),
        "sensor_refused": sensor_summary.get("refused"),
    }
    print("restart attack:", json.dumps(figures))
    # Gross guards (issue 23): before issue 16 no fresh command came at all; here the first
    # took under 0.3 s and a dozen came in 5 s on a loaded 2-core host.
    assert fresh_after and fresh_after[0] - t_replay <= FIRST_FRESH_GUARD_S * S, figures
    assert len(in_5s) >= MIN_FRESH_IN_5_S, figures
    # Every refusal is in the summaries, by reason (the station's own included).
    for k in ("implausible", "old_epoch", "stale", "superseded", "replay"):
        assert k in base_summary["refused"], figures
    assert base_summary["refused"]["replay"] >= 1, figures  # the early one: in the window
    for k in ("control_implausible", "control_old_epoch", "control_outdated"):
        assert k in sensor_summary["refused"], figures
    # The backlog of the stall was answered once, for its newest sample: about 30
    # measurements were queued, all but one superseded; every plan that began to play after
    # the stall answers a sample at least as new as those sent half a second before it
    # ended (the relay may still have held the last ones), where before issue 16 plans for
    # 1.7 s old samples played.
    assert base_summary["superseded"] >= 20, figures
    assert len(burst) <= MAX_BURST, figures
    with open(out / "sensor_samples.csv", newline="") as f:
        sent_before = [int(r["k"]) for r in csv.DictReader(f)
                       if r["sent"] == "True" and int(r["t_ns"]) < t_cont - S // 2]
    with open(out / "base_steps.csv", newline="") as f:
        answered = [int(r["k"]) for r in csv.DictReader(f) if int(r["t_ns"]) >= t_cont]
    assert answered and answered[0] >= max(sent_before), (answered[:3], max(sent_before))
    assert ages and min(kp for kp, (_, t) in first_play.items()
                        if t_cont <= t < t_kill) >= max(sent_before), figures
    assert max(ages) <= MAX_AGE_GUARD_S, figures
