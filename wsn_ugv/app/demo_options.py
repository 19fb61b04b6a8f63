"""The options of `wsn-ugv demo` as one value: :class:`DemoOptions`, built from the flags
(:func:`add_arguments`, :meth:`DemoOptions.from_args`) or directly by a caller (``wsn-ugv
soak --wall`` runs the demo with no argument parsing).
"""


from __future__ import annotations

import argparse
from dataclasses import dataclass, fields

from wsn_io.args import add_config_argument
from wsn_io.viz import (
    DEFAULT_BIND,
    add_rerun_arguments,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of `wsn-ugv demo`."""
    p.add_argument(
        "--scenario", default="e", help="d or e (or any scenario with a network; default e)"
    )
    p.add_argument("--out", default=None, help="run folder (default runs/demo-<time>-<scenario>)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the summary here")
    p.add_argument(
        "--port-base",
        type=int,
        default=47100,
        metavar="N",
        help="ports N..N+4 on 127.0.0.1 (default 47100)",
    )
    add_config_argument(p)
    p.add_argument("--seed", type=int, default=None, help="seed (default: run.seed)")
    p.add_argument(
        "--pin-cpus",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="with 2+ CPUs, pin the netem proxy to the last one and the sensor node and base "
        "station to the others, so the actuator's spin and the proxy's releases never wait "
        "for each other (default on)",
    )
    p.add_argument(
        "--malformed",
        type=float,
        default=0.0,
        metavar="RATE",
        help="malformed datagrams per second sent to every port during the run",
    )
    p.add_argument(
        "--attack",
        type=float,
        default=0.0,
        metavar="RATE",
        help="forged, untagged, tampered and replayed datagrams per second to the sensor node "
        "and to the base station (captured on lo: needs root); summary.json 'attack'",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="give up after this many seconds (default laps x run.t_max + 20)",
    )
    p.add_argument(
        "--laps",
        type=int,
        default=None,
        metavar="L",
        help="drive the closed path L times (run.laps; default from the configuration)",
    )
    p.add_argument(
        "--transport",
        choices=["udp", "zenoh"],
        default="udp",
        help="udp (default) or zenoh: peers on tcp/127.0.0.1:N+5..N+7, the keys "
        "wsn/ugv/ugv1/raw/* relayed by the netem proxy to wsn/ugv/ugv1/*",
    )
    p.add_argument(
        "--fault",
        default=None,
        metavar="SPEC",
        help="faults to inject: comma-separated kill:PROC@T and restart:PROC@T, PROC one of "
        "sensor, base, netem, T seconds from the start (kill = SIGKILL; restart = start "
        "again, the base with --resume), e.g. kill:base@8,restart:base@9",
    )
    add_rerun_arguments(p, save_folder=True)


@dataclass(frozen=True)
class DemoOptions:
    """What one demo run is asked to do: the flags of `wsn-ugv demo` as typed fields, with
    the same defaults (:func:`add_arguments`). A caller builds one directly, e.g.
    ``DemoOptions(scenario="d", seed=2, out="runs/x", rerun=["off"])``, and hands it to
    :func:`wsn_ugv.app.demo.run_demo`.

    Attributes
    ----------
    scenario : str
        The scenario (one with a network).
    out : str or None
        The run folder (None: ``runs/demo-<time>-<scenario>``).
    json : str or None
        Where to write a copy of ``summary.json``.
    port_base : int
        Ports N..N+4 (N+7 with Zenoh) on 127.0.0.1.
    config : str or None
        A TOML file merged over the defaults.
    seed : int or None
        The seed (None: ``run.seed``).
    pin_cpus : bool
        Pin the proxy and the two endpoints to separate CPUs (2+ CPUs).
    malformed : float
        Malformed datagrams per second to every port.
    attack : float
        Forged, tampered and replayed datagrams per second (needs root).
    timeout : float or None
        Give up after this many seconds (None: laps x run.t_max + 20).
    laps : int or None
        ``run.laps`` (None: the configuration's).
    transport : str
        ``"udp"`` or ``"zenoh"``.
    fault : str or None
        The faults to inject (:mod:`wsn_ugv.app.faults` syntax).
    rerun : list of str or None
        The live view (``--rerun`` values; None: save into the run folder).
    rerun_recording_id : str or None
        The Rerun recording id (None: a new one).
    rerun_bind : str
        Where a spawned or served viewer listens.
    """

    scenario: str = "e"
    out: str | None = None
    json: str | None = None
    port_base: int = 47100
    config: str | None = None
    seed: int | None = None
    pin_cpus: bool = True
    malformed: float = 0.0
    attack: float = 0.0
    timeout: float | None = None
    laps: int | None = None
    transport: str = "udp"
    fault: str | None = None
    rerun: list[str] | None = None
    rerun_recording_id: str | None = None
    rerun_bind: str = DEFAULT_BIND

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> DemoOptions:
        """The options of parsed flags (:func:`add_arguments`); a field the namespace lacks
        keeps its default."""
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls) if hasattr(args, f.name)})
