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
from common.link_params import LinkParams
from wsn_io.args import dest_addr_arg, positive_seconds_arg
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
        "duplication, delay trace or rate limit and queue without a restart, or print its "
        "statistics. Changes apply to datagrams that arrive afterwards."
    )
    parser.add_argument("--control", type=dest_addr_arg, required=True, metavar="HOST:PORT",
                        help="the proxy's --control address")
    parser.add_argument("--direction", default="both", metavar="sc|ca|both",
                        help="link to change (default both = every link of the proxy)")
    # Every field of the one definition, under the proxy's flag names and checked alike.
    LinkParams.add_arguments(parser, help_prefix="new: ")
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
    req: dict[str, Any] = {"cmd": "set", "direction": args.direction,
                           **LinkParams.given(args)}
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
