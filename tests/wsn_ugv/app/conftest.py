"""Demo runs shared by the tests that only read their outputs (one run each per session).

A demo is 25 s of wall clock; the agreement test, the live-view checks and the browser
test all read the same UDP run (e), and the Zenoh test the Zenoh run (e_half).
"""

from __future__ import annotations

import pytest

from tests.demos import CENTRAL_SEED, DemoRun, run_demo


@pytest.fixture(scope="session")
def udp_demo(tmp_path_factory) -> DemoRun:
    """Scenario e, seed 6, over UDP through the proxy, with the Rerun recordings saved."""
    return run_demo(tmp_path_factory.mktemp("demo-udp"), "--scenario", "e", "--seed",
                    str(CENTRAL_SEED), port_base=47400)


@pytest.fixture(scope="session")
def zenoh_demo(tmp_path_factory) -> DemoRun:
    """Scenario e_half (the silent_kf plug-in), seed 1, over Zenoh (peer to peer on
    loopback), Rerun off: one run checks both the second transport and the second
    estimator on the wall clock (e over UDP is ``udp_demo``)."""
    return run_demo(tmp_path_factory.mktemp("demo-zenoh"), "--scenario", "e_half", "--seed",
                    "1", "--transport", "zenoh", "--rerun", "off", port_base=47460)
