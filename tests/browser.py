"""Headless Chromium (Debian's) driven by Playwright, for the tests that look at the viewer.

The browser reaches only 127.0.0.1: every other host name resolves to nothing
(``--host-resolver-rules``) and every request to another address is aborted before it is
sent, so the web viewer's update checks and usage reports never leave the machine. Nothing
is downloaded: ``playwright install`` is never run; the browser is ``/usr/bin/chromium``.

:func:`find_layout` reads the project's blueprint back from a screenshot of the viewer:
the view borders (1-pixel lines of :data:`BORDER`) and the trajectory's colour.
"""

from __future__ import annotations

import io
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CHROMIUM = Path(os.environ.get("WSN_UGV_CHROMIUM", "/usr/bin/chromium"))
ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
]
LOOPBACK = ("http://127.0.0.1:", "ws://127.0.0.1:", "data:", "blob:")
VIEWPORT = {"width": 1280, "height": 800}
# The colours of the viewer (light theme) and of the project's styles (viz/blueprint.py).
BORDER = (223, 223, 223)
TRUE_GREEN = (44, 160, 44)


def quiet_rerun_env(home: Path) -> dict[str, str]:
    """The environment of a Rerun viewer with HOME at ``home``, whose usage data are off
    (``rerun analytics disable``, which writes the config file in the format it reads)."""
    import subprocess
    import sys

    env = dict(os.environ, HOME=str(home))
    home.mkdir(parents=True, exist_ok=True)
    rerun = Path(sys.executable).with_name("rerun")
    subprocess.run([str(rerun), "analytics", "disable"], env=env, check=True,
                   capture_output=True, timeout=120)
    return env


