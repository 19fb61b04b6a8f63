"""Trace-driven one-way delay: a recorded sequence of delays instead of eq. (2).

The file is a CSV with a header line (blank lines and lines starting with ``#`` are
ignored).  It needs one delay column: ``delay_ns`` (integer ns, as in the ``netem.csv`` a run
writes), ``delay_ms`` or ``delay_s``.  Optional columns:

* ``direction``: only the rows of the link's own direction are used (``sc``, ``ca``);
* ``dropped``: rows with 1 are skipped (a dropped datagram has no delay);
* ``duplicate``: rows with 1 (the copies a duplication made) are skipped;
* ``seq``: rows are taken in ``seq`` order (a ``netem.csv`` is written in the order the fates
  became final, not in arrival order).

Rows with an empty delay are skipped too.  So the ``netem.csv`` of an earlier run replays the
sampled delays of its delivered datagrams, in arrival order.  Two modes:

More in docs/modules.md (``netem.delay_trace``).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.errors import ConfigError
from common.limits import MAX_SECONDS

__all__ = ["TraceDelay", "MODES", "parse_delay_trace"]

MODES = ("replay", "sample")
_UNITS = {"delay_ns": 1.0, "delay_ms": 1e6, "delay_s": 1e9}
_MAX_NS = round(MAX_SECONDS * 1e9)


def _flag(v: str) -> bool:
    return v.strip().lower() in ("1", "true", "yes")


def parse_delay_trace(
    text: str, direction: str | None = None, source: str = "delay trace"
) -> np.ndarray:
    """The delays (int64 ns) of a trace CSV (format: module doc), for ``direction``.

    Raises ValueError naming ``source`` and the line on a malformed file, or when no delay
    is left after the filters.
    """
    lines = [
        (n, ln) for n, ln in enumerate(text.splitlines(), start=1)
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise ConfigError(f"{source}: empty (a header line with delay_ns, delay_ms or delay_s "
                         "is needed)")
    header = [h.strip() for h in next(csv.reader([lines[0][1]]))]
    unit = next((c for c in _UNITS if c in header), None)
    if unit is None:
        raise ConfigError(f"{source}: no delay_ns, delay_ms or delay_s column in the header "
                         f"{lines[0][1]!r}")
    col = header.index(unit)
    scale = _UNITS[unit]
    opt = {c: header.index(c) for c in ("direction", "dropped", "duplicate", "seq")
           if c in header}
    seen: set[str] = set()
    keys: list[int] = []
    vals: list[int] = []
    for (n, _), row in zip(lines[1:], csv.reader(ln for _, ln in lines[1:]), strict=True):
        if len(row) < len(header):
            raise ConfigError(f"{source}:{n}: {len(row)} fields, the header has {len(header)}")
        if "direction" in opt:
            d = row[opt["direction"]].strip()
            seen.add(d)
            if direction is not None and d != direction:
                continue
        if "dropped" in opt and _flag(row[opt["dropped"]]):
            continue
        if "duplicate" in opt and _flag(row[opt["duplicate"]]):
            continue
        v = row[col].strip()
        if not v:
            continue
        try:
            x = float(v) * scale
        except ValueError:
            raise ConfigError(f"{source}:{n}: {unit} {v!r} is not a number") from None
        if not math.isfinite(x) or not 0 <= x <= _MAX_NS:
            raise ConfigError(f"{source}:{n}: {unit} {v!r} must be in [0, {MAX_SECONDS:g}] s")
        if "seq" in opt:
            try:
                keys.append(int(row[opt["seq"]]))
            except ValueError:
                raise ConfigError(f"{source}:{n}: seq {row[opt['seq']]!r} is not an "
                                 "integer") from None
        vals.append(round(x))
    if "direction" in opt and direction is None and len(seen) > 1:
        raise ConfigError(f"{source}: rows of several directions ({', '.join(sorted(seen))}); "
                         "name the direction")
    if not vals:
        which = f" for direction {direction!r}" if direction and "direction" in opt else ""
        have = f" (the file has {', '.join(sorted(seen))})" if which and seen else ""
        raise ConfigError(f"{source}: no delays{which}{have}")
    out = np.array(vals, dtype=np.int64)
    if keys:
        out = out[np.argsort(np.array(keys), kind="stable")]
    return out


class TraceDelay:
    """A recorded delay sequence (ns), replayed in order or sampled (module doc)."""

    def __init__(
        self, delays_ns: Sequence[int] | np.ndarray, mode: str = "replay",
        source: str | None = None,
    ) -> None:
        arr = np.asarray(delays_ns)
        if arr.ndim != 1 or arr.size == 0:
            raise ConfigError("a delay trace needs at least one delay")
        if not np.issubdtype(arr.dtype, np.integer):
            raise ConfigError("delay trace values must be integer nanoseconds")
        if arr.min() < 0 or arr.max() > _MAX_NS:
            raise ConfigError(f"delay trace values must be in [0, {MAX_SECONDS:g}] s")
        if mode not in MODES:
            raise ConfigError(f"delay trace mode must be one of {', '.join(MODES)}, got {mode!r}")
        self.delays_ns: np.ndarray = arr.astype(np.int64)
        self._sorted = np.sort(self.delays_ns)
        self.mode: str = mode
        self.source: str | None = source
        self.pos: int = 0

    @classmethod
    def from_file(
        cls, path: str | os.PathLike[str], direction: str | None = None, mode: str = "replay"
    ) -> TraceDelay:
        """Read a trace CSV; ``direction`` filters a file with a ``direction`` column."""
        if mode not in MODES:
            raise ConfigError(f"delay trace mode must be one of {', '.join(MODES)}, got {mode!r}")
        p = Path(path)
        try:
            text = p.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"delay trace {p}: {e}") from None
        return cls(parse_delay_trace(text, direction, str(p)), mode, str(p))

    def __len__(self) -> int:
        return int(self.delays_ns.size)

    def next_ns(self) -> int:
        """Replay: the next delay in order, wrapping around at the end."""
        v = int(self.delays_ns[self.pos])
        self.pos = (self.pos + 1) % self.delays_ns.size
        return v

    def sample_ns(self, u: np.ndarray) -> np.ndarray:
        """Sample: the empirical quantiles at uniforms ``u`` in [0, 1) (vectorised)."""
        n = self._sorted.size
        idx = np.minimum((np.asarray(u) * n).astype(np.int64), n - 1)
        return self._sorted[idx]

    def mean_s(self) -> float:
        """The mean delay of the trace, seconds."""
        return float(self.delays_ns.mean()) / 1e9

    def __repr__(self) -> str:
        return f"TraceDelay(n={len(self)}, mode={self.mode!r}, source={self.source!r})"
