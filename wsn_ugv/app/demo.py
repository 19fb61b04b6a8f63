"""`wsn-ugv demo`: the three processes on loopback, the path once (or ``--laps L`` times)
in real time.

It starts the netem proxy (two directions), the base station and the sensor node as
separate processes, waits until the base station has reached the path end and stopped,
stops the others with SIGTERM, and writes a run folder: the processes' traces and logs,
their summaries, and ``summary.json`` (``completed``, ``J1``-``J4``, ``J1_true``,
``J2_true``, ``packets``, ``rejected``, ``lateness_ms``, ``rtt_ms``, ``addresses``, ...),
computed by the same :func:`wsn_ugv.app.summary.summarize_run` as in virtual time.

Ports, from ``--port-base N``: sensor node N, proxy sensor side N+1, proxy base side N+2,
base station N+3, proxy control N+4. ``--malformed RATE`` sends malformed datagrams to every
one of them; ``--laps L`` sets ``run.laps``; ``--fault SPEC`` (:mod:`wsn_ugv.app.faults`)
kills and restarts processes and ``summary.json`` then has ``faults`` (docs/design.md,
"Failure semantics"). The options are one :class:`~wsn_ugv.app.demo_options.DemoOptions`
(:func:`~wsn_ugv.app.demo_run.run_demo`, which runs them); the children are supervised by
:mod:`wsn_ugv.app.demo_supervisor`, the summary is :mod:`wsn_ugv.app.demo_summary`'s. This
module is the command: its flags and its run.
"""


from __future__ import annotations

import argparse

from wsn_ugv.app.demo_options import DemoOptions, add_arguments
from wsn_ugv.app.demo_run import run_demo
from wsn_ugv.app.demo_summary import add_summarize_arguments, demo_energy, run_summarize

__all__ = [
    "DemoOptions",
    "add_arguments",
    "add_summarize_arguments",
    "demo_energy",
    "run",
    "run_demo",
    "run_summarize",
]


def run(args: argparse.Namespace) -> int:
    """`wsn-ugv demo` with parsed flags (:func:`add_arguments`): :func:`run_demo`."""
    return run_demo(DemoOptions.from_args(args))
