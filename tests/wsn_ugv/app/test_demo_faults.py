"""kill -9 and restart of the processes on the wall clock: `wsn-ugv demo --fault SPEC`
(the wall-clock tier), and how a demo that dies or a bad checkpoint ends (live processes,
no timing figure: the parallel tier).

One demo run with three faults (about 35 s, longer on a loaded machine: a restarted base
station first imports python-control). The virtual-time versions, with the exact bounds, are in
tests/wsn_ugv/app/test_faults.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

# h N T + 0.5 s, plus a slot of slack for the wall clock's actuation instants: the
# fail-safe bound the design promises (docs/design.md, "Failure semantics").
STOP_BOUND_S = 4.0 + 0.5 + 0.1
# Gross guard (issue 23): a fault is done this long after its time at most (a restart, which
# starts a process, took up to 0.1 s on a loaded 2-core host; a kill 5 ms).
FAULT_LATE_GUARD_S = 1.0


def _demo(tmp_path: Path, spec: str, port_base: int) -> tuple[int, dict, str, Path]:
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--out", str(out), "--port-base",
         str(port_base), "--rerun", "off", "--seed", "3", "--fault", spec],
        capture_output=True, text=True, timeout=400,
    )
    return p.returncode, json.loads((out / "summary.json").read_text()), p.stdout + p.stderr, out


def _ready_pids(log: Path) -> list[int]:
    lines = [ln for ln in log.read_text().splitlines() if ": ready " in ln]
    return [json.loads(ln.split("ready ", 1)[1])["pid"] for ln in lines]


@pytest.mark.wallclock
def test_demo_survives_kill_9_of_the_base_and_the_proxy_and_a_sensor_reboot(tmp_path):
    """One run, three faults in turn: kill -9 of the base station (restarted from its
    checkpoint), of the proxy (restarted afresh), then a reboot of the sensor node (a new
    boot epoch: the mission runs again from the path start)."""
    times = (4, 5, 9, 10, 14, 15)
    rc, s, log, out = _demo(
        tmp_path, "kill:base@4,restart:base@5,kill:netem@9,restart:netem@10,"
        "kill:sensor@14,restart:sensor@15", 47480
    )
    assert rc == 0, log
    assert s["completed"] is True and s["ok"] is True
    kill_b, restart_b, kill_n, restart_n, kill_s, restart_s = s["faults"]
    print("faults: done late by", [round(r["done_at"] - at, 3) for r, at in
                                   zip(s["faults"], times, strict=True)], "s; at rest",
          [r["at_rest_after_last_command_s"] for r in (kill_b, kill_n)], "s after the last "
          "command; resumed after", [r["commands_resume_after_s"] for r in (restart_b,
                                                                             restart_n)], "s")
    # Each fault is done at its time, never before it (the supervisor waits for it), and
    # not grossly after it (a gross guard: the supervisor's timer).
    for rec, at in zip(s["faults"], times, strict=True):
        assert at <= rec["done_at"] < at + FAULT_LATE_GUARD_S, rec
    assert kill_b["exit"] == -9 and kill_n["exit"] == -9
    base = json.loads((out / "base_summary.json").read_text())
    sensor = json.loads((out / "sensor_summary.json").read_text())
    # The base station came back from its checkpoint (not afresh) and commands flowed again.
    assert base["resumed"] is not None and base["resumed"]["k"] > 0
    assert base["checkpoints"] > 10
    assert restart_b["ready_after_s"] > 0
    assert restart_b["commands_resume_after_s"] is not None
    assert restart_b["measurements_resume_after_s"] is not None
    # The proxy came back and traffic resumed, and no other process restarted for it: each
    # process was started once more than its own restarts.
    assert restart_n["commands_resume_after_s"] is not None
    assert restart_n["measurements_resume_after_s"] is not None
    assert len(_ready_pids(out / "base.log")) == 2
    assert _ready_pids(out / "base.log")[-1] == restart_b["pid"]
    assert len(_ready_pids(out / "netem.log")) == 2
    assert len(_ready_pids(out / "sensor.log")) == 2
    assert (out / "netem.boot0.csv").exists()
    # Whenever the commands stopped long enough, the watchdog brought the robot to rest in
    # time (an outage that begins while the robot is stopped by another counts that stop too).
    for rec in (kill_b, kill_n):
        if rec["at_rest_after_last_command_s"] is not None:
            assert rec["at_rest_after_last_command_s"] <= STOP_BOUND_S, rec
    assert s["safe_stops"] >= max(r["safe_stops"] for r in (kill_b, kill_n))
    # The sensor's reboot: the robot was lost, then the base station resynchronised with
    # the new boot epoch, and the mission ran again from the path start: the summary's
    # indexes are the new boot's.
    assert kill_s["robot_lost"] is True
    assert restart_s["commands_resume_after_s"] is not None
    assert base["resyncs"] == 1 and base["sensor_epoch"] == sensor["epoch"]
    assert (out / "sensor_slots.boot0.csv").exists()
    from common.config import load_config, resolve_scenario
    from common.system import build_system

    start = build_system(resolve_scenario(load_config(), "e")).pose0
    assert sensor["truth"]["pose"][0] == list(start)
    # It never drove off.
    assert s["t_done"] is not None and s["J2_true"] < 100.0


@pytest.mark.live
def test_base_resume_refuses_a_corrupt_checkpoint(tmp_path):
    (tmp_path / "base_checkpoint.msgpack").write_bytes(b"\x81\xa4kind\xa3bad")
    p = subprocess.run(
        [sys.executable, "-m", "base_station", "--listen", "127.0.0.1:47520", "--peer",
         "127.0.0.1:47521", "--out", str(tmp_path), "--resume", "--rerun", "off", "--insecure"],
        capture_output=True, text=True, timeout=120,
    )
    assert p.returncode == 2
    assert "--resume" in p.stderr and "base_checkpoint.msgpack" in p.stderr


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


# Real processes, no timing figure: the parallel tier.
@pytest.mark.live
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_a_demo_that_dies_leaves_no_child_behind(tmp_path, sig):
    """The demo killed mid-run, after it restarted the proxy: every process it started, the
    restarted one too, goes with it (SIGTERM: its clean-up; SIGKILL: the children's
    parent-death signal), so no port stays taken for the next run."""
    import os
    import signal
    import time

    out = tmp_path / "run"
    pids: list[int] = []
    port = 47520 if sig == "SIGKILL" else 47530
    p = subprocess.Popen(
        [sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--out", str(out), "--port-base",
         str(port), "--rerun", "off", "--seed", "3", "--fault", "kill:netem@1,restart:netem@2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end:
            if (out / "netem.log").exists() and len(_ready_pids(out / "netem.log")) == 2:
                pids = [*_ready_pids(out / "sensor.log"), *_ready_pids(out / "base.log"),
                        _ready_pids(out / "netem.log")[-1]]
                break
            assert p.poll() is None, "the demo ended before the restart"
            time.sleep(0.2)
        assert len(pids) == 3 and all(_alive(q) for q in pids), pids
        p.send_signal(getattr(signal, sig))
        p.wait(30)
        t_end = time.monotonic() + 15
        while time.monotonic() < t_end and any(_alive(q) for q in pids):
            time.sleep(0.1)
        assert not [q for q in pids if _alive(q)], "children outlived the demo"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        for q in pids:  # a failed run must not leave its children to the next test
            if _alive(q):
                os.kill(q, signal.SIGKILL)
    if sig == "SIGTERM":
        s = json.loads((out / "summary.json").read_text())
        assert "interrupted" in s["failures"]
