"""The sensor node's shell on the wall clock: a control packet that arrives while the shell
spins before an actuation instant is in the buffer at that instant, as in virtual time.

A real base station and sensor node (UDP) with a relay between them that holds each
control packet and sends it a set time before one of the sensor's slot deadlines: 1.2 ms
(handed to the node during the spin) or 0.3 ms (nearer than the early-receive guard: kept
for the instant). The shell used to take what arrived during its spin only after the spin,
stamped after the deadline, so the slot played the previous packet.

Each packet is judged on its own kernel receive stamp, not on when the relay meant to send
it: a relay or a softirq the host held back puts a packet outside the spin, or past the
deadline, and it is then judged for the slot its stamp falls in. The run lasts until the
relay has sent enough packets into both parts of the spin (a few seconds; longer on a
loaded host). What the spin's reads buy in lateness (a packet ahead of the guard costs its
slot nothing) is a figure of the timing report (wsn_ugv/app/selftest/actuation.py), not a
bound here.
"""

from __future__ import annotations

import bisect
import csv
import json
import os
import selectors
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sensor_node.shell import EARLY_RECEIVE_GUARD_NS
from tests.ports import free_ports
from tests.processes import kill_all, node_argv, ready, spawn
from wsn_io.keyfiles import write_secret

ROOT = Path(__file__).resolve().parents[2]
T_NS = 100_000_000  # the slot period T of the default configuration
SPIN_NS = 1_500_000  # the shell's default --spin-ms
LEADS_NS = (1_200_000, 300_000)
# Packets the relay sends into each part of the spin before the test stops the run.
WANT_PER_LEAD = 5
# Of them, judged on their stamps, the test needs this many in each part: its point.
NEED_PER_PART = 3
# A stamp this near a deadline is not judged for either side of it: the kernel's
# CLOCK_REALTIME stamp is moved onto CLOCK_MONOTONIC with an offset read in user space.
STAMP_MARGIN_NS = 20_000
# Gross guard on the actuation's lateness in the slots a packet reached in the spin: a
# shell that sleeps through its spin or handles the packet 100 ms late fails it. The
# product's own figure is in the timing report (tens of us to a few hundred here, a few ms
# under stress-ng --cpu 2 without SCHED_FIFO: this guard is over 10x that).
GROSS_LATENESS_NS = 50_000_000


class HoldingRelay(threading.Thread):
    """sensor -> base at once; base -> sensor held until ``lead`` before a slot deadline
    of the sensor (at least 5 ms ahead), sent with a final spin; records (sent, deadline).

    Once it has sent :data:`WANT_PER_LEAD` packets of each lead inside the spin (by its own
    clock), it writes ``stop`` (the sensor's --stop-when)."""

    def __init__(self, sc: tuple[int, int], ca: tuple[int, int], stop: Path) -> None:
        super().__init__(daemon=True)
        self.sel = selectors.DefaultSelector()
        self.routes = {}
        for listen, to in (sc, ca):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", listen))
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ)
            self.routes[s] = ("127.0.0.1", to)
        self.ca_sock = s
        self.stop_file = stop
        self.t0: int | None = None  # the sensor's start_ns: slot s is due at t0 + s T
        # (before the send, after it, the deadline, the lead)
        self.sent: list[tuple[int, int, int, int]] = []
        self.policy = "other"
        self.halt = threading.Event()

    def run(self) -> None:
        # Away from the sensor node's CPU: its spin runs under SCHED_FIFO and would hold a
        # relay on the same CPU off until the deadline. Under SCHED_FIFO itself where
        # permitted, so that a loaded host (stress-ng, the other agents) does not make it
        # miss the spins it aims at; without, the run just lasts longer.
        tid = threading.get_native_id()
        os.sched_setaffinity(tid, {1})
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(10))
            self.policy = "fifo"
        except (PermissionError, OSError):
            pass
        n = 0
        inside = dict.fromkeys(LEADS_NS, 0)
        while not self.halt.is_set():
            for key, _ in self.sel.select(0.05):
                s = key.fileobj
                while True:
                    try:
                        data = s.recv(65536)
                    except BlockingIOError:
                        break
                    if s is not self.ca_sock or self.t0 is None:
                        s.sendto(data, self.routes[s])
                        continue
                    lead = LEADS_NS[n % len(LEADS_NS)]
                    n += 1
                    now = time.monotonic_ns()
                    slot = -(-(now + lead + 5_000_000 - self.t0) // T_NS)
                    deadline = self.t0 + slot * T_NS
                    at = deadline - lead
                    time.sleep(max(0.0, (at - now - 5_000_000) / 1e9))
                    while (t := time.monotonic_ns()) < at:
                        pass
                    s.sendto(data, self.routes[s])
                    after = time.monotonic_ns()
                    self.sent.append((t, after, deadline, lead))
                    if deadline - SPIN_NS < t and after < deadline - STAMP_MARGIN_NS:
                        inside[lead] += 1
                        if min(inside.values()) >= WANT_PER_LEAD:
                            self.stop_file.write_text("enough packets in the spin\n")

    def stop(self) -> None:
        self.halt.set()
        self.join(5)
        for s in self.routes:
            s.close()


def judge(receipts: list[tuple[int, int]], deadlines: list[int]) -> list[tuple[int, int, int]]:
    """(stamp, k, deadline) of each control packet with the slot deadline its kernel
    stamp makes it due at: the first at or after the stamp (split_at_instant's rule, as
    in virtual time); a stamp within STAMP_MARGIN_NS of a deadline is left out."""
    out = []
    for t, k in receipts:
        i = bisect.bisect_left(deadlines, t)
        if i == len(deadlines):
            continue  # after the last slot
        d = deadlines[i]
        if d - t < STAMP_MARGIN_NS or (i > 0 and t - deadlines[i - 1] < STAMP_MARGIN_NS):
            continue
        out.append((t, k, d))
    return out


@pytest.mark.wallclock
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2 or not {0, 1} <= os.sched_getaffinity(0),
                    reason="needs CPUs 0 and 1: the sensor node on one, the relay on the other")
