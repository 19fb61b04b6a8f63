from __future__ import annotations

import pytest

from common import plugins
from tests.plugins import fake


@pytest.fixture
def fakeplug(tmp_path, monkeypatch):
    """The fake distribution on sys.path, seen by the registry (its cache cleared)."""
    root = fake.make(tmp_path / "site")
    monkeypatch.syspath_prepend(str(root))
    plugins._entry_points.cache_clear()
    yield root
    monkeypatch.undo()
    plugins._entry_points.cache_clear()
