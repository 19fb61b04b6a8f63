"""The baseline section: the host's timer wake-up lateness, with nothing of ours running.

Read first: the other sections' figures are each beside a host probe of their own run,
and this one says what the host gives a timer when only the probe runs.
"""

from __future__ import annotations

import time

from wsn_io.hostprobe import HostProbe
from wsn_ugv.app.selftest import Context
from wsn_ugv.app.selftest.report import Figure, Section, host_figures

#: Nominal seconds of probing (times the budget's scale).
SECONDS = 3.0


def measure(ctx: Context) -> Section:
    """Probe the host's timer for ``SECONDS * ctx.scale`` s at the normal policy."""
    probe = HostProbe()
    probe.start()
    time.sleep(SECONDS * ctx.scale)
    host = probe.stop()
    if "error" in host:
        return Section("host", "The host alone: timer wake-up lateness", error=host["error"])
    tw = host["timer_wake_us"]
    p50, p99 = host_figures(host)
    fig = Figure("timer_wake_lateness", "us", tw["n"], p50, p99, tw["max"],
                 baseline="-", context={"period_us": host["probe"]["period_us"]},
                 note="a 2 ms absolute timerfd on each CPU, one child per CPU")
    facts = {"steal %": host["steal_percent"], "stalls over 5 ms": host["stalls"]["count"],
             "p99.9 us": tw["p99_9"]}
    return Section("host", "The host alone: timer wake-up lateness", [fig], host=host,
                   facts=facts)