def test_a_packet_arriving_during_the_spin_is_played_at_that_instant(tmp_path):
    key = tmp_path / "auth.key"
    write_secret(key)
    out = tmp_path / "run"
    stop = tmp_path / "enough"
    p_sensor, p_base, r_sc, r_ca = free_ports(4)
    relay = HoldingRelay((r_sc, p_base), (r_ca, p_sensor), stop)
    relay.start()
    logs: dict[str, list[str]] = {"base": [], "sensor": []}
    base = spawn(node_argv("base_station", p_base, r_ca, out, key,
                           "--duration", "120", "--linger", "120"))
    procs = [base]
    try:
        ready(base, "base", logs["base"])
        # Until the relay has what the test needs (--stop-when), at most a minute.
        sensor = spawn(node_argv("sensor_node", p_sensor, r_sc, out, key, "--duration", "60",
                                 "--start-delay", "0.5", "--cpus", "0",
                                 "--stop-when", str(stop)))
        procs.append(sensor)
        line = ready(sensor, "sensor", logs["sensor"])
        relay.t0 = line["start_ns"]
        # Zenoh's callback must be able to stamp a sample while the loop spins.
        assert line["gil_switch_interval_s"] <= 0.0005
        assert sensor.wait(120) == 0, "".join(logs["sensor"])
        base.terminate()
        assert base.wait(30) == 0, "".join(logs["base"])
    finally:
        kill_all(procs)
        relay.stop()

    with open(out / "sensor_receipts.csv", newline="") as f:
        receipts = [(int(r["t_ns"]), int(r["k"])) for r in csv.DictReader(f)]
    with open(out / "sensor_slots.csv", newline="") as f:
        slots = list(csv.DictReader(f))
    summary = json.loads((out / "sensor_summary.json").read_text())
    kp_at = {int(r["t_ns"]): r["kp"] for r in slots}
    lateness = {int(r["t_ns"]): int(r["now_ns"]) - int(r["t_ns"]) for r in slots}
    deadlines = sorted(kp_at)
    # The relay keeps the station's order and sends at most one packet a slot, none of
    # them seconds late: every packet the node got is one the buffer took, so the slot a
    # packet is due at plays the newest packet due by then.
    assert (summary["control_stale"], summary["control_expired"],
            summary["control_outdated"]) == (0, 0, 0), summary
    assert summary["control_received"] == len(receipts) > 0
    judged = judge(receipts, deadlines)
    parts = {"handed over in the spin": [], "kept for the instant": [], "before the spin": []}
    for t, k, d in judged:
        newest = max(k2 for t2, k2 in receipts if t2 <= d)
        # Played from the instant its stamp is due at, not a slot later ...
        assert kp_at[d] == str(newest), (k, newest, kp_at[d], (d - t) / 1e3)
        # ... and not before it arrived.
        i = deadlines.index(d)
        if i > 0:
            assert kp_at[deadlines[i - 1]] != str(k), (k, (d - t) / 1e3)
        part = ("before the spin" if d - t >= SPIN_NS else
                "handed over in the spin" if d - t > EARLY_RECEIVE_GUARD_NS else
                "kept for the instant")
        parts[part].append(d)
    print(f"relay {relay.policy}: {len(relay.sent)} packets held, {len(judged)} judged: "
          + ", ".join(f"{len(v)} {p}" for p, v in parts.items()))
    print("slot lateness median, us: "
          + ", ".join(f"{p} {np.median([lateness[d] for d in v]) / 1e3:.1f}"
                      for p, v in parts.items() if v)
          + f"; all slots {np.median(list(lateness.values())) / 1e3:.1f}")
    # The point of the test: packets stamped in both parts of the spin.
    assert len(parts["handed over in the spin"]) >= NEED_PER_PART, parts
    assert len(parts["kept for the instant"]) >= NEED_PER_PART, parts
    # Gross guard: the slots a packet reached in the spin still act within milliseconds.
    spun = parts["handed over in the spin"] + parts["kept for the instant"]
    assert np.median([lateness[d] for d in spun]) < GROSS_LATENESS_NS
