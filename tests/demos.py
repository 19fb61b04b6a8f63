"""Running `wsn-ugv demo` as a user does, for the wall-clock tests."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

# A seed whose virtual-time J1, J2 and J4 lie in the middle of the 20-seed range.
CENTRAL_SEED = 6


@dataclass(frozen=True)
class DemoRun:
    """One `wsn-ugv demo` run: its exit code, summary.json, output and run folder."""

    rc: int
    summary: dict
    log: str
    run: Path
    args: tuple[str, ...]


def run_demo(out: Path, *extra: str, port_base: int, timeout: float = 150) -> DemoRun:
    """`wsn-ugv demo` as a user runs it; the --json copy must equal summary.json."""
    run = out / "run"
    copy = out / "copy.json"
    p = subprocess.run(
        [sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--out", str(run), "--json",
         str(copy), "--port-base", str(port_base), *extra],
        capture_output=True, text=True, timeout=timeout,
    )
    log = p.stdout + p.stderr
    summary_file = run / "summary.json"
    assert summary_file.exists(), log
    summary = json.loads(summary_file.read_text())
    assert json.loads(copy.read_text()) == summary
    return DemoRun(p.returncode, summary, log, run, tuple(extra))
