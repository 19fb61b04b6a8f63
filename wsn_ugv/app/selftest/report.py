"""The timing report: measured figures beside the host measured in the same run.

How well the emulator keeps time on a given host is a measurement, never a pass/fail
(docs/testing.md): each :class:`Figure` is a product figure (its median, p99 and count)
beside the same-run host figure it is to be read against (the timer wake-up lateness of
:class:`wsn_io.hostprobe.HostProbe` beside the measured process, or a baseline run of the
same section), and a :class:`Section` groups the figures of one measurement with the
host summary of its run. ``wsn-ugv selftest`` prints the short report; ``make bench``
writes the long one to ``runs/bench/report.json`` and ``report.md``.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Figure", "Section", "Report", "percentiles", "host_figures", "REPORT_VERSION"]

#: The layout version of report.json; a reader checks it.
REPORT_VERSION = 1


def percentiles(values: Iterable[float]) -> dict[str, float | int | None]:
    """``{"n", "p50", "p99", "max"}`` of ``values`` (None for an empty sample)."""
    import numpy as np

    a = np.asarray(list(values), dtype=float)
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def host_figures(host: dict[str, Any] | None) -> tuple[float | None, float | None]:
    """The host timer's (p50, p99) in us from a ``host`` summary (None when not measured)."""
    tw = (host or {}).get("timer_wake_us") or {}
    return tw.get("p50"), tw.get("p99")


@dataclass
class Figure:
    """One measured figure of the product beside its same-run baseline.

    Parameters
    ----------
    name : str
        What is measured, in the product's terms (``added_error``, ``actuation_lateness``).
    unit : str
        The unit of ``p50``, ``p99`` and ``max`` (``us``, ``ms``, ``1``).
    n : int
        How many samples the figure summarizes.
    p50, p99, max : float or None
        The sample's median, 99th percentile and maximum.
    baseline : str
        What the figure is read against (``host timer wake-up``, ``virtual run``).
    base_p50, base_p99 : float or None
        The baseline's median and p99 in the same unit, measured in the same run.
    context : dict
        The conditions (``rate_per_s``, ``transport``, ``seed``, ...).
    note : str
        One line a reader needs to read the figure (what it includes, what it leaves out).
    """

    name: str
    unit: str
    n: int
    p50: float | None
    p99: float | None
    max: float | None = None
    baseline: str = "host timer wake-up"
    base_p50: float | None = None
    base_p99: float | None = None
    context: dict[str, Any] = field(default_factory=dict)
    note: str = ""

    @property
    def p99_over_base(self) -> float | None:
        """``p99 / base_p99``: how much of the tail is the product's beyond the host's."""
        if self.p99 is None or not self.base_p99:
            return None
        return self.p99 / self.base_p99

    @classmethod
    def of(cls, name: str, unit: str, values: Iterable[float], **kw: Any) -> Figure:
        """The figure of a sample of ``values`` (see :func:`percentiles`)."""
        p = percentiles(values)
        return cls(name, unit, int(p["n"] or 0), p["p50"], p["p99"], p["max"], **kw)

    def to_json(self) -> dict[str, Any]:
        """The figure as report.json holds it (with ``p99_over_base``)."""
        d = asdict(self)
        d["p99_over_base"] = self.p99_over_base
        return d


@dataclass
class Section:
    """The figures of one measurement, with the host summary of its run.

    ``error`` is set (and ``figures`` may be empty) when the measurement could not run on
    this host, e.g. no Zenoh: the report says so instead of failing.
    """

    name: str
    title: str
    figures: list[Figure] = field(default_factory=list)
    host: dict[str, Any] | None = None
    seconds: float = 0.0
    facts: dict[str, Any] = field(default_factory=dict)
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The section as report.json holds it."""
        host = dict(self.host or {})
        # The stall windows are for the tests and the traces, not for a reader.
        if isinstance(host.get("stalls"), dict):
            host["stalls"] = {k: v for k, v in host["stalls"].items() if k != "windows_ns"}
        return {"name": self.name, "title": self.title, "seconds": self.seconds,
                "error": self.error, "facts": self.facts, "host": host,
                "figures": [f.to_json() for f in self.figures]}


def machine() -> dict[str, Any]:
    """What the host is: CPU model and count, kernel, Python, load at the start."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {"cpu": model or platform.processor(), "cpus": os.cpu_count(),
            "kernel": platform.release(), "python": platform.python_version(),
            "loadavg": load}


def _fmt(v: float | None, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.{digits}g}"


