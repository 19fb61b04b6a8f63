"""Demo runs shared by the tests that only read their outputs (one run each per session).

A demo is 25 s of wall clock; the agreement test, the live-view checks and the browser
test all read the same UDP run, and the Zenoh tests the same Zenoh run.
"""

from __future__ import annotations

import pytest

from tests.demos import CENTRAL_SEED, DemoRun, run_demo

# The wall-clock tests run in two xdist groups side by side (tests/conftest.py). These
# modules' processes measure no timing, yet under SCHED_FIFO (the default) their work held
# the CPUs from the other group's timing tests, whose probes could not see it (fresh-clone
# runs: a probe child stalled 575 ms, a timer's median 30.7 ms late): here they run under
# the normal policy.
NO_RT_MODULES = ("test_demo_faults", "test_restart_attack")


@pytest.fixture(autouse=True)
def _no_rt_where_timing_is_not_measured(request, monkeypatch):
    if request.module.__name__.rsplit(".", 1)[-1] in NO_RT_MODULES:
        from wsn_io.lifecycle import RT_PRIORITY_ENV

        monkeypatch.setenv(RT_PRIORITY_ENV, "off")


@pytest.fixture(scope="session")
def udp_demo(tmp_path_factory) -> DemoRun:
    """Scenario e, seed 6, over UDP through the proxy, with the Rerun recordings saved."""
    return run_demo(tmp_path_factory.mktemp("demo-udp"), "--scenario", "e", "--seed",
                    str(CENTRAL_SEED), port_base=47400)


@pytest.fixture(scope="session")
def zenoh_demo(tmp_path_factory) -> DemoRun:
    """The same run over Zenoh (peer to peer on loopback), Rerun off."""
    return run_demo(tmp_path_factory.mktemp("demo-zenoh"), "--scenario", "e", "--seed",
                    str(CENTRAL_SEED), "--transport", "zenoh", "--rerun", "off",
                    port_base=47460)
