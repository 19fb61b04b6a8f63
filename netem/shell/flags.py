"""The flags of netem's two ports (the UDP proxy and the Zenoh relay): the network model,
derived from :class:`common.link_params.LinkParams`, and the outputs and control, and the
links they build.

Kept apart from :mod:`netem.shell.service` (the asyncio driver): a port's command line, the
demo's argv and the tests use these without the service.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from common.errors import UsageError
from common.link_params import LinkParamError, LinkParams
from netem.link import Link, link_from_params
from wsn_io.args import (
    advance_arg,
    bind_addr_arg,
    cpus_arg,
    positive_float_arg,
    positive_seconds_arg,
    rt_priority_arg,
    seed_arg,
    spin_us_arg,
    threshold_ms_arg,
)

__all__ = [
    "STREAMS", "MODEL_FLAGS", "DEFAULT_SPIN_NS", "DEFAULT_RT_PRIORITY", "UsageError",
    "add_model_arguments", "add_output_arguments", "per_direction_flags", "params_from_args",
    "link_from_args", "fail",
]

#: The release spin (see NetemService) and the SCHED_FIFO priority used where permitted.
DEFAULT_SPIN_NS = 200_000
DEFAULT_RT_PRIORITY = 10
#: The random stream of each direction: SeedSequence([seed, stream, ...]).
STREAMS = {"sc": 0, "ca": 1}
#: Per-direction model flags (``--sc-eta`` ...), also accepted without the prefix.
MODEL_FLAGS = LinkParams.names()


# -- flags --------------------------------------------------------------------------------------


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    """The network-model flags (section 2.1 of the paper), derived from
    :class:`common.link_params.LinkParams`, and ``--seed`` and ``--link``."""
    model = parser.add_argument_group(
        "network model (section 2.1 of the paper)",
        "--eta/--phi/--cap/--loss apply to every link; in two-direction mode the --sc-* and\n"
        "--ca-* flags override them per direction. Defaults: no delay, no cap, no loss.",
    )
    params = LinkParams.params()
    LinkParams.add_arguments(model, [n for n, p in params.items() if p.paper], STREAMS)
    model.add_argument("--seed", type=seed_arg, default=0,
                       help="seed of all random decisions (default 0); links use "
                            "SeedSequence([seed, stream, i]), stream 0 = sc, 1 = ca; i = 0 "
                            "loss, 1 delay, 2 burst loss, 3 duplication, 4 the copy's delay")
    model.add_argument("--link", default="shifted_exp_bernoulli", metavar="KIND",
                       help="the delay and loss laws: a plug-in of entry-point group "
                            "wsn_ugv.links (`wsn-ugv plugins`; docs/plugins.md), as the "
                            "config's [link] kind; default the paper's (2), (3)-(4)")
    model.add_argument("--link-params", default="{}", metavar="JSON",
                       help="the plug-in's parameters as a JSON object, as [link.params]")
    imp = parser.add_argument_group(
        "impairments beyond the paper (docs/design.md, \"Impairments\"); all off by default",
        "As for the model above, the plain flags apply to every link and the --sc-*/--ca-*\n"
        "ones override them per direction in two-direction mode.",
    )
    LinkParams.add_arguments(imp, [n for n, p in params.items() if not p.paper], STREAMS)


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    """Trace, statistics, control endpoint, timer and life-cycle flags, and Rerun's."""
    out = parser.add_argument_group("outputs and control")
    out.add_argument("--trace", metavar="FILE",
                     help="CSV trace, one row per datagram, flushed continuously")
    out.add_argument("--stats", metavar="FILE", help="write shutdown statistics as JSON here")
    out.add_argument("--control", type=bind_addr_arg, metavar="HOST:PORT",
                     help="UDP control endpoint for live reconfiguration (JSON; see netem-ctl)")
    out.add_argument("--control-token-file", metavar="FILE",
                     help="refuse control requests without this token (netem-ctl --token-file;"
                          " default $WSN_UGV_CONTROL_TOKEN_FILE); required for a --control "
                          "address other than loopback")
    out.add_argument("--timer", choices=("timerfd", "asyncio"), default="timerfd",
                     help="release timer: one absolute timerfd (default; falls back to asyncio "
                          "where unavailable) or asyncio loop.call_at (ms-granular, baseline)")
    out.add_argument("--timer-advance", type=advance_arg, default="auto", metavar="auto|US",
                     help="wake this many us before each release and send what is due by "
                          "then; 'auto' (default) learns the median timer wake-up latency so "
                          "the proxy's added error is centred on 0; 0 disables")
    out.add_argument("--rt-priority", type=rt_priority_arg, default=DEFAULT_RT_PRIORITY,
                     metavar="N|off",
                     help=f"run the proxy under SCHED_FIFO priority N (1-99; default "
                          f"{DEFAULT_RT_PRIORITY} where permitted: root or CAP_SYS_NICE, one "
                          "line on stderr when not) with its memory locked (mlockall); 'off' "
                          "keeps the normal policy. Cuts the run-queue waits behind the other "
                          "processes on a small machine; the release spin is bounded per wake-up")
    out.add_argument("--release-spin", type=spin_us_arg, default=DEFAULT_SPIN_NS, metavar="US",
                     help=f"wake this many us before a release and busy-wait the rest, sending "
                          f"in one wake-up whatever comes due within it (default "
                          f"{DEFAULT_SPIN_NS // 1000}; 0: no spin, the timer alone)")
    out.add_argument("--max-rate", type=positive_float_arg, metavar="HZ",
                     help="refuse arrivals beyond HZ datagrams/s (all links), counted as "
                          "'refused'; without it the proxy sets this itself, with one line on "
                          "stderr, when it finds it cannot hold the rate (its loop saturated "
                          "and its releases drifting late)")
    out.add_argument("--cpus", type=cpus_arg, metavar="LIST",
                     help="pin the proxy (and its host probe) to these CPUs, e.g. '1' or '0,1'")
    out.add_argument("--host-probe", action=argparse.BooleanOptionalAction, default=True,
                     help="measure the host's own timer wake-up lateness beside the proxy, "
                          "same policy and CPUs (wsn_io.hostprobe; default on)")
    out.add_argument("--stall-monitor", action=argparse.BooleanOptionalAction, default=True,
                     help="detect process stalls > 5 ms and report them separately "
                          "(default on)")
    out.add_argument("--stall-threshold-ms", type=threshold_ms_arg, default=5.0, metavar="MS",
                     help="lateness of the monitor's 10 ms tick that counts as a stall "
                          "(default 5)")
    out.add_argument("--duration", type=positive_seconds_arg, metavar="S",
                     help="exit cleanly after S seconds (default: run until SIGINT/SIGTERM)")
    from wsn_io.lifecycle import add_stop_when_argument

    add_stop_when_argument(out, "checked every 0.2 s")
    out.add_argument("--quiet", action="store_true",
                     help="only the ready line and errors on stderr, no summary")
    from wsn_io.viz import add_rerun_arguments

    add_rerun_arguments(parser)


