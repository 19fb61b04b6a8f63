"""The sensor node's shell on the wall clock: a control packet that arrives while the shell
spins before an actuation instant is in the buffer at that instant, as in virtual time.

A real base station and sensor node (UDP) with a relay between them that holds each
control packet and sends it a set time before one of the sensor's slot deadlines: 1.2 ms
(handed to the node during the spin) or 0.3 ms (nearer than the early-receive guard: kept
for the instant, when its cost delays the actuation). The shell used to take what arrived
during its spin only after the spin, stamped after the deadline, so the slot played the
previous packet. About 20 s.
"""

from __future__ import annotations

import csv
import os
import selectors
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.ports import free_ports
from tests.processes import kill_all, node_argv, ready, spawn
from wsn_io.keyfiles import write_secret

ROOT = Path(__file__).resolve().parents[2]
T_NS = 100_000_000  # the slot period T of the default configuration
SPIN_NS = 1_500_000  # the shell's default --spin-ms
LEADS_NS = (1_200_000, 300_000)


class HoldingRelay(threading.Thread):
    """sensor -> base at once; base -> sensor held until ``lead`` before a slot deadline
    of the sensor (at least 5 ms ahead), sent with a final spin; records (sent, deadline)."""

    def __init__(self, sc: tuple[int, int], ca: tuple[int, int]) -> None:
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
        self.t0: int | None = None  # the sensor's start_ns: slot s is due at t0 + s T
        # (before the send, after it, the deadline, the lead)
        self.sent: list[tuple[int, int, int, int]] = []
        self.halt = threading.Event()

    def run(self) -> None:
        # Away from the sensor node's CPU: its spin runs under SCHED_FIFO and would hold a
        # relay on the same CPU off until the deadline.
        os.sched_setaffinity(threading.get_native_id(), {1})
        n = 0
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
                    self.sent.append((t, time.monotonic_ns(), deadline, lead))

    def stop(self) -> None:
        self.halt.set()
        self.join(5)
        for s in self.routes:
            s.close()



@pytest.mark.wallclock
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2 or not {0, 1} <= os.sched_getaffinity(0),
                    reason="needs CPUs 0 and 1: the sensor node on one, the relay on the other")
def test_a_packet_arriving_during_the_spin_is_played_at_that_instant(tmp_path):
    key = tmp_path / "auth.key"
    write_secret(key)
    out = tmp_path / "run"
    p_sensor, p_base, r_sc, r_ca = free_ports(4)
    relay = HoldingRelay((r_sc, p_base), (r_ca, p_sensor))
    relay.start()
    logs: dict[str, list[str]] = {"base": [], "sensor": []}
    base = spawn(node_argv("base_station", p_base, r_ca, out, key,
                           "--duration", "60", "--linger", "60"))
    procs = [base]
    try:
        ready(base, "base", logs["base"])
        sensor = spawn(node_argv("sensor_node", p_sensor, r_sc, out, key, "--duration", "12",
                                 "--start-delay", "0.5", "--cpus", "0"))
        procs.append(sensor)
        line = ready(sensor, "sensor", logs["sensor"])
        relay.t0 = line["start_ns"]
        # Zenoh's callback must be able to stamp a sample while the loop spins.
        assert line["gil_switch_interval_s"] <= 0.0005
        assert sensor.wait(60) == 0, "".join(logs["sensor"])
        base.terminate()
        assert base.wait(30) == 0, "".join(logs["base"])
    finally:
        kill_all(procs)
        relay.stop()

    with open(out / "sensor_receipts.csv", newline="") as f:
        receipts = [(int(r["t_ns"]), int(r["k"])) for r in csv.DictReader(f)]
    with open(out / "sensor_slots.csv", newline="") as f:
        slots = list(csv.DictReader(f))
    kp_at = {int(r["t_ns"]): r["kp"] for r in slots}
    lateness = {int(r["t_ns"]): int(r["now_ns"]) - int(r["t_ns"]) for r in slots}
    # Judged: the packets the relay really sent inside the spin, the whole send call in it
    # (loopback delivers within the call): a late wake-up of the relay's thread, or the
    # thread held off between its clock and the send (a fresh-clone run: the packet's
    # kernel stamp 5.4 ms after the relay's clock), puts a packet outside; it is not judged.
    judged = []
    for before, after, deadline, lead in relay.sent:
        if deadline - SPIN_NS + 100_000 <= before and after <= deadline - 150_000:
            got = [(t, k) for t, k in receipts if before - 50_000 <= t <= deadline + 5_000_000]
            judged.append((deadline, lead, got))
    print(f"{len(relay.sent)} packets held, {len(judged)} sent inside a spin; leads "
          f"{sorted({lead for _, lead, _ in judged})}")
    assert len(judged) >= 6 and {lead for _, lead, _ in judged} == set(LEADS_NS)
    for deadline, lead, got in judged:
        assert len(got) == 1, (lead, got)
        (t, k), = got
        # Taken before the instant, with the time it was read in the spin ...
        assert deadline - SPIN_NS < t < deadline, (lead, (deadline - t) / 1e3)
        # ... and played from it at that very instant.
        assert kp_at[deadline] == str(k), (lead, kp_at[deadline], k)
    # What the spin's reads buy: a packet 1.2 ms ahead was handed to the node during the
    # spin, so its slot acts as promptly as a slot without a packet; one 0.3 ms ahead (in
    # the guard) is handed over at the instant, before the actuation, and that slot pays
    # for it. Each against the slots without a packet of the same run.
    by_lead = {lead: [lateness[d] for d, ld, _ in judged if ld == lead] for lead in LEADS_NS}
    held = {d for *_, d, _ in relay.sent}
    none = [v for d, v in lateness.items() if d not in held and d > relay.sent[0][2]]
    base = np.median(none)
    extra = {lead: float(np.median(v) - base) for lead, v in by_lead.items()}
    print(f"slot lateness median without a packet {base / 1e3:.1f} us; extra with one "
          + ", ".join(f"{lead // 1000} us ahead: {x / 1e3:.1f} us" for lead, x in extra.items()))
    assert extra[1_200_000] <= max(0.5 * extra[300_000], 20_000), extra
