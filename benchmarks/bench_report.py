"""The timing report of `make bench`: every selftest section at the long budget.

Writes ``runs/bench/report.json`` and ``report.md`` (``--out`` to change), the source of
the README's timing figures: each figure beside the host measured in the same run, as
medians and p99s (wsn_ugv/app/selftest). ``--sections a,b`` runs a subset.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from wsn_ugv.app.selftest import _names, default_sections, measure


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/bench", help="folder of report.json and report.md")
    p.add_argument("--sections", type=_names, default=None)
    p.add_argument("--short", action="store_true", help="the selftest budget (quick look)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-report-") as d:
        budget = "short" if args.short else "long"
        report = measure(args.sections or default_sections(budget), budget, Path(d),
                         progress=True)
    j, md = report.write(Path(args.out))
    print(report.table())
    print(f"bench_report: wrote {j} and {md}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
