"""The real-time emulator, run the way a user runs it: `wsn-ugv demo` on loopback.

These run on the wall clock (about 25 s each): the tests that only read a run share it
(``udp_demo``, ``zenoh_demo`` in conftest.py).
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common.config import load_config, resolve_scenario
from tests.demos import CENTRAL_SEED, DemoRun, run_demo
from wsn_ugv.app import agreement
from wsn_ugv.app.sim import simulate
from wsn_ugv.app.summary import TABLE1_FIGURES

pytestmark = pytest.mark.wallclock

# Gross guards (issue 23): each at least 10x beyond what the product reaches on a loaded
# 2-core host (stress-ng --cpu 2 beside the demo); the figures themselves are measured by
# `wsn-ugv selftest --long` (wsn_ugv/app/selftest/agreement.py), never asserted.
# Median actuation lateness: the spin keeps it at a few tens of us.
LATENESS_P50_GUARD_MS = 2.0
# Median excess latency of a leg over the virtual run's timing: under 4 ms.
EXCESS_P50_GUARD_MS = 50.0
# Median round trip beyond the link model's longest (both caps and the computing time).
RTT_P50_OVER_CAPS_GUARD_MS = 50.0
# The 99th percentile of the actuation lateness apart from the reported stalls, under a
# flood of malformed datagrams: under 1 ms.
MALFORMED_P99_GUARD_MS = 20.0

SUMMARY_KEYS = {"completed", "J1", "J2", "J3", "J4", "packets", "rejected", "lateness_ms",
                "rtt_ms", "addresses", "energy"}


def _demo(tmp_path: Path, *extra: str, port_base: int) -> tuple[int, dict, str]:
    d = run_demo(tmp_path, *extra, port_base=port_base)
    return d.rc, d.summary, d.log


def _lateness_apart_from_stalls(run: Path, summary: dict) -> np.ndarray:
    """Actuation lateness (ms) of the slots that overlap no host stall the sensor reported.

    Host stalls (the VM or a loaded machine not scheduling the process) are reported
    apart, in ``stalls``; this checks that report against the per-slot trace on the way.
    """
    sensor = json.loads((run / "sensor_summary.json").read_text())
    mon = sensor["stalls"]
    events = mon["events"]
    brief = {k: mon[k] for k in ("stalls", "stall_max_ms", "stall_total_ms", "by_kind")}
    assert summary["stalls"]["sensor"] == brief
    assert sum(mon["by_kind"].values()) == mon["stalls"]
    truncated = mon["stalls"] > len(events)
    assert len(events) == min(mon["stalls"], 100)
    threshold_ns = mon["threshold_ms"] * 1e6
    for e in events:
        assert e["start_ns"] <= e["deadline_ns"] <= e["end_ns"]
        assert e["lateness_ns"] == e["end_ns"] - e["deadline_ns"] > threshold_ns
    if events and not truncated:
        assert mon["stall_max_ms"] == max(e["lateness_ns"] for e in events) / 1e6
    with (run / "sensor_slots.csv").open() as f:
        rows = list(csv.DictReader(f))
    t = np.array([int(r["t_ns"]) for r in rows])
    now = np.array([int(r["now_ns"]) for r in rows])
    late = now - t
    assert len(rows) == sensor["slots"] == summary["lateness_ms"]["n"]
    assert summary["lateness_ms"]["max"] == pytest.approx(late.max() / 1e6)
    in_stall = np.zeros(len(rows), dtype=bool)
    for e in events:
        in_stall |= (t <= e["end_ns"]) & (e["start_ns"] <= now)
    # Past the 100 events the report keeps, stalls are unknown: those slots are left out.
    known = now <= events[-1]["end_ns"] if truncated else np.ones(len(rows), dtype=bool)
    # A slot later than one monitor period plus the threshold lies in a reported stall
    # (the monitor's tick due in that time was late by more than the threshold).
    slow = late > mon["period_ms"] * 1e6 + threshold_ns
    assert not np.any(slow & known & ~in_stall), (late[slow & known & ~in_stall] / 1e6).tolist()
    return late[known & ~in_stall] / 1e6


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _check_agreement(
    demo: DemoRun, scenario: str = "e", seed: int = CENTRAL_SEED, min_compared: int = 30
) -> agreement.Agreement:
    """The wall-clock run against the virtual run of its seed (wsn_ugv/app/agreement.py):
    the identities that hold under any load. The indexes inside the timing ensemble after a
    divergence are a measurement (the selftest section reports them)."""
    s = demo.summary
    a = agreement.compare(demo.run, scenario, seed)
    print(f"agreement ({s['transport']}, {scenario}): {a.describe()}")
    assert not a.schedule_mismatches, a.schedule_mismatches[:10]
    assert min(a.compared["sc"], a.compared["ca"]) >= min_compared, a.compared
    assert a.explained, f"the run diverged with no datagram to explain it: {a.describe()}"
    # Gross guard: a proxy or a shell that holds every datagram back, not the host's tail.
    for leg, ex in a.excess_ms.items():
        assert len(ex) > min_compared // 2, (leg, a.describe())
        assert np.median(ex) < EXCESS_P50_GUARD_MS, (leg, a.describe())
    if a.first_divergent_slot is None:
        for k in TABLE1_FIGURES:
            assert s[k] == pytest.approx(a.virtual[k], rel=1e-9, abs=0.0), k
        return a
    # After a crossing the trajectory is another one: its indexes against the timing
    # ensemble are the selftest section's figures (and the shared run's, in the test of
    # that section below), not a pass/fail.
    for k in TABLE1_FIGURES:
        assert math.isfinite(s[k]), k
    return a


def test_demo_e_agrees_with_virtual_time(udp_demo):
    s = udp_demo.summary
    assert udp_demo.rc == 0, udp_demo.log
    assert SUMMARY_KEYS <= set(s)
    assert s["completed"] is True
    _check_agreement(udp_demo)


def test_demo_reports_timing_packets_energy_and_complete_traces(udp_demo):
    cfg = load_config()
    sc = resolve_scenario(cfg, "e")
    virtual = [simulate(sc, seed).summary() for seed in (1, 2, 3, 4, 5, CENTRAL_SEED)]
    s = udp_demo.summary
    run = udp_demo.run
    # Every actuation instant's lateness was recorded, and deadlines are absolute.
    sensor = json.loads((run / "sensor_summary.json").read_text())
    assert s["lateness_ms"]["n"] == sensor["slots"] > 200
    assert s["lateness_ms"]["p50"] < LATENESS_P50_GUARD_MS, s["lateness_ms"]
    # The round trip (1) measured by the sensor: every one at least eta_sc + eta_ca (no
    # datagram leaves the proxy before its sampled delay, whatever the host), and the
    # median not grossly beyond the caps plus the computing time. (The tail beside the
    # host's stalls is a figure of the selftest report.)
    net = cfg["network"]
    assert s["rtt_ms"]["n"] > 20
    assert (net["sc"]["eta"] + net["ca"]["eta"]) * 1e3 <= s["rtt_ms"]["min"], s["rtt_ms"]
    caps_ms = (net["sc"]["cap"] + net["ca"]["cap"] + net["compute_delay"]) * 1e3
    assert s["rtt_ms"]["p50"] < caps_ms + RTT_P50_OVER_CAPS_GUARD_MS, s["rtt_ms"]
    for d in ("sc", "ca"):
        p = s["packets"][d]
        assert p["sent"] == p["delivered"] + p["dropped"]
    # The radio energy counts the datagrams the processes really sent and received, and
    # lands where the virtual runs put it (the same model on the same traffic).
    e = s["energy"]
    assert e["sensor"]["always_on"]["datagrams_sent"] == s["packets"]["sc"]["sent"]
    assert e["base"]["datagrams_sent"] == s["packets"]["ca"]["sent"]
    assert e["sensor"]["always_on"]["datagrams_received"] == s["packets"]["ca"]["delivered"]
    for key in (("sensor", "always_on", "energy_mJ"), ("sensor", "duty_cycled", "energy_mJ"),
                ("motors_mJ",), ("bytes_sent", "ca")):
        def get(d, key=key):
            for k in key:
                d = d[k]
            return d
        vals = [get(v["energy"]) for v in virtual]
        # A gross guard: the trajectory after a slot crossing is another one (its traffic
        # too), so the wall run's energy is only near the virtual runs', not inside them.
        assert 0.5 * min(vals) <= get(e) <= 2.0 * max(vals), (key, get(e), min(vals), max(vals))
    # The traces are complete: one row per slot, one per packet through the proxy, one per
    # control packet the robot accepted.
    slots = (run / "sensor_slots.csv").read_text().splitlines()
    assert len(slots) == sensor["slots"] + 1
    netem = (run / "netem.csv").read_text().splitlines()
    assert netem[0] == ("direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate,"
                        "queue_ns,drop_reason")
    assert len(netem) - 1 == s["packets"]["sc"]["sent"] + s["packets"]["ca"]["sent"]
    receipts = (run / "sensor_receipts.csv").read_text().splitlines()
    assert receipts[0] == "t_ns,k,seq,read_ns"
    assert len(receipts) - 1 == sensor["control_received"]
    # A packet is handed to the node after the kernel stamped it (the read's clock is read
    # once recvmsg has returned: strictly later), never at or before.
    for row in receipts[1:]:
        t_ns, _, _, read_ns = map(int, row.split(","))
        assert t_ns < read_ns, row


def test_demo_live_view_holds_every_series(udp_demo):
    # The live view, read back with rerun's own API: the trajectory and every series,
    # each with one sample per event that produced it.
    from wsn_io.viz import read_rrd

    s, run = udp_demo.summary, udp_demo.run
    sensor = json.loads((run / "sensor_summary.json").read_text())
    files = [Path(f) for f in s["rerun"]["files"]]
    assert {f.name for f in files} == {"sensor.rrd", "base.rrd", "netem.rrd", "demo.rrd"}
    rrd = read_rrd(files)
    # The demo's own recording: the summary's figures as one table (wsn_ugv/app/summary.py).
    from wsn_ugv.app.demo_summary import summary_rows

    table = rrd["summary"]["static"]["TextDocument:text"]
    assert all(f"| {n} | {v} |" in table for n, v in summary_rows(s))
    assert "| path_error_p95 |" in table and "summary_error" not in s["rerun"]
    base = json.loads((run / "base_summary.json").read_text())
    n_slots, n_samples = sensor["slots"], len(
        (run / "sensor_samples.csv").read_text().splitlines()) - 1
    expect = {
        "world/true": n_slots, "world/robot": n_slots, "world/odometry": base["received"]
        - base["stale"], "speed/right/true": n_slots, "speed/left/true": n_slots,
        "speed/right/measured": n_samples, "speed/left/measured": n_samples,
        "speed/right/estimated": base["received"] - base["stale"],
        "speed/right/reference": base["received"] - base["stale"],
        "disturbance/true": n_slots, "disturbance/estimate": base["received"] - base["stale"],
        "voltage/right": n_slots, "voltage/left": n_slots, "actuator/buffer_depth": n_slots,
        "timing/lateness_ms": n_slots, "network/rtt_ms": s["rtt_ms"]["n"],
        "events/sensor_trigger": sensor["sent"], "events/controller_trigger": base["sent"],
    }
    for path, n in expect.items():
        assert rrd[path]["n"] == n, (path, rrd[path]["n"], n)
    true_xy = np.array(rrd["world/true"]["values"]["Points2D:positions"], dtype=float)
    want = np.array(sensor["truth"]["pose"])[:, :2]
    assert np.allclose(true_xy, want, atol=1e-5)
    assert rrd["world/reference"]["static_rows"] >= 1
    # Logging never delayed the loop: every enqueue was fast and nothing was dropped.
    assert sensor["rerun"]["dropped_queue_full"] == 0


def test_demo_leaves_no_process_behind(udp_demo):
    run = udp_demo.run
    for name in ("sensor_summary.json", "base_summary.json"):
        assert (run / name).exists()
    for log_name in ("sensor.log", "base.log", "netem.log"):
        text = (run / log_name).read_text()
        ready = [ln for ln in text.splitlines() if ": ready " in ln]
        pid = json.loads(ready[0].split("ready ", 1)[1])["pid"]
        assert _gone(pid)


def test_demo_e_half_over_zenoh_meets_the_same_acceptance(zenoh_demo):
    """Issue 18's e_half (the silent_kf plug-in, half e's traffic) over Zenoh through the
    relay: it completes and agrees with its virtual run as e does over UDP. It sends about
    35 measurements and 30 packets in a run, so fewer datagrams are compared than for e."""
    s = zenoh_demo.summary
    assert zenoh_demo.rc == 0, zenoh_demo.log
    assert s["transport"] == "zenoh" and s["scenario"] == "e_half"
    assert s["completed"] is True
    _check_agreement(zenoh_demo, "e_half", 1, min_compared=20)
    assert s["lateness_ms"]["p50"] < LATENESS_P50_GUARD_MS, s["lateness_ms"]
    for d in ("sc", "ca"):
        p = s["packets"][d]
        assert p["sent"] == p["delivered"] + p["dropped"]
    netem = (zenoh_demo.run / "netem.csv").read_text().splitlines()
    assert netem[0] == ("direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate,"
                        "queue_ns,drop_reason")
    assert len(netem) - 1 == s["packets"]["sc"]["sent"] + s["packets"]["ca"]["sent"]


def test_demo_keeps_timing_and_completes_under_malformed_input(tmp_path):
    rc, s, log = _demo(tmp_path, "--scenario", "d", "--seed", "2", "--malformed", "40",
                       port_base=47420)
    assert rc == 0, log
    assert s["completed"] is True
    assert s["malformed_sent"] > 1000
    # Both endpoints saw garbage and rejected it without stopping.
    assert s["rejected"]["sensor"] > 100
    assert s["rejected"]["base"] > 100
    assert 45.0 <= s["J4"] <= 50.0
    # Loose bound (the tight figures are in the benchmark): the loop kept its slots,
    # apart from the host stalls, which are reported separately.
    lateness = _lateness_apart_from_stalls(tmp_path / "run", s)
    if len(lateness) < 20:
        pytest.skip(f"the host stalled through all but {len(lateness)} slots: no bound to check")
    print(f"malformed flood: lateness apart from stalls p50 {np.median(lateness):.3f} ms, "
          f"p99 {np.percentile(lateness, 99):.3f} ms over {len(lateness)} slots")
    assert np.percentile(lateness, 99) < MALFORMED_P99_GUARD_MS


@pytest.mark.parametrize("module", ["sensor_node", "base_station"])
def test_process_exits_cleanly_on_sigterm(tmp_path, module):
    port = 47440 if module == "sensor_node" else 47442
    from wsn_io.keyfiles import write_secret

    write_secret(tmp_path / "auth.key")
    p = subprocess.Popen(
        [sys.executable, "-m", module, "--listen", f"127.0.0.1:{port}", "--peer",
         f"127.0.0.1:{port + 1}", "--out", str(tmp_path), "--key-file",
         str(tmp_path / "auth.key")],
        stderr=subprocess.PIPE, text=True,
    )
    t_end = time.monotonic() + 30
    line = ""
    while time.monotonic() < t_end:
        line = p.stderr.readline()
        if ": ready " in line:
            break
    assert ": ready " in line
    # About 15 slots from here (the default start delay is 0.5 s); at least 5 must be done
    # and traced whatever the host (a gross guard).
    time.sleep(2.0)
    p.send_signal(signal.SIGTERM)
    assert p.wait(10) == 0
    name = "sensor_summary.json" if module == "sensor_node" else "base_summary.json"
    summary = json.loads((tmp_path / name).read_text())
    if module == "sensor_node":
        rows = (tmp_path / "sensor_slots.csv").read_text().splitlines()
        assert len(rows) - 1 == summary["slots"] >= 5
        lat = np.array([float(r.split(",")[2]) - float(r.split(",")[1]) for r in rows[1:]])
        assert np.all(lat >= 0)
    else:
        assert summary["reason"] == "signal"


def test_sensor_and_netem_stop_when_the_base_summary_is_written(tmp_path):
    """`--stop-when FILE` (docker-compose.yml): a file left by an earlier run does not stop
    a new one; the file written during the run stops both, cleanly, within ~0.2 s."""
    from wsn_io.keyfiles import write_secret

    write_secret(tmp_path / "auth.key")
    flag = tmp_path / "base_summary.json"
    flag.write_text("{}")
    os.utime(flag, (time.time() - 60, time.time() - 60))  # an earlier run's
    cli = [sys.executable, "-m", "wsn_ugv.app.cli"]
    procs = {
        "sensor": subprocess.Popen(
            [*cli, "sensor", "--listen", "127.0.0.1:47450", "--peer", "127.0.0.1:47451",
             "--out", str(tmp_path / "s"), "--key-file", str(tmp_path / "auth.key"),
             "--duration", "60", "--stop-when", str(flag)],
            stderr=subprocess.PIPE, text=True),
        "netem": subprocess.Popen(
            [*cli, "netem", "--sensor-side", "127.0.0.1:47451", "--base-side",
             "127.0.0.1:47452", "--sensor", "127.0.0.1:47450", "--base", "127.0.0.1:47453",
             "--duration", "60", "--stop-when", str(flag)],
            stderr=subprocess.PIPE, text=True),
    }
    try:
        for name, p in procs.items():
            t_end = time.monotonic() + 30
            line = ""
            while time.monotonic() < t_end and ": ready " not in line:
                line = p.stderr.readline()
            assert ": ready " in line, name
        time.sleep(1.0)
        assert all(p.poll() is None for p in procs.values()), "a stale file stopped a run"
        flag.write_text('{"process": "base"}')
        t0 = time.monotonic()
        for name, p in procs.items():
            assert p.wait(10) == 0, name
        assert time.monotonic() - t0 < 3.0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    summary = json.loads((tmp_path / "s" / "sensor_summary.json").read_text())
    assert summary["slots"] >= 10


def test_the_agreement_section_reports_the_shared_demo(udp_demo):
    """`wsn-ugv selftest --long`'s agreement section (wsn_ugv/app/selftest/agreement.py) on
    the shared demo run: the excess latency per leg, the lateness and the round trip beside
    the host measured in the same run, and every index beside the virtual run's (and the
    timing ensemble's interval after a divergence)."""
    from wsn_ugv.app.selftest.agreement import figures_of

    figs, facts = figures_of(udp_demo.run, udp_demo.summary, "udp")
    by = {f.name: f for f in figs}
    lat = udp_demo.summary["lateness_ms"]
    assert by["actuation_lateness"].n == lat["n"]
    assert by["actuation_lateness"].max == pytest.approx(lat["max"])
    assert by["round_trip"].p50 == udp_demo.summary["rtt_ms"]["p50"]
    for leg in ("sc", "ca"):
        assert by[f"excess_latency_{leg}"].n > 15
        assert by[f"excess_latency_{leg}"].base_p99 is not None  # the same run's host
    for k in TABLE1_FIGURES:
        assert by[k].p50 == udp_demo.summary[k] and by[k].baseline == "virtual run"
    assert facts["udp: every divergence explained"] is True
    diverged = facts["udp: first divergent slot"] is not None
    assert all(("ensemble_lo" in by[k].context) == diverged for k in TABLE1_FIGURES)
