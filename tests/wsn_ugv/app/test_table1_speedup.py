"""docs/table1.json regenerated after the virtual-time speed-up (issue 19) moved no index.

The faster arithmetic (stacked prediction maps, one product for the controller's two maps)
sums in another order, which changes the last bits; the file was regenerated in the same
commit on the condition that no number of Table 1 moves by more than 1e-9 relative. The
table as it was before is kept in tests/data/table1_before_speedup.json.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[3]
RTOL = 1e-9


def moved(now: Any, before: Any, rtol: float = RTOL, where: str = "") -> list[str]:
    """Every place where two tables differ by more than rtol relative, or in shape."""
    if isinstance(before, dict):
        if not isinstance(now, dict) or set(now) != set(before):
            return [f"{where}: keys {sorted(now) if isinstance(now, dict) else now!r} "
                    f"!= {sorted(before)}"]
        return [m for k in before for m in moved(now[k], before[k], rtol, f"{where}/{k}")]
    if isinstance(before, list):
        if not isinstance(now, list) or len(now) != len(before):
            return [f"{where}: {now!r} != {before!r}"]
        return [m for i, (a, b) in enumerate(zip(now, before, strict=True))
                for m in moved(a, b, rtol, f"{where}[{i}]")]
    if isinstance(before, float) and not isinstance(now, bool) and isinstance(now, (int, float)):
        if math.isclose(now, before, rel_tol=rtol, abs_tol=0.0) or now == before:
            return []
        return [f"{where}: {now!r} != {before!r} (rel {abs(now - before) / abs(before):.2e})"]
    return [] if now == before else [f"{where}: {now!r} != {before!r}"]


def test_the_regenerated_table_is_the_previous_one_within_1e_9():
    now = json.loads((ROOT / "docs" / "table1.json").read_text())
    before = json.loads((ROOT / "tests" / "data" / "table1_before_speedup.json").read_text())
    assert (now["runs"], now["seeds"]) == (before["runs"], before["seeds"])
    diff = moved(now["scenarios"], before["scenarios"])
    assert not diff, "\n".join(diff[:20])


def test_the_comparison_sees_a_move_past_1e_9_and_a_changed_count():
    before = {"e": {"J1": {"mean": 861.5, "lo": 850.0, "n": 20}, "completed": 1.0}}
    nudged = {"e": {"J1": {"mean": 861.5 * (1 + 3e-12), "lo": 850.0, "n": 20}, "completed": 1.0}}
    assert not moved(nudged, before)
    far = {"e": {"J1": {"mean": 861.5 * (1 + 2e-9), "lo": 850.0, "n": 20}, "completed": 1.0}}
    (msg,) = moved(far, before)
    assert msg.startswith("/e/J1/mean: ") and msg.endswith("(rel 2.00e-09)"), msg
    assert moved({"e": {"J1": {"mean": 861.5, "lo": 850.0, "n": 19}, "completed": 1.0}}, before)
    assert moved({"e": {"J1": {"mean": 861.5, "lo": 850.0, "n": 20}}}, before)
    assert moved({"e": {"J1": {"mean": None, "lo": 850.0, "n": 20}, "completed": 1.0}}, before)
