"""The reference path: a polyline with arc-length parametrisation.

Section 5.1: "the reference to be followed includes a sequence of four right
angles". The default is a square traversed once, starting in the middle of its
first side (so the robot starts on the path, aligned with it) and ending there.
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Path:
    """A polyline through ``points`` (K x 2, metres), with cumulative arc length ``s``."""

    points: np.ndarray
    s: np.ndarray

    @classmethod
    def from_points(cls, pts: np.ndarray | list) -> Path:
        """The path through K >= 2 finite, distinct consecutive (x, y) points (metres)."""
        p = np.asarray(pts, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2:
            raise ValueError("a path needs at least two (x, y) points")
        if not np.all(np.isfinite(p)):
            raise ValueError("path points must be finite")
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        if np.any(seg <= 0):
            raise ValueError("path has repeated consecutive points")
        return cls(points=p, s=np.concatenate([[0.0], np.cumsum(seg)]))

    @functools.cached_property
    def length(self) -> float:
        """Total arc length, metres."""
        return float(self.s[-1])

    @property
    def start(self) -> np.ndarray:
        """The first point, where the robot starts."""
        return self.points[0]

    @property
    def end(self) -> np.ndarray:
        """The last point, the final point of J3 (42)."""
        return self.points[-1]

    def heading_at_start(self) -> float:
        """Heading of the first segment, rad: the robot's initial orientation."""
        d = self.points[1] - self.points[0]
        return float(np.arctan2(d[1], d[0]))

    def point_at(self, s: float, extend: bool = True) -> np.ndarray:
        """Point at arc length s; beyond the end, on the extension of the last segment."""
        if s <= 0:
            i = 0
        elif s >= self.length:
            i = len(self.s) - 2
            if not extend:
                return self.end.copy()
        else:
            i = int(np.searchsorted(self.s, s, side="right") - 1)
        a, b = self.points[i], self.points[i + 1]
        L = self.s[i + 1] - self.s[i]
        return a + (b - a) * ((s - self.s[i]) / L)

    def point_xy(self, s: float) -> tuple[float, float]:
        """:meth:`point_at` (extended past the end) as two floats: the same arithmetic,
        without numpy's per-call cost, for Pure Pursuit's every planned step."""
        s_list = self._s_list
        if s <= 0:
            i = 0
        elif s >= self.length:
            i = len(s_list) - 2
        else:
            i = bisect.bisect_right(s_list, s) - 1
        s0, _, ax, ay, dx, dy = self._segments[i]
        f = (s - s0) / (s_list[i + 1] - s0)
        return ax + dx * f, ay + dy * f

    @functools.cached_property
    def _s_list(self) -> list[float]:
        return [float(v) for v in self.s]

    def project(
        self, p: np.ndarray | tuple[float, float], s_min: float = 0.0, s_max: float | None = None
    ) -> float:
        """Arc length of the point of the path nearest to p, searched within [s_min, s_max].

        The window keeps Pure Pursuit's progress monotone, so that the nearest point
        never jumps to a later side of the path across a corner. (Plain floats: this
        runs for every planned step, and a polyline has a handful of segments.)
        """
        s_max = self.length if s_max is None else min(s_max, self.length)
        px, py = float(p[0]), float(p[1])
        best_s, best_d = s_min, math.inf
        segs = self._segments
        # Only the segments that meet [s_min, s_max] (the same ones, in the same order, as
        # a scan of all of them): a path of many laps costs no more than one.
        s_ends, s_starts = self._bounds
        lo_i = bisect.bisect_left(s_ends, s_min)
        hi_i = bisect.bisect_right(s_starts, s_max)
        for s0, s1, ax, ay, dx, dy in segs[lo_i:hi_i]:
            L = s1 - s0
            t = ((px - ax) * dx + (py - ay) * dy) / (L * L)
            lo = max(0.0, (s_min - s0) / L)
            hi = min(1.0, (s_max - s0) / L)
            t = min(max(t, lo), hi)
            d = math.hypot(px - (ax + t * dx), py - (ay + t * dy))
            if d < best_d:
                best_d, best_s = d, s0 + t * L
        return best_s

    @functools.cached_property
    def _segments(self) -> tuple[tuple[float, ...], ...]:
        out = []
        for i in range(len(self.s) - 1):
            a, b = self.points[i], self.points[i + 1]
            out.append(
                (
                    float(self.s[i]),
                    float(self.s[i + 1]),
                    float(a[0]),
                    float(a[1]),
                    float(b[0] - a[0]),
                    float(b[1] - a[1]),
                )
            )
        return tuple(out)

    @functools.cached_property
    def _bounds(self) -> tuple[list[float], list[float]]:
        """Each segment's end and start arc length, for the window search of project()."""
        return [g[1] for g in self._segments], [g[0] for g in self._segments]

    @functools.cached_property
    def _distinct(self) -> tuple[np.ndarray, np.ndarray]:
        """Start points and vectors of the distinct segments (a lap driven again adds none)."""
        a = self.points[:-1]
        ab = np.diff(self.points, axis=0)
        seg = np.concatenate([a, ab], axis=1)
        _, first = np.unique(seg, axis=0, return_index=True)
        keep = np.sort(first)
        return a[keep], ab[keep]

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance of each point (M x 2) to the polyline: the inner min of (40)-(41)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        a0, ab0 = self._distinct
        a = a0[None, :, :]
        ab = ab0[None, :, :]
        out = np.empty(len(xy))
        # In blocks, so that a long run's poses never make one huge temporary.
        for i in range(0, len(xy), 4096):
            p = xy[i : i + 4096, None, :]
            ap = p - a
            t = np.clip(np.sum(ap * ab, axis=2) / np.sum(ab * ab, axis=2), 0.0, 1.0)
            q = a + t[..., None] * ab
            out[i : i + 4096] = np.min(np.linalg.norm(p - q, axis=2), axis=1)
        return out


def make_path(
    kind: str, size: float, origin: tuple[float, float] = (0.0, 0.0), laps: int = 1
) -> Path:
    """Named paths of four right angles.

    * ``square``: a square of side ``size``, starting and ending at the middle of its
      first side, four corners in between; ``laps`` times round (the straight through
      the start point between two laps is one segment, so Pure Pursuit sees no corner
      there, and the path's end is the start point after the last lap);
    * ``staircase``: an open path of five segments of length ``size`` with four
      alternating right-angle turns (one lap only).
    """
    if not size > 0:
        raise ValueError(f"path size must be > 0 (got {size})")
    if laps < 1 or (laps > 1 and kind != "square"):
        raise ValueError(f"laps must be >= 1, and 1 for an open path (got {laps}, {kind!r})")
    ox, oy = origin
    if kind == "square":
        h = size / 2
        lap = [(h, 0), (h, size), (-h, size), (-h, 0)]
        pts = [(0, 0)] + lap * laps + [(0, 0)]
    elif kind == "staircase":
        pts = [
            (0, 0),
            (size, 0),
            (size, size),
            (2 * size, size),
            (2 * size, 2 * size),
            (3 * size, 2 * size),
        ]
    else:
        raise ValueError(f"unknown path kind {kind!r} (square, staircase)")
    return Path.from_points([(ox + x, oy + y) for x, y in pts])