@dataclass
class Report:
    """A timing report: the sections measured on one host, in one run."""

    budget: str
    sections: list[Section] = field(default_factory=list)
    started: float = field(default_factory=time.time)
    machine: dict[str, Any] = field(default_factory=machine)

    def to_json(self) -> dict[str, Any]:
        """report.json (layout :data:`REPORT_VERSION`)."""
        from wsn_ugv.app.environment import environment

        return {"version": REPORT_VERSION, "budget": self.budget,
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.started)),
                "machine": self.machine, "environment": environment(),
                "sections": [s.to_json() for s in self.sections]}

    def rows(self) -> list[list[str]]:
        """One row per figure: section, figure, context, n, p50, p99, baseline p50/p99,
        and p99 over the baseline's p99."""
        out = []
        for s in self.sections:
            if s.error:
                out.append([s.name, "not measured", s.error, "", "", "", "", "", ""])
                continue
            for f in s.figures:
                ctx = " ".join(f"{k}={v}" for k, v in f.context.items())
                out.append([s.name, f"{f.name} ({f.unit})", ctx, str(f.n), _fmt(f.p50),
                            _fmt(f.p99), _fmt(f.base_p50), _fmt(f.base_p99),
                            _fmt(f.p99_over_base, 2)])
        return out

    HEADER: Sequence[str] = ("section", "figure", "conditions", "n", "p50", "p99",
                             "baseline p50", "baseline p99", "p99 / baseline p99")

    def table(self) -> str:
        """The report as one plain-text table (what ``wsn-ugv selftest`` prints)."""
        rows = [list(self.HEADER), *self.rows()]
        widths = [max(len(r[i]) for r in rows) for i in range(len(self.HEADER))]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                 for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        return "\n".join(lines)

    def markdown(self) -> str:
        """report.md: the host, then per section its baseline and its figures."""
        m = self.machine
        out = [f"# Timing report ({self.budget})", "",
               f"Host: {m.get('cpu')}, {m.get('cpus')} CPUs, kernel {m.get('kernel')}, "
               f"Python {m.get('python')}, load average at start {m.get('loadavg')}.",
               "", "Every figure is read against the baseline measured in the same run "
               "(the host's timer wake-up beside the measured process, unless a row says "
               "otherwise). Nothing here is a pass/fail.", ""]
        for s in self.sections:
            out += [f"## {s.title}", ""]
            if s.error:
                out += [f"Not measured: {s.error}", ""]
                continue
            hp50, hp99 = host_figures(s.host)
            if s.host is not None:
                steal = (s.host or {}).get("steal_percent")
                stalls = ((s.host or {}).get("stalls") or {}).get("count")
                out += [f"Host in this run: timer wake-up p50 {_fmt(hp50)} us, p99 "
                        f"{_fmt(hp99)} us, steal {_fmt(steal)} %, stalls over the "
                        f"threshold {stalls}. Took {s.seconds:.1f} s.", ""]
            for k, v in s.facts.items():
                out.append(f"- {k}: {v}")
            if s.facts:
                out.append("")
            out += ["| figure | conditions | n | p50 | p99 | max | baseline | baseline p50 "
                    "| baseline p99 | p99 / baseline p99 |",
                    "|---|---|---|---|---|---|---|---|---|---|"]
            for f in s.figures:
                ctx = ", ".join(f"{k} {v}" for k, v in f.context.items())
                out.append(f"| {f.name} ({f.unit}) | {ctx} | {f.n} | {_fmt(f.p50)} | "
                           f"{_fmt(f.p99)} | {_fmt(f.max)} | {f.baseline} | "
                           f"{_fmt(f.base_p50)} | {_fmt(f.base_p99)} | "
                           f"{_fmt(f.p99_over_base, 2)} |")
            # A figure measured at several rates or on several legs has its note once.
            notes = list(dict.fromkeys(f"- {f.name}: {f.note}" for f in s.figures if f.note))
            out += ["", *notes, ""] if notes else [""]
        return "\n".join(out)

    def write(self, out_dir: Path) -> tuple[Path, Path]:
        """Write ``report.json`` and ``report.md`` into ``out_dir``; return their paths."""
        from wsn_io.files import write_json_atomic

        out_dir.mkdir(parents=True, exist_ok=True)
        j, md = out_dir / "report.json", out_dir / "report.md"
        write_json_atomic(j, self.to_json())
        md.write_text(self.markdown() + "\n")
        return j, md


def load(path: Path) -> dict[str, Any]:
    """A report.json, checked for its layout version."""
    d = json.loads(path.read_text())
    if d.get("version") != REPORT_VERSION:
        raise ValueError(f"{path}: report layout {d.get('version')!r}, this reader knows "
                         f"{REPORT_VERSION}; re-run `make bench` or `wsn-ugv selftest`")
    return d
