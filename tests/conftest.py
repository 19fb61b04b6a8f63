"""Fixtures shared across the suite: expensive runs made once, read by many tests."""

from __future__ import annotations

from typing import Any

import pytest

from tests import locked


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under ``pytest -n 2 --dist loadgroup`` (make test): the wall-clock tests run one after
    the other on one worker, never two at once (each measures the host beside itself, and
    a second demo would be part of the noise it measures); the tests reading the shared
    Table 1 run share one worker, so that the run is made once."""
    for item in items:
        if item.get_closest_marker("wallclock"):
            item.add_marker(pytest.mark.xdist_group("wallclock"))
        elif "table1_runs" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("table1"))


@pytest.fixture(scope="session")
def table1_runs() -> dict[str, list[dict[str, Any]]]:
    """The per-run summaries behind ``wsn-ugv table1 --runs 20``: every scenario, seeds
    1-20, made once for every test that only reads them."""
    from wsn_ugv.app.cli import run_grid

    print(f"\n{locked.describe()}")
    return run_grid(None, 20, jobs=2)
