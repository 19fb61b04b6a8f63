"""Per-step and per-packet traces of a run, as CSV, so any run can be explained afterwards.

Files written into the run folder:

* ``sensor_slots.csv``  -- every fast slot at the actuator: the action played, which
  packet (kp) and entry, whether the buffer was dry, the true wheel speeds, the
  disturbance and the true pose; ``now_ns - t_ns`` is the actuation lateness;
* ``sensor_samples.csv`` -- every sensing instant kNT: y_k and whether the trigger sent it;
* ``base_steps.csv``    -- every measurement the base station processed: m, y-hat,
  d-hat, odometry pose, Pure Pursuit target and references, the first action, sent;
* ``odometry.csv``      -- the base station's final odometry pose at every sample k;
* ``netem_sc.csv`` / ``netem_ca.csv`` -- the per-packet network trace
  (``direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate``).
"""

from __future__ import annotations

import csv
from dataclasses import fields
from pathlib import Path
from typing import Any

from common.events import SampleTaken, SlotPlayed, StationStep
from netem.shell.trace import write_trace_csv
from wsn_io.files import flatten


def write_records(path: Path, records: list[Any], cls: type) -> None:
    """A list of dataclass records as CSV (a header even when empty)."""
    rows = [flatten(r) for r in records]
    if rows:
        header = list(rows[0])
    else:
        skip = getattr(cls, "CSV_SKIP", ())
        header = [f.name for f in fields(cls) if f.name not in skip]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header)
        w.writeheader()
        w.writerows(rows)


def write_run_traces(result: Any, folder: str | Path) -> Path:
    """The CSV traces of a virtual-time run into ``folder`` (the same files as the processes),
    from what its cores reported (``result.records``, :class:`wsn_ugv.app.sim.RunRecords`)."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    rec = result.records
    write_records(d / "sensor_slots.csv", list(rec.slots), SlotPlayed)
    write_records(d / "sensor_samples.csv", list(rec.samples), SampleTaken)
    write_records(d / "base_steps.csv", list(rec.steps), StationStep)
    with open(d / "odometry.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["k", "x", "y", "theta"])
        for k in sorted(rec.odometry):
            w.writerow([k, *rec.odometry[k]])
    if result.links is not None:
        for link in result.links:
            write_trace_csv(d / f"netem_{link.direction}.csv", link.records)
    return d
