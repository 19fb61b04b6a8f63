"""``netem-ctl``: reconfigure a running netem proxy live, or fetch its statistics.

Sends one JSON request per action to the proxy's ``--control`` UDP endpoint and prints each
JSON reply on stdout.  Exit status: 0 if every reply was ``ok``, 1 otherwise (or on timeout,
or when the proxy refuses the token), 2 for bad flags (or an unusable token file).

With ``--token-file FILE`` (or ``WSN_UGV_CONTROL_TOKEN_FILE``) every request carries the
token as its ``"token"`` field; a proxy started with ``--control-token-file`` refuses (and
counts, ``control_refused``) requests without the right one.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
from typing import Any

from common.limits import MAX_UDP_PAYLOAD
from wsn_io.args import (
    cap_arg,
    delay_trace_arg,
    dest_addr_arg,
    gemodel_arg,
    positive_seconds_arg,
    prob_arg,
    seconds_arg,
    unit_prob_arg,
)
from wsn_io.keyfiles import token_from_args

__all__ = ["add_arguments", "run", "request"]


def request(
    control: tuple[str, int],
    req: dict[str, Any],
    timeout_s: float = 2.0,
    token: bytes | None = None,
) -> Any:
    """Send one request to a proxy's control endpoint and return the decoded reply.

    ``token``: the proxy's control token (added as the request's ``"token"`` field).
    Raises TimeoutError if no reply arrives within ``timeout_s``.
    """
    if token is not None:
        req = {**req, "token": token.decode("ascii")}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((control[0], 0))
        s.settimeout(timeout_s)
        s.sendto(json.dumps(req).encode() + b"\n", control)
        while True:
            try:
                data, addr = s.recvfrom(MAX_UDP_PAYLOAD)
            except TimeoutError:
                raise TimeoutError(
                    f"no reply from netem control endpoint {control[0]}:{control[1]} "
                    f"within {timeout_s:g} s"
                ) from None
            # Ignore anything that is not from the endpoint we asked.
            if addr == control:
                return json.loads(data.decode().splitlines()[0])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the netem-ctl flags to ``parser`` (``python -m netem.shell.ctl``, ``wsn-ugv
    netem-ctl``)."""
    parser.description = (
        "Change a running netem proxy's delay (eq. (2)), loss (eqs. (3)-(4)), burst loss, "
        "duplication or delay trace without a restart, or print its statistics. Changes "
        "apply to datagrams that arrive afterwards."
    )
    parser.add_argument("--control", type=dest_addr_arg, required=True, metavar="HOST:PORT",
                        help="the proxy's --control address")
    parser.add_argument("--direction", default="both", metavar="sc|ca|both",
                        help="link to change (default both = every link of the proxy)")
    parser.add_argument("--eta", type=seconds_arg, metavar="S", help="new eta, seconds")
    parser.add_argument("--phi", type=seconds_arg, metavar="S", help="new phi, seconds")
    parser.add_argument("--cap", type=cap_arg, metavar="S",
                        help="new cap, seconds, or 'none' to remove it")
    parser.add_argument("--loss", type=prob_arg, metavar="P", help="new loss probability")
    parser.add_argument("--gemodel", type=gemodel_arg, metavar="P[,R[,1-H[,1-K]]]",
                        help="new Gilbert-Elliott burst loss (tc netem's 'loss gemodel', as "
                             "probabilities), or 'none' to turn it off")
    parser.add_argument("--duplicate", type=unit_prob_arg, metavar="P",
                        help="new duplication probability (0 turns it off)")
    parser.add_argument("--delay-trace", type=delay_trace_arg, metavar="FILE",
                        help="replace eq. (2) by this delay trace (read by the proxy, which "
                             "must see the same file system), or 'none' to go back to eq. (2)")
    parser.add_argument("--delay-trace-mode", choices=("replay", "sample"),
                        help="replay the trace in order (wrapping) or sample it")
    parser.add_argument("--stats", action="store_true",
                        help="print the proxy's statistics (after any change)")
    parser.add_argument("--token-file", metavar="FILE",
                        help="the proxy's control token (its --control-token-file; default "
                             "$WSN_UGV_CONTROL_TOKEN_FILE)")
    parser.add_argument("--timeout", type=positive_seconds_arg, default=2.0, metavar="S",
                        help="reply timeout (default 2 s)")
    parser.set_defaults(_netem_ctl_parser=parser)


def run(args: argparse.Namespace) -> int:
    """Send the requested change and/or stats request; print the replies; return exit code."""
    try:
        token = token_from_args(getattr(args, "token_file", None), "netem-ctl")
    except ValueError as e:
        print(f"netem-ctl: error: {e}", file=sys.stderr)
        return 2
    req: dict[str, Any] = {"cmd": "set", "direction": args.direction}
    for key in ("eta", "phi", "loss"):
        if getattr(args, key) is not None:
            req[key] = getattr(args, key)
    if args.cap is not None:
        req["cap"] = None if args.cap == "none" else args.cap
    if args.gemodel is not None:
        req["gemodel"] = None if args.gemodel == "none" else args.gemodel
    if args.duplicate is not None:
        req["duplicate"] = args.duplicate
    if args.delay_trace is not None:
        req["delay_trace"] = None if args.delay_trace == "none" else args.delay_trace
    if args.delay_trace_mode is not None:
        req["delay_trace_mode"] = args.delay_trace_mode
    reqs = []
    if len(req) > 2:
        reqs.append(req)
    if args.stats or not reqs:
        # With nothing to change, show the current state rather than doing nothing.
        reqs.append({"cmd": "stats"})
    ok = True
    for r in reqs:
        try:
            reply = request(args.control, r, args.timeout, token)
        except (TimeoutError, OSError) as e:
            print(f"netem-ctl: error: {e}", file=sys.stderr)
            return 1
        print(json.dumps(reply))
        if not (isinstance(reply, dict) and reply.get("ok")):
            ok = False
            err = reply.get("error") if isinstance(reply, dict) else reply
            print(f"netem-ctl: error: {err}", file=sys.stderr)
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m netem.shell.ctl``."""
    parser = argparse.ArgumentParser(prog="python -m netem.shell.ctl")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
