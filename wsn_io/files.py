"""Trace and summary files: CSV rows flushed one by one, JSON written atomically."""

from __future__ import annotations

import csv
import json
import os
import stat
from dataclasses import asdict
from pathlib import Path
from typing import Any

from common.errors import CheckpointError
from common.stats import clean


class CsvStream:
    """A CSV trace written one row at a time and flushed, so a killed process loses nothing.

    ``append=True`` goes on after the rows of an existing file (a resumed process); the
    header is written only if the file is new or empty.
    """

    def __init__(self, path: str | Path, fieldnames: list[str], append: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not (append and self.path.exists() and self.path.stat().st_size > 0)
        self._f = open(self.path, "w" if fresh else "a", newline="", buffering=1)
        self._w = csv.DictWriter(self._f, fieldnames=fieldnames)
        if fresh:
            self._w.writeheader()
        self._f.flush()

    def write(self, row: dict[str, Any]) -> None:
        """Append one row and flush it."""
        self._w.writerow(row)
        self._f.flush()

    def close(self) -> None:
        """Close the file (idempotent)."""
        if not self._f.closed:
            self._f.close()


def flatten(rec: Any) -> dict[str, Any]:
    """A dataclass record as a flat CSV row (tuples become _r/_l or _x/_y/_theta columns);
    the fields its class names in ``CSV_SKIP`` are not part of the trace format."""
    out: dict[str, Any] = {}
    skip = getattr(type(rec), "CSV_SKIP", ())
    for k, v in asdict(rec).items():
        if k in skip:
            continue
        if isinstance(v, tuple):
            names = {"pose": ("x", "y", "theta"), "target": ("x", "y")}.get(k)
            for i, x in enumerate(v):
                suffix = names[i] if names else ("r", "l")[i] if len(v) == 2 else str(i)
                out[f"{k}_{suffix}"] = "" if x is None else x
        else:
            out[k] = "" if v is None else v
    return out


def write_bytes_atomic(path: str | Path, data: bytes, durable: bool = False) -> None:
    """Write bytes so that a reader (or a process restarted after a kill -9 mid-write) sees
    either the old file or the new one, never half of one: a temporary file, then
    ``os.replace``. ``durable``: also survive a host crash or power loss (fsync of the
    file before the rename and of the folder after it), for state whose loss breaks a
    promise (a boot epoch must never be handed out twice)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        if durable:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, p)
    if durable:
        fd = os.open(p.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write JSON so that a reader never sees half a file."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(clean(obj), indent=1, allow_nan=False) + "\n")
    os.replace(tmp, p)


#: Largest boot epoch accepted from a file (the wire format carries epochs below 2**63).
MAX_EPOCH = 2**62


def next_boot_epoch(path: str | Path | None, clock_ns: int) -> int:
    """This boot's epoch: the larger of ``clock_ns`` (the wall clock) and one more than the
    last boot's, recorded in ``path``; written there (atomically, before any datagram carries
    it), so that epochs only go forward whatever the clock does: a clock stepped back neither
    makes a restarted process's datagrams look like an old boot's nor lets an old boot's in.

    Without a path, ``clock_ns``. ValueError (with the reason) if the file is there but is
    not a regular file holding one decimal epoch in [0, 2**62), or cannot be written.
    """
    if path is None:
        return int(clock_ns)
    p = Path(path)
    last: int | None = None
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        pass
    else:
        if not stat.S_ISREG(mode):
            raise CheckpointError(f"boot epoch file {p} is not a regular file: remove it (or give "
                                  "another --out)")
        text = p.read_bytes()[:64].strip()
        if not text.isdigit() or not 0 <= int(text) < MAX_EPOCH:
            raise CheckpointError(
                f"boot epoch file {p}: {text[:20]!r} is not an epoch (a decimal integer below "
                "2**62); remove it only if no datagram of an earlier boot can still arrive"
            )
        last = int(text)
    epoch = int(clock_ns) if last is None else max(int(clock_ns), last + 1)
    if epoch >= MAX_EPOCH:
        raise ValueError(f"boot epoch {epoch} would reach 2**62")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(p, f"{epoch}\n".encode(), durable=True)
    except OSError as e:
        raise CheckpointError(f"boot epoch file {p}: cannot write it: {e.strerror or e} (give a "
                              "writable --out)") from None
    return epoch
