"""Secrets on disk: the pre-shared key of the datagram MAC and the netem control token.

Standard library only at import time (``netem-ctl`` imports it and must start fast); the key
format itself is parsed by :func:`common.auth.parse_key`.

* **Key file** (``--key-file FILE`` or ``WSN_UGV_KEY_FILE``, on ``wsn-ugv sensor`` and
  ``wsn-ugv base``): 64 or more hex digits on one line (32+ bytes), whitespace at the ends
  only; 32+ raw bytes only with ``--raw-key``. ``wsn-ugv keygen FILE`` writes one (mode
  0600). A world-readable key file is refused unless ``--allow-readable-key``.
* **Token file** (``--control-token-file FILE`` on the proxy, ``--token-file FILE`` on
  ``netem-ctl``, or ``WSN_UGV_CONTROL_TOKEN_FILE`` for both): one line of 32 to 256
  printable ASCII characters without spaces; ``wsn-ugv keygen`` writes 64 hex digits.

Neither is opened unless it is a regular file (a FIFO would block the process). A token
file, or a key file readable by its group, readable by others is used with a warning.
"""

from __future__ import annotations

import argparse
import hmac
import os
import secrets
import stat
import sys
from pathlib import Path
from typing import Any

from common.errors import KeyFileError, UsageError

__all__ = [
    "KEY_ENV",
    "TOKEN_ENV",
    "MIN_TOKEN_LEN",
    "add_key_arguments",
    "authorize",
    "control_token_for",
    "key_from_args",
    "read_key_file",
    "read_token_file",
    "token_from_args",
    "write_secret",
]

KEY_ENV = "WSN_UGV_KEY_FILE"
TOKEN_ENV = "WSN_UGV_CONTROL_TOKEN_FILE"
MIN_TOKEN_LEN = 32
MAX_TOKEN_LEN = 256
_MAX_READ = 4097


def _read_secret(
    path: str | os.PathLike[str], what: str, name: str, refuse_readable: bool = False
) -> bytes:
    """The bytes of a secret file. Refused, with the reason: a file that is not a regular
    file (checked before it is opened, so a FIFO or a device never blocks the process), and
    with ``refuse_readable`` one readable by others (world-readable); a file readable by its
    group (or, without ``refuse_readable``, by others) is used with a warning."""
    p = Path(path)
    try:
        mode = os.stat(p).st_mode
    except OSError as e:
        raise KeyFileError(f"cannot read {what} {p}: {e.strerror or e} (check the path; make one "
                           "with: wsn-ugv keygen FILE)") from None
    if not stat.S_ISREG(mode):
        raise KeyFileError(f"{what} {p} is not a regular file ({_kind(mode)}): give the path "
                           "of the file itself")
    try:
        # O_NONBLOCK: should the path be swapped for a FIFO after the check, open never waits.
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
        with os.fdopen(fd, "rb") as f:
            mode = os.fstat(f.fileno()).st_mode
            if not stat.S_ISREG(mode):
                raise KeyFileError(f"{what} {p} is not a regular file ({_kind(mode)}): give "
                                   "the path of the file itself")
            data = f.read(_MAX_READ)
    except OSError as e:
        raise KeyFileError(f"cannot read {what} {p}: {e.strerror or e} (check the path; make one "
                           "with: wsn-ugv keygen FILE)") from None
    if refuse_readable and mode & stat.S_IROTH:
        raise KeyFileError(
            f"{what} {p} is readable by everyone (mode {stat.S_IMODE(mode):04o}): chmod 600 "
            f"{p}, or give --allow-readable-key"
        )
    if mode & 0o077:
        print(
            f"{name}: warning: {what} {p} is readable by others (mode {stat.S_IMODE(mode):04o}); "
            f"chmod 600 {p}",
            file=sys.stderr,
        )
    return data


def _kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a regular file"


def read_key_file(
    path: str | os.PathLike[str],
    name: str = "wsn-ugv",
    raw: bool = False,
    allow_readable: bool = False,
) -> bytes:
    """The pre-shared key in ``path``; KeyFileError (with the reason and the fix) if
    it is not usable.

    The format is :func:`common.auth.parse_key`'s (hex; raw bytes with ``raw``); a
    world-readable file is refused unless ``allow_readable``.
    """
    from common.auth import parse_key

    data = _read_secret(path, "key file", name, refuse_readable=not allow_readable)
    try:
        return parse_key(data, raw=raw)
    except ValueError as e:
        raise KeyFileError(f"key file {path}: {e}") from None


