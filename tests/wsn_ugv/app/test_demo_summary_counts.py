"""The demo summary's safe-stop count from the run folder's traces (wsn_ugv/app/
demo_summary.py ``demo_timeline``, ``safe_stop_counts``), on traces written by the test: a
stop is a run of watchdog slots within one sensor boot, so a stop that the old boot ended in
and one the new boot starts with are two; a row cut short by a kill -9 is skipped."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from wsn_ugv.app.demo_summary import demo_timeline, safe_stop_counts

T = 0.1
T_NS = 100_000_000


def _slots(path: Path, safe: list[bool], t0_slot: int = 0, torn: bool = False) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["slot", "t_ns", "kp", "w_r", "w_l", "safe_stop"])
        for i, s in enumerate(safe):
            w.writerow([i, (t0_slot + i) * T_NS, i // 4, 1.0, 1.0, s])
        if torn:
            f.write(f"{len(safe)},{(t0_slot + len(safe)) * T_NS},3,1.")


def test_a_stop_on_each_side_of_a_reboot_counts_twice(tmp_path):
    _slots(tmp_path / "sensor_slots.boot0.csv", [False, False, True, True])
    _slots(tmp_path / "sensor_slots.csv", [True, True, True, False, False, True], 4,
           torn=True)
    (tmp_path / "base_steps.csv").write_text("k,t_ns\n0,0\n1,200000000\n2,4\n3")
    tl = demo_timeline(tmp_path, 2, 0, T)
    assert tl.boot.tolist() == [0] * 4 + [1] * 6  # the torn row is left out
    assert tl.meas_t.tolist() == [0.0, 4e-9, 0.2]
    stops, seconds = safe_stop_counts(tl)
    assert stops == 3
    assert seconds == pytest.approx(6 * T)


def test_no_slots_no_stops(tmp_path):
    _slots(tmp_path / "sensor_slots.csv", [])
    (tmp_path / "base_steps.csv").write_text("k,t_ns\n")
    assert safe_stop_counts(demo_timeline(tmp_path, 1, 0, T)) == (0, 0.0)
    _slots(tmp_path / "sensor_slots.csv", [True] * 5)
    assert safe_stop_counts(demo_timeline(tmp_path, 1, 0, T)) == (1, pytest.approx(0.5))
