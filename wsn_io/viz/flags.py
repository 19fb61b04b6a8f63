"""The ``--rerun MODE [ARG]`` flags of every wall-clock process, parsed into a RerunSpec.

Modes: ``off`` (the default), ``save FILE``, ``connect [URL]``, ``spawn [PORT]`` (start a
native viewer, or reuse the one already there) and ``serve [PORT]`` (host a gRPC server in
this process). Servers bind ``--rerun-bind`` (default 127.0.0.1, never 0.0.0.0 unless asked).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.errors import UsageError

APP_ID = "wsn-ugv"
MODES = ("off", "save", "connect", "spawn", "serve")
ROLES = ("sensor", "base", "netem", "demo")
DEFAULT_BIND = "127.0.0.1"
DEFAULT_VIEWER_PORT = 9876
DEFAULT_CONNECT_URL = f"rerun+http://127.0.0.1:{DEFAULT_VIEWER_PORT}/proxy"
# serve: the default port by role, so the processes of one run do not collide (0: any free).
SERVE_PORTS = {"base": 9876, "demo": 9876, "sensor": 9877, "netem": 9878}
URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


class RerunArgError(UsageError):
    """A --rerun value that does not parse; the message says what is expected."""


@dataclass(frozen=True)
class RerunSpec:
    """Where a sink sends its data: ``mode`` with its argument, and the bind address."""

    mode: str = "off"
    arg: str | None = None
    bind: str = DEFAULT_BIND

    @property
    def enabled(self) -> bool:
        """False for ``off``."""
        return self.mode != "off"

    def port(self, role: str = "base") -> int:
        """The port of ``spawn`` / ``serve`` (the argument, else the default for the role)."""
        if self.arg is not None:
            return int(self.arg)
        if self.mode == "serve":
            return SERVE_PORTS.get(role, DEFAULT_VIEWER_PORT)
        return DEFAULT_VIEWER_PORT

    @property
    def url(self) -> str:
        """The URL of ``connect``."""
        return self.arg if self.arg is not None else DEFAULT_CONNECT_URL


_USAGE = "expected one of: save FILE | connect [URL] | spawn [PORT] | serve [PORT] | off"


def _check_port(mode: str, value: str) -> str:
    try:
        port = int(value)
    except ValueError:
        raise RerunArgError(f"{mode}: PORT must be an integer, got {value!r}") from None
    if not 0 <= port <= 65535:
        raise RerunArgError(f"{mode}: PORT must be in 0..65535, got {port}")
    return str(port)


def _check_bind(value: str) -> str:
    try:
        ipaddress.ip_address(value)
    except ValueError:
        raise RerunArgError(f"bind address must be an IP address, got {value!r}") from None
    return value


def parse_rerun(values: list[str] | None, bind: str = DEFAULT_BIND) -> RerunSpec:
    """The ``--rerun`` values (``None``: not given) as a validated :class:`RerunSpec`.

    Raises :class:`RerunArgError` (a ``ValueError``) with a message naming the problem.
    """
    bind = _check_bind(bind)
    if not values:
        return RerunSpec("off", None, bind)
    mode, rest = values[0], list(values[1:])
    if mode not in MODES:
        raise RerunArgError(f"unknown mode {mode!r}; {_USAGE}")
    if mode == "off":
        if rest:
            raise RerunArgError(f"off takes no argument, got {rest}")
        return RerunSpec("off", None, bind)
    if len(rest) > 1:
        raise RerunArgError(f"{mode} takes at most one argument, got {rest}")
    arg = rest[0] if rest else None
    if mode == "save":
        if arg is None or not arg.strip():
            raise RerunArgError("save needs a FILE, e.g. --rerun save run/sensor.rrd")
        if arg.endswith(os.sep) or Path(arg).is_dir():
            raise RerunArgError(f"save: {arg!r} is a directory, expected a file such as x.rrd")
    elif mode == "connect":
        if arg is not None and not arg.startswith(URL_SCHEMES):
            raise RerunArgError(
                f"connect: URL must start with {', '.join(URL_SCHEMES)} and end in /proxy, "
                f"e.g. {DEFAULT_CONNECT_URL}; got {arg!r}"
            )
    elif arg is not None:  # spawn, serve
        arg = _check_port(mode, arg)
    return RerunSpec(mode, arg, bind)


class _RerunAction(argparse.Action):
    """Validates ``--rerun MODE [ARG]`` at parse time; stores the raw list of strings.

    ``save`` without a FILE is accepted when the parser's default says so
    (``save_folder``): the demo saves one file per process into its run folder.
    """

    save_folder = False

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        try:
            if not (self.save_folder and values[0] == "save" and len(values) <= 2):
                parse_rerun(list(values))
        except RerunArgError as e:
            raise argparse.ArgumentError(self, str(e)) from None
        setattr(namespace, self.dest, list(values))


class _RerunFolderAction(_RerunAction):
    save_folder = True


def _bind_type(value: str) -> str:
    try:
        return _check_bind(value)
    except RerunArgError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_rerun_arguments(p: argparse.ArgumentParser, *, save_folder: bool = False) -> None:
    """Add ``--rerun MODE [ARG]``, ``--rerun-recording-id ID`` and ``--rerun-bind HOST``.

    ``args.rerun`` is the list of strings (``None`` when not given, i.e. off); turn it into a
    :class:`RerunSpec` with :func:`spec_from_args` (or ``parse_rerun(args.rerun, bind)``).
    With ``save_folder`` (the demo), ``save [DIR]`` takes a folder instead of a file.
    """
    g = p.add_argument_group("live view (Rerun)")
    action = _RerunFolderAction if save_folder else _RerunAction
    save_help = (
        "'save [DIR]' (one .rrd per process; default: the run folder)"
        if (save_folder)
        else "'save FILE' (.rrd)"
    )
    g.add_argument(
        "--rerun",
        nargs="+",
        action=action,
        default=None,
        metavar=("MODE", "ARG"),
        help=f"live view: {save_help}, 'connect [URL]' (default "
        f"{DEFAULT_CONNECT_URL}), 'spawn [PORT]' (start a viewer), 'serve [PORT]' "
        "(host a gRPC server) or 'off' (default" + (": save)" if save_folder else ")"),
    )
    g.add_argument(
        "--rerun-recording-id",
        default=None,
        metavar="ID",
        help="Rerun recording id; give every process of one run the same one so the viewer "
        "merges them (default: a new random id)",
    )
    g.add_argument(
        "--rerun-bind",
        type=_bind_type,
        default=DEFAULT_BIND,
        metavar="HOST",
        help=f"address the 'serve' server and a 'spawn'ed viewer listen on (default "
        f"{DEFAULT_BIND})",
    )


def spec_from_args(args: argparse.Namespace) -> RerunSpec:
    """The :class:`RerunSpec` of parsed arguments (see :func:`add_rerun_arguments`)."""
    return parse_rerun(getattr(args, "rerun", None), getattr(args, "rerun_bind", DEFAULT_BIND))


def new_recording_id() -> str:
    """A fresh recording id (give the same one to every process of a run)."""
    return str(uuid.uuid4())


def recording_id_from_args(args: argparse.Namespace) -> str:
    """``--rerun-recording-id``, or a fresh id when it was not given."""
    rid = getattr(args, "rerun_recording_id", None)
    return rid if rid else new_recording_id()
