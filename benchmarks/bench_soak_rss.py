"""Memory over a long wall-clock run: the resident size of every process, once a minute.

Runs `wsn-ugv demo --laps L` (scenario e, enough laps to outlast --minutes M; ~22 s a
lap) and reads VmRSS from /proc/PID/status of the demo and each of its processes (netem
proxy, base station, sensor node) once they are all up and then once a minute; after
M minutes it stops the demo (SIGINT: the processes stop and write their summaries).
The goal of issue 9 is a growth of at most 5 MB per process from minute 2 to minute
30. Prints a table and writes JSON (default benchmarks/results/soak_rss.json).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from wsn_io.files import write_json_atomic

LAP_S = 21.0  # a lap of the default square at v_ref (J3 of one lap is ~22 s)
ROLES = {"netem": "netem", "base_station": "base", "sensor_node": "sensor"}


def rss_kb(pid: int) -> int | None:
    """VmRSS of a process in kB (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def children(pid: int) -> dict[str, int]:
    """The demo's processes by role, found by their command line among its children."""
    out: dict[str, int] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid != pid:
                continue
            with open(f"/proc/{d}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        for i, a in enumerate(argv[:-1]):
            if a == b"-m" and argv[i + 1].decode() in ROLES:
                out[ROLES[argv[i + 1].decode()]] = int(d)
    return out


def main() -> int:
    """Run the demo for --minutes, sample every process's RSS each minute, report growth."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="how long to run (default 30)")
    ap.add_argument("--every", type=float, default=60.0, help="seconds between samples")
    ap.add_argument("--port-base", type=int, default=47700)
    ap.add_argument("--seed", type=int, default=6)
    ap.add_argument("--rerun", default="off", help="the demo's --rerun (default off)")
    ap.add_argument("--out", default=None, help="run folder (default: a temporary one)")
    ap.add_argument("--json", default="benchmarks/results/soak_rss.json")
    a = ap.parse_args()
    laps = math.ceil(a.minutes * 60 / LAP_S) + 2
    tmp = None
    if a.out is None:
        tmp = tempfile.TemporaryDirectory()
        out = Path(tmp.name) / "run"
    else:
        out = Path(a.out)
    argv = [sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--scenario", "e", "--seed",
            str(a.seed), "--laps", str(laps), "--out", str(out), "--port-base", str(a.port_base),
            "--rerun", a.rerun]
    demo = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t_launch = time.monotonic()
    pids: dict[str, int] = {}
    # Minute 0 is when all three processes are up (start-up takes long on a loaded host).
    while len(pids) < 3 and time.monotonic() - t_launch < 300 and demo.poll() is None:
        pids = children(demo.pid)
        time.sleep(0.5)
    t0 = time.monotonic()
    pids["demo"] = demo.pid
    print(f"demo --laps {laps}: pids {pids}; sampling every {a.every:.0f} s for {a.minutes} min",
          flush=True)
    samples = []
    n = int(a.minutes * 60 // a.every)
    for i in range(n + 1):
        target = t0 + i * a.every
        while time.monotonic() < target and demo.poll() is None:
            time.sleep(min(1.0, target - time.monotonic()))
        if demo.poll() is not None:
            break
        row: dict[str, float | int | None] = {"t_min": round((time.monotonic() - t0) / 60, 2)}
        row.update({role: rss_kb(pid) for role, pid in pids.items()})
        samples.append(row)
        print("  " + "  ".join(f"{k} {v}" for k, v in row.items()), flush=True)
    if demo.poll() is None:
        demo.send_signal(signal.SIGINT)
    try:
        log, _ = demo.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        demo.kill()
        log, _ = demo.communicate()
    growth = {}
    # From minute 2 (start-up and the first laps' caches done) to the last sample.
    first = next((s for s in samples if s["t_min"] >= 2 - 0.05), samples[0] if samples else None)
    last = samples[-1] if samples else None
    for role in pids:
        if first and last and first.get(role) and last.get(role):
            growth[role] = last[role] - first[role]
    result = {
        "minutes": a.minutes,
        "laps": laps,
        "every_s": a.every,
        "rerun": a.rerun,
        "pids": pids,
        "samples_kb": samples,
        "growth_kb": growth,
        "growth_from_min": first["t_min"] if first else None,
        "growth_to_min": last["t_min"] if last else None,
        "goal_kb": 5 * 1024,
        "demo_exit_code": demo.returncode,
        "demo_tail": log.splitlines()[-12:],
    }
    write_json_atomic(a.json, result)
    span = f"{result['growth_from_min']} to {result['growth_to_min']} min"
    print("RSS growth " + span + ": " + ", ".join(f"{k} {v} kB" for k, v in growth.items()))
    print(f"wrote {a.json}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
