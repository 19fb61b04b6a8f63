"""A saved demo in the Rerun web viewer, in a real browser, served as the README says.

The demo saves one .rrd per process; ``rerun --serve-web`` serves them on 127.0.0.1 and
headless Chromium (Debian's, driven by Playwright) opens the viewer. The test waits in real
time until the viewer shows the project's blueprint with the trajectory drawn, and keeps the
screenshot in the run folder (``viewer.png``). Skipped, with the reason, where Playwright or
the browser is missing (``.ci/install-live-deps`` installs the browser).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests import browser
from tests.ports import free_ports

pytestmark = pytest.mark.wallclock


def wait_listening(port: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.3)
    raise AssertionError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


def test_browser_shows_the_blueprint_and_the_trajectory(tmp_path, udp_demo, live_note):
    why = browser.missing()
    if why:
        live_note(f"skipped: {why}")
        pytest.skip(f"{why}; enable: make live-deps (as root)")
    # The saved demo run the other live-view tests read (scenario e, Rerun saved).
    run = udp_demo.run
    assert udp_demo.rc == 0, udp_demo.log
    files = sorted(run.glob("*.rrd"))
    assert {f.name for f in files} == {"sensor.rrd", "base.rrd", "netem.rrd", "demo.rrd"}
    # README, "The live view in Rerun": serve the saved run and open it in a browser.
    grpc, web = free_ports(2)
    rerun = Path(sys.executable).with_name("rerun")
    srv = subprocess.Popen(
        [str(rerun), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
         "--web-viewer-port", str(web), *map(str, files)],
        stdout=subprocess.DEVNULL, stderr=open(tmp_path / "rerun.log", "w"),
        env=browser.quiet_rerun_env(tmp_path / "home"),
        start_new_session=True,  # `rerun` is a Python launcher of the real binary: stop both
    )
    try:
        wait_listening(web, 60)
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        with browser.page() as pg:
            pg.goto(url)
            a, lay, dt = browser.wait_for_layout(pg, 240)
    finally:
        os.killpg(srv.pid, signal.SIGTERM)
        srv.wait(timeout=10)
    shot = run / "viewer.png"
    copy = browser.save_png(a, shot)
    print(f"browser: viewer screenshot {shot} ({copy}) after {dt:.0f} s: {lay}")
    assert not lay.problems(), f"{shot}: {lay.problems()}"
