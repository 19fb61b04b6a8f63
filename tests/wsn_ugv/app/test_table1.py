"""`wsn-ugv table1 --runs 20` gives docs/table1.json (the README's Table 1).

The virtual-time runs are bit-for-bit deterministic for one set of package versions, so
within requirements.lock any change of these numbers is a change of the control, the
models or the indexes; a change made on purpose regenerates docs/table1.json (``make
table1``) and says why in its commit. On the newest releases (``make test-latest``) a
reordered sum in numpy or scipy may move the last bits: there the table must stay within
1e-9 relative (``tests/locked.py``), and the log says which versions differ.
"""

from __future__ import annotations

import json
from pathlib import Path

from tests import locked
from wsn_ugv.app.table1 import aggregate

ROOT = Path(__file__).resolve().parents[3]


def test_table1_runs_20_gives_docs_table1_json(table1_runs):
    want = json.loads((ROOT / "docs" / "table1.json").read_text())
    got = aggregate(table1_runs, 20)
    assert (got["runs"], got["seeds"]) == (want["runs"], want["seeds"]) == (20, [1, 20])
    diff = locked.table_differences(got["scenarios"], want["scenarios"])
    assert not diff, locked.describe() + "\n" + "\n".join(diff[:20])


def test_the_comparison_is_exact_within_the_lock_and_close_outside():
    # A last-bit difference passes only outside the lock; a 1e-6 one never.
    a = {"e": {"J1": {"mean": 861.5}}}
    nudged = {"e": {"J1": {"mean": 861.5 * (1 + 2e-16)}}}
    moved = {"e": {"J1": {"mean": 861.5 * (1 + 1e-6)}}}
    assert locked.table_differences(nudged, a, rtol=0.0)
    assert not locked.table_differences(nudged, a, rtol=locked.LATEST_RTOL)
    assert locked.table_differences(moved, a, rtol=locked.LATEST_RTOL)
    assert locked.table_differences({"e": {"n": 20}}, {"e": {"n": 19}}, rtol=1.0)


def test_the_lock_pins_the_numerics_and_this_venv_is_checked_against_it():
    pins = locked.lock_pins()
    for name in ("numpy", "scipy", "control", "msgpack", "eclipse-zenoh", "rerun-sdk"):
        assert name in pins, name
    # The comparison's mode is decided by the installed versions, not assumed.
    assert locked.within_lock() == (locked.drift() == {} and locked.kernel_drift() == {})
