"""Fixtures shared across the suite: expensive runs made once, read by many tests."""

from __future__ import annotations

import os
from typing import Any

from common.blas import one_blas_thread

one_blas_thread()  # as every process of the project, before the tests import NumPy

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

from tests import locked  # noqa: E402

# Hypothesis's per-example deadline is a timed assert: on a loaded 2-core host an example
# took 480 ms against its 200 ms and failed a decoder test that was right. The wire
# codec's cost is measured where it belongs (benchmarks/bench_sim.py, fuzz_wire.py).
# Derandomized: the suite draws the same examples on every run and every machine, so a
# failure is reproduced by running the test again (the benchmarks explore further).
settings.register_profile("wsn-ugv", deadline=None, derandomize=True, print_blob=True)
settings.load_profile("wsn-ugv")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under ``pytest -n 3 --dist loadgroup`` (the parallel tier of make test): the tests
    reading the shared Table 1 run share one worker, so that the run is made once. The
    wall-clock tests never run beside others: `make test` runs them after the parallel
    tier, one at a time (``-p no:xdist -m wallclock``); a wall-clock test collected on an
    xdist worker is refused rather than run beside the rest of the suite."""
    on_worker = "PYTEST_XDIST_WORKER" in os.environ
    for item in items:
        if item.get_closest_marker("wallclock"):
            if on_worker:
                item.add_marker(pytest.mark.skip(
                    reason="a wall-clock test runs alone: pytest -p no:xdist -m wallclock "
                           "(make test runs that tier after the parallel one)"))
        elif "table1_runs" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("table1"))


ENABLE_LIVE = ("make live-deps (as root: Debian's docker.io, docker-compose, debootstrap, "
               "chromium, stress-ng)")


@pytest.fixture
def live_note(request: pytest.FixtureRequest):
    """Say how a live test ran when it could not run in full (a fallback, a skip): the
    line reaches the end of the run, under "live tests", with the command that enables
    the full test, even with -q and across xdist workers."""

    def note(text: str) -> None:
        request.node.user_properties.append(("live_note", f"{text}; enable: {ENABLE_LIVE}"))

    return note


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    lines = []
    for reports in terminalreporter.stats.values():
        for rep in reports:
            for key, text in getattr(rep, "user_properties", ()):
                if key == "live_note" and getattr(rep, "when", "call") in ("call", "setup"):
                    lines.append(f"{rep.nodeid}: {text}")
    if lines:
        terminalreporter.section("live tests not run in full")
        for ln in dict.fromkeys(lines):
            terminalreporter.write_line(ln)


@pytest.fixture(scope="session")
def table1_runs() -> dict[str, list[dict[str, Any]]]:
    """The per-run summaries behind ``wsn-ugv table1 --runs 20``: every scenario, seeds
    1-20, made once for every test that only reads them."""
    from wsn_ugv.app.table1 import run_grid

    print(f"\n{locked.describe()}")
    return run_grid(None, 20, jobs=2)
