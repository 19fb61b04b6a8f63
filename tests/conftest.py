"""Fixtures shared across the suite: expensive runs made once, read by many tests."""

from __future__ import annotations

from typing import Any

import pytest

from tests import locked


@pytest.fixture(scope="session")
def table1_runs() -> dict[str, list[dict[str, Any]]]:
    """The per-run summaries behind ``wsn-ugv table1 --runs 20``: every scenario, seeds
    1-20, made once for every test that only reads them."""
    from wsn_ugv.app.cli import run_grid

    print(f"\n{locked.describe()}")
    return run_grid(None, 20, jobs=2)
