"""`make flake-check`: the wall-clock and live tests K times in a row with a CPU hog beside.

Proof that the suite does not cry wolf (issue 23): every wall-clock and live test (the
ones that start real processes) asserts only what the product guarantees under any load,
so K rounds of ``pytest -m "wallclock or live"``, one test at a time, with
``stress-ng --cpu N`` running beside them, must give no failure.
The compose and browser tests run in the first round only (each is minutes of image
build or browser start, and what they add to the tier is not timing). Prints the
failures per test and writes them to ``runs/flake/flake.json``; exits 1 on any failure.

    make flake-check K=10 HOG=2     # or: python benchmarks/flake_check.py --rounds 10

``--netns NAME`` (root) runs the tier in a network namespace of its own, made with its
loopback up and removed at the end: its fixed test ports are then apart from anything
else on the machine (e.g. another checkout's `make test` at the same time).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Run in the first round only.
ONCE = ("tests/wsn_ugv/app/test_compose.py", "tests/wsn_ugv/app/test_browser.py")


def _results(junit: Path) -> tuple[list[str], list[str], int]:
    """(failed node ids, skipped node ids, tests run) from a JUnit XML file."""
    failed, skipped, n = [], [], 0
    for case in ET.parse(junit).getroot().iter("testcase"):
        n += 1
        name = f"{case.get('classname', '').replace('.', '/')}.py::{case.get('name')}"
        if case.find("failure") is not None or case.find("error") is not None:
            failed.append(name)
        elif case.find("skipped") is not None:
            skipped.append(name)
    return failed, skipped, n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=10, help="rounds of the tier (default 10)")
    p.add_argument("--hog", type=int, default=2,
                   help="stress-ng --cpu workers beside the tier (default 2; 0: none)")
    p.add_argument("--out", default="runs/flake", help="folder of flake.json")
    p.add_argument("--netns", default=None, metavar="NAME",
                   help="run the tier in this network namespace (made if missing; root)")
    p.add_argument("pytest_args", nargs="*", help="more pytest arguments (after --)")
    args = p.parse_args(argv)
    if args.rounds < 1 or args.hog < 0:
        p.error("--rounds must be >= 1 and --hog >= 0")
    if args.hog and shutil.which("stress-ng") is None:
        p.error("stress-ng is not installed: `apt-get install stress-ng` (Debian's package), "
                "or --hog 0 to run without a hog")
    out = ROOT / args.out
    out.mkdir(parents=True, exist_ok=True)
    prefix: list[str] = []
    made_ns = False
    if args.netns:
        if shutil.which("ip") is None or os.geteuid() != 0:
            p.error("--netns needs root and iproute2's `ip`")
        have = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        if args.netns not in have.split():
            subprocess.run(["ip", "netns", "add", args.netns], check=True)
            made_ns = True
        subprocess.run(["ip", "netns", "exec", args.netns, "ip", "link", "set", "lo", "up"],
                       check=True)
        prefix = ["ip", "netns", "exec", args.netns]
    hog = None
    if args.hog:
        hog = subprocess.Popen(["stress-ng", "--cpu", str(args.hog), "--quiet"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    rounds: list[dict] = []
    try:
        for r in range(1, args.rounds + 1):
            junit = out / f"round{r}.xml"
            cmd = [*prefix, sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "-m",
                   "wallclock or live", f"--junitxml={junit}", "-p", "no:cacheprovider",
                   *args.pytest_args]
            if r > 1:
                cmd += [f"--ignore={t}" for t in ONCE]
            t0 = time.monotonic()
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            seconds = time.monotonic() - t0
            if not junit.exists():
                print(proc.stdout[-3000:], proc.stderr[-3000:], sep="\n", file=sys.stderr)
                print(f"flake-check: round {r}: pytest wrote no report (rc {proc.returncode})",
                      file=sys.stderr)
                return 2
            failed, skipped, n = _results(junit)
            (out / f"round{r}.log").write_text(proc.stdout + proc.stderr)
            rounds.append({"round": r, "tests": n, "failed": failed, "skipped": skipped,
                           "seconds": round(seconds, 1), "rc": proc.returncode})
            print(f"flake-check: round {r}/{args.rounds}: {n} tests, {len(failed)} failed, "
                  f"{len(skipped)} skipped, {seconds:.0f} s"
                  + (f" (hog: stress-ng --cpu {args.hog})" if args.hog else ""), flush=True)
            for f in failed:
                print(f"  FAILED {f} (log: {out / f'round{r}.log'})", flush=True)
    finally:
        if hog is not None:
            os.killpg(hog.pid, signal.SIGTERM)
            hog.wait()
        if made_ns:
            subprocess.run(["ip", "netns", "delete", args.netns], check=False)
    per_test = Counter(f for r in rounds for f in r["failed"])
    with (out / "flake.json").open("w") as f:
        json.dump({"rounds": rounds, "hog_cpus": args.hog,
                   "failures_per_test": dict(per_test)}, f, indent=1)
    print(f"flake-check: {len(rounds)} rounds, {sum(per_test.values())} failures")
    for name, k in per_test.most_common():
        print(f"  {k}/{len(rounds)}  {name}")
    return 1 if per_test else 0


if __name__ == "__main__":
    sys.exit(main())