def per_direction_flags(args: argparse.Namespace) -> list[str]:
    """The ``--sc-*``/``--ca-*`` model flags that were given (names without dashes)."""
    return [
        f"{d}_{n}" for d in STREAMS for n in MODEL_FLAGS
        if getattr(args, f"{d}_{n}", None) is not None
    ]


def params_from_args(args: argparse.Namespace, prefix: str | None) -> LinkParams:
    """The :class:`~common.link_params.LinkParams` of one direction: the ``--<prefix>-*``
    flags, else the unprefixed ones, else the defaults (UsageError between fields, such as
    a cap not above eta)."""
    try:
        return LinkParams.from_args(args, prefix)
    except LinkParamError as e:
        raise UsageError(f"{prefix} {e}" if prefix else str(e)) from None


def link_from_args(args: argparse.Namespace, direction: str, prefix: str | None) -> Link:
    """The Link of one direction from the flags, on its documented random streams; the
    delay trace, if any, is read now (UsageError if it cannot be)."""
    params = params_from_args(args, prefix)
    model = _link_model(args, direction, params)
    try:
        return link_from_params(params, direction, args.seed, STREAMS.get(direction, 0),
                                model=model, keep_records=False)
    except ValueError as e:
        raise UsageError(f"{prefix} {e}" if prefix else str(e)) from None


def _link_model(args: argparse.Namespace, direction: str,
                link: LinkParams) -> Any:  # noqa: ANN401 - a common.plugins.LinkModel
    """The --link plug-in for one direction, built as the simulator builds it from [link]."""
    from common import plugins
    from common.config import ConfigError, plugin_params

    kind = getattr(args, "link", None) or "shifted_exp_bernoulli"
    try:
        over = json.loads(getattr(args, "link_params", None) or "{}")
        params = plugin_params("link", kind, over)
        network = {"eta": link.eta, "phi": link.phi, "cap": link.cap, "loss": link.loss}
        return plugins.build_link(kind, params, direction, network)
    except json.JSONDecodeError as e:
        raise UsageError(f"--link-params: not a JSON object: {e}") from None
    except (ConfigError, ValueError) as e:
        raise UsageError(f"--link {kind}: {e}") from None


def fail(args: argparse.Namespace, msg: str) -> int:
    """Report a usage error like argparse does (status 2), through the command's parser."""
    parser = getattr(args, "_netem_parser", None)
    if isinstance(parser, argparse.ArgumentParser):
        parser.error(msg)  # exits with status 2, like any other bad flag
    print(f"netem: error: {msg}", file=sys.stderr)
    return 2
