"""soak.csv streamed as the runs finish and resumed after an interruption: the file's
lines, the checks of an interrupted file against this sweep's grid, and soak.sweep.json,
which says which sweep made the rows beside it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from common.config import ConfigError, load_config, resolve_scenario
from wsn_ugv.app.soak.grid import BOOL_FIELDS, FLOAT_FIELDS, Axis, csv_header, csv_text

__all__ = [
    "IDENTITY_WHAT", "ResumeError", "RowStream", "check_identity", "csv_line", "read_resume",
    "sweep_identity", "write_csv",
]


def csv_line(row: dict[str, Any], header: list[str]) -> str:
    """One row as a CSV line, with its line end."""
    import csv
    import io

    buf = io.StringIO()
    csv.writer(buf).writerow([csv_text(row[k]) for k in header])
    return buf.getvalue()


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """soak.csv: one row per run, all at once and atomically (the finished sweep)."""
    from wsn_io.files import write_bytes_atomic

    header = list(rows[0])
    text = csv_line({k: k for k in header}, header) + "".join(csv_line(r, header) for r in rows)
    write_bytes_atomic(path, text.encode())


class RowStream:
    """soak.csv as the runs finish: each row one write, flushed to the OS at once, so a
    process killed at any moment leaves whole rows (a host crash may leave a torn last
    line: :func:`read_resume` drops it)."""

    def __init__(self, path: Path, header: list[str], append: bool) -> None:
        self.header = header
        self._f = open(path, "a" if append else "w", newline="")  # noqa: SIM115
        if not append:
            self.write({k: k for k in header})

    def write(self, row: dict[str, Any]) -> None:
        """Append one row."""
        self._f.write(csv_line(row, self.header))
        self._f.flush()

    def close(self) -> None:
        """Flush to the disk and close (again: nothing)."""
        if self._f.closed:
            return
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()


class ResumeError(ConfigError):
    """A soak.csv that --resume cannot continue; the message says where and why."""


def _parse_cell(name: str, text: str, where: str) -> Any:
    if text == "":
        return None
    if name in BOOL_FIELDS:
        if text not in ("True", "False"):
            raise ResumeError(f"{where}, column {name}: {text!r} is not True or False")
        return text == "True"
    try:
        return float(text) if name in FLOAT_FIELDS else int(text)
    except ValueError:
        raise ResumeError(f"{where}, column {name}: {text!r} is not a number") from None


def read_resume(
    path: Path, axes: list[Axis], seeds: int
) -> tuple[dict[tuple[str, ...], dict[str, Any]], int, list[str]]:
    """The rows of an interrupted soak.csv, checked against this sweep's grid: every row
    has the columns of :func:`csv_header`, axis values on the grid, a seed in 1..R,
    numbers where numbers belong, and is the only row of its run. Returns the rows by
    :func:`run_key`, the byte length of the file's whole lines (a torn last line, with
    no line end, is not kept: its run runs again) and notes for the user. A violation
    is a :class:`ResumeError` naming the line."""
    import csv

    data = path.read_bytes()
    notes = []
    keep = len(data)
    if data and not data.endswith(b"\n"):
        keep = data.rfind(b"\n") + 1
        notes.append(f"{path}: dropped a torn last line ({len(data) - keep} bytes without a "
                     "line end); its run runs again")
    lines = data[:keep].decode().splitlines(keepends=True)
    header = csv_header(axes)
    if not lines:
        return {}, 0, notes
    got = next(csv.reader([lines[0]]))
    if got != header:
        raise ResumeError(f"{path}: its columns are {','.join(got)}; this sweep writes "
                          f"{','.join(header)}")
    on_grid = [{csv_text(v): v for v in a.values} for a in axes]
    rows: dict[tuple[str, ...], dict[str, Any]] = {}
    first_line: dict[tuple[str, ...], int] = {}
    for n, fields in enumerate(csv.reader(lines[1:]), start=2):
        where = f"{path} line {n}"
        if len(fields) != len(header):
            raise ResumeError(f"{where}: {len(fields)} fields, expected {len(header)}")
        row: dict[str, Any] = {}
        for a, text, vals in zip(axes, fields, on_grid, strict=False):
            if text not in vals:
                raise ResumeError(f"{where}: {a.key}={text} is not on this sweep's axis "
                                  f"({','.join(vals)})")
            row[a.key] = vals[text]
        for name, text in zip(header[len(axes):], fields[len(axes):], strict=True):
            row[name] = _parse_cell(name, text, where)
        if row["seed"] is None or not 1 <= row["seed"] <= seeds:
            raise ResumeError(f"{where}: seed {fields[len(axes)]!r} is not in 1..{seeds}")
        key = tuple(fields[: len(axes) + 1])
        if key in rows:
            raise ResumeError(f"{where} repeats the run of line {first_line[key]} ("
                              + ", ".join(f"{k}={v}" for k, v in zip(header, key,
                                                                     strict=False)) + ")")
        rows[key] = row
        first_line[key] = n
    return rows, keep, notes


def sweep_identity(
    config: str | None, scenario: str, axes: list[Axis], seeds: int
) -> dict[str, Any]:
    """What makes a soak.csv's rows this sweep's (soak.sweep.json beside it): the
    scenario, the axes, the seeds, the merged configuration's digest and the build that
    computes the runs (:func:`wsn_ugv.app.execution.fingerprint`)."""
    from wsn_ugv.app.execution import digest, fingerprint
    from wsn_ugv.app.provenance import provenance

    cfg = load_config(config)
    return {
        "scenario": scenario,
        "axes": [{"key": a.key, "values": [csv_text(v) for v in a.values]} for a in axes],
        "seeds": seeds,
        "columns": csv_header(axes),
        "config_sha256": digest(cfg),
        "build_sha256": digest(fingerprint()),
        # What made the rows (not compared on --resume: the two digests above are).
        "provenance": provenance({scenario: resolve_scenario(cfg, scenario).cfg}),
    }


IDENTITY_WHAT = {
    "scenario": "the scenario",
    "axes": "the axes",
    "seeds": "the seeds per point",
    "columns": "the columns",
    "config_sha256": "the configuration (--config, merged over the defaults)",
    "build_sha256": "the build of wsn-ugv or its numerical environment",
}


def check_identity(side: Path, want: dict[str, Any]) -> None:
    """A ResumeError unless soak.sweep.json says the rows are this sweep's."""
    try:
        have = json.loads(side.read_text())
    except FileNotFoundError:
        raise ResumeError(f"{side} is missing: nothing says which sweep made the soak.csv "
                          "beside it; choose another --out") from None
    except json.JSONDecodeError as e:
        raise ResumeError(f"{side}: not valid JSON ({e})") from None
    diff = [k for k in IDENTITY_WHAT if have.get(k) != want[k]]
    if diff:
        detail = "; ".join(
            f"{IDENTITY_WHAT[k]}: there {_brief(have.get(k))}, here {_brief(want[k])}"
            for k in diff)
        raise ResumeError(f"{side.parent / 'soak.csv'} was made by another sweep ({detail}); "
                          "its rows would be mixed with this one's: choose another --out")


def _brief(v: Any) -> str:
    if isinstance(v, str) and len(v) == 64:
        return v[:12]
    if isinstance(v, list) and v and isinstance(v[0], dict):
        return " ".join(f"{a.get('key')}={','.join(a.get('values', []))}" for a in v)
    return json.dumps(v)