def read_token_file(path: str | os.PathLike[str], name: str = "netem") -> bytes:
    """The control token in ``path`` (bytes, surrounding whitespace removed)."""
    data = _read_secret(path, "token file", name).strip()
    if not MIN_TOKEN_LEN <= len(data) <= MAX_TOKEN_LEN:
        raise KeyFileError(
            f"token file {path}: the token is {len(data)} characters; "
            f"need {MIN_TOKEN_LEN}..{MAX_TOKEN_LEN} (e.g. wsn-ugv keygen {path})"
        )
    if not all(0x21 <= c <= 0x7E for c in data):
        raise KeyFileError(f"token file {path}: the token must be printable ASCII without "
                           f"spaces (make one with: wsn-ugv keygen {path})")
    return data


def write_secret(path: str | os.PathLike[str], nbytes: int = 32, overwrite: bool = False) -> bool:
    """Write ``nbytes`` random bytes as hex (one line) to ``path``, mode 0600.

    Returns False, writing nothing, if the file exists and ``overwrite`` is False. The file is
    created with mode 0600 from the start (never readable by others, not even briefly).
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    text = (secrets.token_hex(nbytes) + "\n").encode()
    if overwrite:
        tmp = p.with_name(p.name + f".tmp{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(text)
        os.replace(tmp, p)
        return True
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return False
    with os.fdopen(fd, "wb") as f:
        f.write(text)
    return True


def add_key_arguments(p: argparse.ArgumentParser) -> None:
    """``--key-file`` and ``--insecure``, for the sensor node and the base station."""
    p.add_argument(
        "--key-file",
        default=None,
        metavar="FILE",
        help=f"pre-shared key of the datagram MAC (default ${KEY_ENV}): 64+ hex digits "
        "(32+ raw bytes with --raw-key); make one with: wsn-ugv keygen FILE",
    )
    p.add_argument(
        "--raw-key",
        action="store_true",
        help="the key file holds the key as 32+ raw bytes, not as hex",
    )
    p.add_argument(
        "--allow-readable-key",
        action="store_true",
        help="use a key file even if everyone can read it",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="run without a key: datagrams are neither signed nor checked (anyone who can "
        "reach the port can drive the robot)",
    )


def key_from_args(args: argparse.Namespace, name: str) -> bytes | None:
    """The key of a process, or None with ``--insecure``; UsageError if there is none (or
    the flags clash), KeyFileError if the file is unusable.

    ``--key-file`` wins over ``WSN_UGV_KEY_FILE``; ``--insecure`` ignores the variable but
    cannot be combined with ``--key-file``.
    """
    key_file = getattr(args, "key_file", None)
    insecure = getattr(args, "insecure", False)
    if insecure:
        if key_file:
            raise UsageError("--insecure and --key-file exclude each other: give one of them")
        print(f"{name}: warning: --insecure: datagrams are not authenticated", file=sys.stderr)
        return None
    key_file = key_file or os.environ.get(KEY_ENV) or None
    if key_file is None:
        raise UsageError(
            f"no key: give --key-file FILE (or set {KEY_ENV}); make one with "
            "`wsn-ugv keygen FILE` and give the same file to the sensor node and the base "
            "station; or run with --insecure (no authentication)"
        )
    return read_key_file(
        key_file,
        name,
        raw=bool(getattr(args, "raw_key", False)),
        allow_readable=bool(getattr(args, "allow_readable_key", False)),
    )


def token_from_args(path: str | None, name: str) -> bytes | None:
    """The control token from ``path`` or ``WSN_UGV_CONTROL_TOKEN_FILE``; None if neither."""
    path = path or os.environ.get(TOKEN_ENV) or None
    return None if path is None else read_token_file(path, name)


def control_token_for(args: argparse.Namespace, name: str = "netem") -> bytes | None:
    """The proxy's control token (``--control-token-file`` or the variable), or None.

    KeyFileError if the file is unusable, UsageError if ``--control`` binds an address other than
    loopback without a token: the endpoint reconfigures the network, so it is never open to
    other hosts.
    """
    token = token_from_args(getattr(args, "control_token_file", None), name)
    control = getattr(args, "control", None)
    if token is None and control is not None and not control[0].startswith("127."):
        raise UsageError(
            f"--control {control[0]}:{control[1]} is not a loopback address: give "
            f"--control-token-file FILE (or set {TOKEN_ENV}); make one with wsn-ugv keygen FILE"
        )
    return token


def authorize(req: Any, token: bytes | None) -> bool:
    """Whether a control request may run; removes its ``token`` field either way.

    With no token configured every request may run (the old behaviour, for a control
    endpoint on loopback). The comparison is constant-time.
    """
    given = req.pop("token", None) if isinstance(req, dict) else None
    if token is None:
        return True
    if not isinstance(given, str):
        return False
    return hmac.compare_digest(given.encode("utf-8", "replace"), token)