def missing() -> str | None:
    """Why the browser cannot start here (None: it can)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright is not installed (pip install playwright; it is in the dev extras)"
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is missing (apt-get install chromium; .ci/install-live-deps does it)"
    return None


def wrapper(tmp: Path, prefix: list[str]) -> Path:
    """A chromium that runs under ``prefix`` (e.g. nsenter into a network namespace)."""
    exe = tmp / "chromium-wrapped"
    exe.write_text("#!/bin/sh\nexec " + " ".join(prefix) + f' {CHROMIUM} "$@"\n')
    exe.chmod(0o755)
    return exe


@contextmanager
def page(executable: Path | None = None, log: Callable[[str], None] = print) -> Iterator[Any]:
    """A new page in headless Chromium that can reach 127.0.0.1 only."""
    from playwright.sync_api import sync_playwright

    blocked: list[str] = []

    def route(r: Any) -> None:
        if r.request.url.startswith(LOOPBACK):
            r.continue_()
        else:
            blocked.append(r.request.url)
            r.abort()

    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=str(executable or CHROMIUM), args=ARGS, headless=True
        )
        try:
            pg = b.new_page(viewport=VIEWPORT)
            pg.route("**/*", route)
            pg.blocked = blocked  # type: ignore[attr-defined]
            yield pg
        finally:
            if blocked:
                log(f"browser: blocked {len(blocked)} requests off the machine, e.g. {blocked[0]}")
            b.close()


def screenshot(pg: Any, timeout_s: float = 120.0) -> np.ndarray:
    """The page as an RGB array (a frame of a software-rendered WebGL page can take tens of
    seconds on a loaded machine, hence the timeout)."""
    from PIL import Image

    png = pg.screenshot(timeout=timeout_s * 1000)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


ARTIFACTS = Path(__file__).resolve().parents[1] / "runs" / "test-artifacts"


def save_png(a: np.ndarray, path: Path) -> Path:
    """Save the screenshot at ``path`` and a copy in ``runs/test-artifacts/`` (the run
    folders of pytest's tmp_path do not outlive a few later runs); the copy's path."""
    from PIL import Image

    img = Image.fromarray(a.astype(np.uint8))
    img.save(path)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    copy = ARTIFACTS / f"{path.parent.name}-{path.name}"
    img.save(copy)
    return copy


def _runs(row: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate(([0], row.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True) if e - s >= min_len]


@dataclass(frozen=True)
class Box:
    """A rectangle of the screenshot, in pixels."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def w(self) -> int:
        return self.x1 - self.x0

    @property
    def h(self) -> int:
        return self.y1 - self.y0


@dataclass(frozen=True)
class Layout:
    """What a screenshot of the viewer shows of the project's blueprint."""

    series_column: Box | None  # the right-hand column of stacked time-series views
    series_views: int  # how many views are stacked in it
    world: Box | None  # the 2D view left of it (above the packet log)
    trajectory: Box | None  # the bounding box of the true trajectory's points in it
    trajectory_px: int  # how many pixels of the trajectory's colour are in it

    def problems(self, trajectory: bool = True) -> list[str]:
        """What is not as the blueprint lays it out (empty: all is); ``trajectory``: the
        trajectory must be drawn too, with its history."""
        out = []
        if self.series_column is None or self.series_views < 6:
            out.append(f"no column of 6 stacked time-series views (found {self.series_views})")
        if self.world is None:
            out.append("no world view left of the time series")
        elif not trajectory:
            pass
        elif self.trajectory is None or self.trajectory_px < 150:
            out.append(f"no trajectory drawn in the world view ({self.trajectory_px} px)")
        elif self.trajectory.w < 0.4 * self.world.w or self.trajectory.h < 0.4 * self.world.h:
            out.append(
                f"the trajectory covers {self.trajectory.w}x{self.trajectory.h} px of the "
                f"{self.world.w}x{self.world.h} px world view: no history drawn"
            )
        return out


def find_layout(a: np.ndarray) -> Layout:
    """The blueprint's views in a screenshot: the stacked time-series column (rows of view
    borders that share their x extent), the world view left of it, and the true trajectory
    (the points of its colour in the world view)."""
    h, w, _ = a.shape
    border = np.all(a == BORDER, axis=2)
    by_extent: dict[tuple[int, int], list[int]] = {}
    for y in range(h):
        for s, e in _runs(border[y], int(0.12 * w)):
            # borders of one column end within a pixel or two of each other
            key = next((k for k in by_extent if abs(k[0] - s) <= 3 and abs(k[1] - e) <= 3), (s, e))
            by_extent.setdefault(key, []).append(y)
    column, ys = None, []
    for (s, e), rows in by_extent.items():
        # a stack of views: the borders between them, at least 5, spaced like views
        rows = [y for i, y in enumerate(rows) if i == 0 or y - rows[i - 1] > 20]
        if len(rows) > len(ys) and s > 0.25 * w:
            column, ys = (s, e), rows
    if column is None or len(ys) < 2:
        return Layout(None, 0, None, None, 0)
    pitch = int(np.median(np.diff(ys)))
    series = Box(column[0], ys[0] - pitch, column[1], ys[-1] + pitch)
    # The world view: the columns left of the series column, down to the first long border
    # below its top (the packet log's top).
    left = [(s, e) for (s, e) in by_extent if e <= column[0] + 4 and e - s > 0.1 * w]
    world = None
    if left:
        s, e = max(left, key=lambda se: se[1] - se[0])
        below = sorted(y for y in by_extent[(s, e)] if y > series.y0 + 0.3 * series.h)
        world = Box(s, series.y0 + 30, e, below[0] if below else series.y1)
    trajectory, n = None, 0
    if world is not None:
        sub = a[world.y0 : world.y1, world.x0 : world.x1]
        green = np.all(np.abs(sub - TRUE_GREEN) <= 30, axis=2)
        n = int(green.sum())
        if n:
            yy, xx = np.nonzero(green)
            trajectory = Box(
                world.x0 + int(xx.min()),
                world.y0 + int(yy.min()),
                world.x0 + int(xx.max()) + 1,
                world.y0 + int(yy.max()) + 1,
            )
    return Layout(series, len(ys) + 1, world, trajectory, n)


def wait_for_layout(
    pg: Any, timeout_s: float, log: Callable[[str], None] = print, trajectory: bool = True
) -> tuple[np.ndarray, Layout, float]:
    """Screenshot the page until the layout has no problem (or the time is up); the last
    screenshot, its layout and the seconds it took."""
    t0 = time.monotonic()
    while True:
        a = screenshot(pg)
        lay = find_layout(a)
        dt = time.monotonic() - t0
        if not lay.problems(trajectory) or dt > timeout_s:
            return a, lay, dt
        log(f"browser: {dt:.0f} s: {'; '.join(lay.problems(trajectory))}")
        time.sleep(3)


def which_chromium() -> str | None:
    """The chromium on PATH (for messages)."""
    return shutil.which("chromium")
