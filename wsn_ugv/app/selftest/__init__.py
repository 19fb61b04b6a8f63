"""``wsn-ugv selftest``: can this host emulate the paper's delays, to within what error?

The timing quality of the emulator (the proxy's and the relay's added error, the
actuation lateness, the fidelity of the delays a datagram really gets, the agreement of a
wall-clock run with virtual time) is measured here, beside the host measured in the same
run, and reported: never asserted by the test suite, which only guards against gross
failure (docs/testing.md). Each measurement is a *section* (:data:`SECTIONS`): a function
``measure(ctx: Context) -> Section`` in a module of this package. ``wsn-ugv selftest``
runs the short budget (under a minute) and prints one table; ``make bench``
(benchmarks/bench_report.py) runs the long budget and writes ``runs/bench/report.json``
and ``report.md``, the source of the README's timing figures.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from wsn_ugv.app.selftest.report import Report, Section

__all__ = ["Context", "SECTIONS", "BUDGETS", "default_sections", "measure", "add_arguments",
           "run"]

Budget = Literal["short", "long"]

#: Seconds of measurement per unit of ``Context.scale``, per budget: the short one keeps
#: ``wsn-ugv selftest`` under a minute, the long one gives the report's tails their samples.
BUDGETS: dict[str, float] = {"short": 1.0, "long": 6.0}

#: Every section, in the order of the report: name -> (module, title, in the short
#: budget). A module of this package defines ``measure(ctx) -> Section``. The first,
#: ``host``, is the baseline; a section too long for selftest's minute runs in the long
#: budget only (``wsn-ugv selftest --long``, ``make bench``).
SECTIONS: dict[str, tuple[str, str, bool]] = {
    "host": ("wsn_ugv.app.selftest.host", "The host alone: timer wake-up lateness", True),
    "proxy": ("wsn_ugv.app.selftest.proxy",
              "The netem proxy: added error and delay fidelity per rate", True),
    "relay": ("wsn_ugv.app.selftest.relay", "The Zenoh relay: added error", True),
    "actuation": ("wsn_ugv.app.selftest.actuation",
                  "The sensor node: actuation lateness and the spin's reads", True),
    "agreement": ("wsn_ugv.app.selftest.agreement",
                  "A demo against virtual time: the indexes in the timing ensemble", False),
}


def default_sections(budget: Budget) -> list[str]:
    """The sections a budget runs when none are named."""
    return [n for n, (_, _, short) in SECTIONS.items() if short or budget == "long"]


@dataclass(frozen=True)
class Context:
    """What a section is given: the budget, a scratch folder of its own and the scale.

    ``scale`` multiplies a section's nominal durations (1.0 for the short budget).
    """

    budget: Budget
    workdir: Path

    @property
    def scale(self) -> float:
        """Seconds of measurement per nominal second of the section."""
        return BUDGETS[self.budget]


def measure(names: list[str], budget: Budget, workdir: Path,
            progress: bool = False) -> Report:
    """Run the sections ``names`` (in :data:`SECTIONS` order) and return their report.

    A section that raises is reported with its error, and the others still run.
    """
    report = Report(budget)
    for name in [n for n in SECTIONS if n in names]:
        module, title, _ = SECTIONS[name]
        sub = workdir / name
        sub.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        if progress:
            print(f"selftest: {name} ...", file=sys.stderr, flush=True)
        try:
            section = importlib.import_module(module).measure(Context(budget, sub))
        except Exception as e:  # the report says what could not be measured
            section = Section(name, title, error=f"{type(e).__name__}: {e}")
        section.seconds = time.monotonic() - t0
        report.sections.append(section)
    return report


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in SECTIONS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown section(s) {', '.join(unknown) or '(none given)'}; "
            f"choose from {', '.join(SECTIONS)}")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``wsn-ugv selftest``."""
    p.description = ("Measure how well this host emulates the network and keeps the "
                     "actuation deadlines, beside the host's own timer measured in the "
                     "same run; prints one table (short budget: under a minute).")
    p.add_argument("--sections", type=_names, default=None,
                   help=f"comma-separated subset of {', '.join(SECTIONS)} (default: all "
                   "of the budget's)")
    p.add_argument("--long", action="store_true",
                   help="the long budget of `make bench` (several minutes)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="also write report.json and report.md into DIR")
    p.add_argument("--json", default=None, metavar="OUT", help="write report.json to OUT")


def run(args: argparse.Namespace) -> int:
    """``wsn-ugv selftest``: measure, print the table, write the files asked for."""
    budget: Budget = "long" if args.long else "short"
    with tempfile.TemporaryDirectory(prefix="wsn-ugv-selftest-") as d:
        report = measure(args.sections or default_sections(budget), budget, Path(d),
                         progress=True)
    print(report.table())
    if args.out:
        j, md = report.write(Path(args.out))
        print(f"selftest: wrote {j} and {md}", file=sys.stderr)
    if args.json:
        from wsn_io.files import write_json_atomic

        write_json_atomic(args.json, report.to_json())
    # A section that could not run is reported, not failed: the measurement is the answer.
    return 0
