"""`wsn-ugv table1 --runs 20` gives exactly docs/table1.json (the README's Table 1).

The virtual-time runs are bit-for-bit deterministic, so any change of these numbers is a
change of the control, the models or the indexes. A change made on purpose regenerates
docs/table1.json (``make table1``) and says why in its commit.
"""

from __future__ import annotations

import json
from pathlib import Path

from wsn_ugv.app.cli import table1

ROOT = Path(__file__).resolve().parents[3]


def _differences(got: dict, want: dict, where: str = "") -> list[str]:
    if isinstance(got, dict) and isinstance(want, dict):
        out = []
        for k in sorted(set(got) | set(want)):
            out += _differences(got.get(k), want.get(k), f"{where}.{k}" if where else k)
        return out
    return [] if got == want else [f"{where}: {got!r} != {want!r} (docs/table1.json)"]


def test_table1_runs_20_gives_docs_table1_json():
    want = json.loads((ROOT / "docs" / "table1.json").read_text())
    got = table1(None, 20, jobs=2)
    assert (got["runs"], got["seeds"]) == (want["runs"], want["seeds"]) == (20, [1, 20])
    diff = _differences(got["scenarios"], want["scenarios"])
    assert not diff, "\n".join(diff[:20])
