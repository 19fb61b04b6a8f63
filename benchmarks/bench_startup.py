"""Start-up time of the `wsn-ugv` commands, against `python -c "import numpy"` in the same run.

Each case is a fresh interpreter, run ``--runs`` times; the cases take turns (one run of
each, then the next round), so that a load on the shared machine falls on all of them
alike. Printed and written as JSON (default benchmarks/results/startup.json): the median
and p99 wall time of every case, its ratio to ``import numpy``, the <= 0.3 s target for
``wsn-ugv --help`` (issue 7), and whether the `wsn-ugv sensor` start-up path loads
python-control or scipy.signal (it must not).

Usage: .venv/bin/python benchmarks/bench_startup.py [--runs 20] [--ready-runs 5]
       [--json benchmarks/results/startup.json]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from common.stats import percentile_summary
from wsn_io.files import write_json_atomic

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
HELP_LIMIT_S = 0.3


def _wsn_ugv() -> list[str]:
    """The installed console script beside this interpreter (what a user runs)."""
    exe = Path(PY).with_name("wsn-ugv")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("wsn-ugv")
    return [found] if found else [PY, "-m", "wsn_ugv"]


def _free_port() -> int:
    """A loopback UDP port that was free a moment ago (the peer nobody listens on)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_once(argv: list[str]) -> float:
    """Wall time of one command to its exit, in s (it must succeed)."""
    t = time.perf_counter()
    subprocess.run(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=True)
    return time.perf_counter() - t


def ready_once(argv: list[str], word: str) -> float:
    """Wall time from spawn to the process's ``<word>: ready`` line on stderr, in s."""
    t = time.perf_counter()
    p = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    try:
        assert p.stderr is not None
        for line in p.stderr:
            if line.startswith(f"{word}: ready"):
                return time.perf_counter() - t
        raise RuntimeError(f"{argv[:2]} exited with {p.wait()} before it was ready")
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


SENSOR_IMPORTS = """
import sys
from wsn_ugv.app.cli import build_parser
from sensor_node.shell import SensorProcess
SensorProcess(build_parser().parse_args(['sensor', '--insecure']))
print(','.join(m for m in ('control', 'scipy.signal', 'matplotlib') if m in sys.modules))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="runs of each quick case (default 20)")
    ap.add_argument("--ready-runs", type=int, default=5,
                    help="runs of each process start-up to ready (default 5; 0 skips them)")
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "startup.json"))
    a = ap.parse_args()
    cli = _wsn_ugv()
    quick = {
        "python -c pass": [PY, "-c", "pass"],
        'python -c "import numpy"': [PY, "-c", "import numpy"],
        "wsn-ugv --help": cli + ["--help"],
        "wsn-ugv simulate --help": cli + ["simulate", "--help"],
        "wsn-ugv sensor --help": cli + ["sensor", "--help"],
        "import sensor_node.shell": [PY, "-c", "import sensor_node.shell"],
        "import base_station.shell": [PY, "-c", "import base_station.shell"],
    }
    procs = {
        "wsn-ugv sensor to ready": "sensor",
        "wsn-ugv base to ready": "base",
    }
    times: dict[str, list[float]] = {k: [] for k in list(quick) + list(procs)}
    for argv in quick.values():  # warm the file cache and the .pyc files
        run_once(argv)
    for i in range(max(a.runs, a.ready_runs)):
        for name, argv in quick.items():
            if i < a.runs:
                times[name].append(run_once(argv))
        if i < a.ready_runs:
            for name, word in procs.items():
                argv = cli + [word, "--listen", "127.0.0.1:0",
                              "--peer", f"127.0.0.1:{_free_port()}", "--duration", "60",
                              "--insecure"]  # start-up, not the key file, is measured
                times[name].append(ready_once(argv, word))
    numpy_s = percentile_summary(times['python -c "import numpy"'])["p50"]
    cases = {}
    for name, ts in times.items():
        if not ts:
            continue
        s = percentile_summary(ts)
        cases[name] = {"median_s": s["p50"], "p99_s": s["p99"], "min_s": s["min"],
                       "runs": s["n"], "vs_import_numpy": s["p50"] / numpy_s}
    bad = subprocess.run([PY, "-c", SENSOR_IMPORTS], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.strip()
    help_s = cases["wsn-ugv --help"]["median_s"]
    out = {
        "cases": cases,
        "help_limit_s": HELP_LIMIT_S,
        "help_within_limit": help_s <= HELP_LIMIT_S,
        "sensor_loads": bad.split(",") if bad else [],
        "loadavg_1min": os.getloadavg()[0],
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
    w = max(len(k) for k in cases)
    print(f"{'case':{w}s}  median_s  p99_s   x numpy  runs")
    for name, c in cases.items():
        print(f"{name:{w}s}  {c['median_s']:8.3f}  {c['p99_s']:6.3f}  {c['vs_import_numpy']:6.2f}"
              f"  {c['runs']:4d}")
    print(f"wsn-ugv --help median {help_s:.3f} s: "
          f"{'within' if out['help_within_limit'] else 'OVER'} the {HELP_LIMIT_S} s target"
          f" (load average {out['loadavg_1min']:.2f} on {out['cpus']} cpus)")
    print("wsn-ugv sensor start-up loads: " + (bad or "neither python-control nor scipy.signal"))
    write_json_atomic(a.json, out)
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
