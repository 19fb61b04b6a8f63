"""wsn_ugv/app/agreement.py on run folders written from virtual runs (no wall clock).

A virtual run written in the demo's trace format agrees with itself exactly; one whose
control packet reaches the robot a slot late diverges, and the comparison explains it by
that packet, whether the late slot shows in its stamp or only in its read time (a loaded
kernel stamps a datagram before it queues it to the socket); with the read time missing
from the trace, the same run is unexplained: the crossing kind issue 23 found undetected.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from common.config import load_config, resolve_scenario
from common.system import build_system
from wsn_io.files import flatten
from wsn_ugv.app import agreement
from wsn_ugv.app.sim import RunResult, VirtualRunner
from wsn_ugv.app.summary import TABLE1_FIGURES

SEED = 6
# Scenario e, seed 6: control packet 4 (answering sample 11) reaches the robot 15.5 ms
# before slot 23; 20 ms later it plays from slot 24.
LATE_SEQ, LATE_NS, LATE_SLOT = 4, 20_000_000, 23


def _write(path: Path, rows: list[dict], fields: list[str] | None = None) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields or list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _run(late_ns: int = 0) -> RunResult:
    """The virtual run of e/SEED; control packet LATE_SEQ reaches the robot ``late_ns`` late."""
    vr = VirtualRunner(build_system(resolve_scenario(load_config(), "e")), SEED)
    if late_ns:
        vr.ca_link = agreement._JitteredLink(vr.ca_link,
                                             lambda s: late_ns if s == LATE_SEQ else 0)
    return vr.run()


@pytest.fixture(scope="module")
def virtual() -> RunResult:
    return _run()


@pytest.fixture(scope="module")
def late() -> RunResult:
    return _run(LATE_NS)


def _folder(out: Path, r: RunResult, late_ns: int = 0, stamp_late: bool = True,
            read_column: bool = True) -> Path:
    """The run ``r`` in the demo's trace format, its packet LATE_SEQ ``late_ns`` late (its
    stamp too, or only its read time)."""
    out.mkdir()
    _write(out / "sensor_slots.csv", [flatten(s) for s in r.records.slots])
    _write(out / "sensor_samples.csv", [flatten(s) for s in r.records.samples])
    _write(out / "base_steps.csv", [flatten(s) for s in r.records.steps])
    _write(out / "base_sends.csv", [{"t_ns": st.t_ns} for st in r.records.steps if st.sent])
    net = [{"direction": d, "seq": x.seq, "t_in_ns": x.t_in_ns, "t_out_ns": x.t_out_ns or "",
            "delay_ns": "" if x.delay_ns is None else x.delay_ns, "dropped": int(x.dropped),
            "duplicate": int(x.duplicate)} for d, link in zip(("sc", "ca"), r.links,
                                                                strict=True)
           for x in link.records]
    _write(out / "netem.csv", net)
    sent = [st.k for st in r.records.steps if st.sent]
    ca = [x for x in r.links[1].records if not x.duplicate]
    rows = []
    for k, x in zip(sent, ca, strict=False):
        if x.dropped:
            continue
        # The link's own records keep the sampled release; the jitter is on top of it.
        read = x.t_out_ns + (late_ns if x.seq == LATE_SEQ else 0)
        stamp = read if stamp_late or x.seq != LATE_SEQ else read - late_ns
        row = {"t_ns": stamp, "k": k, "seq": x.seq}
        if read_column:
            row["read_ns"] = read
        rows.append(row)
    _write(out / "sensor_receipts.csv", rows)
    return out


def test_a_virtual_run_agrees_with_itself_exactly(tmp_path, virtual):
    a = agreement.compare(_folder(tmp_path / "run", virtual), "e", SEED, virtual)
    assert not a.schedule_mismatches and min(a.compared.values()) > 30
    assert a.first_divergent_slot is None and a.crossings == [] and a.explained
    assert a.base_divergence is None
    for leg in ("sc", "ca"):
        assert a.excess_ms[leg].size > 30 and abs(a.excess_ms[leg]).max() < 1e-6


@pytest.mark.parametrize("stamp_late", [True, False], ids=["stamped-late", "read-late"])
def test_a_packet_taken_a_slot_late_explains_the_divergence(tmp_path, virtual, late,
                                                           stamp_late):
    a = agreement.compare(_folder(tmp_path / "run", late, LATE_NS, stamp_late), "e", SEED,
                          virtual)
    assert not a.schedule_mismatches  # the same draws: only the timing moved
    assert a.first_divergent_slot == LATE_SLOT
    first = a.crossings[0]
    assert (first["dir"], first["k"], first["slot"]) == ("ca", 11, LATE_SLOT)
    assert a.explained, a.describe()


def test_without_the_read_time_a_late_read_is_unexplained(tmp_path, virtual, late):
    """The trace before issue 23 (stamps only): the divergence has no crossing to explain
    it, as in the failed run of the issue, and the comparison says so."""
    run = _folder(tmp_path / "run", late, LATE_NS, stamp_late=False, read_column=False)
    a = agreement.compare(run, "e", SEED, virtual)
    assert a.first_divergent_slot == LATE_SLOT
    assert not [c for c in a.crossings if c["slot"] <= LATE_SLOT]
    assert not a.explained


def test_the_indexes_with_no_divergence_equal_the_virtual_run(tmp_path, virtual):
    run = _folder(tmp_path / "run", virtual)
    a = agreement.compare(run, "e", SEED, virtual)
    _, idx = agreement.index_report(run, "e", SEED, a.virtual, a)
    assert set(idx) == set(TABLE1_FIGURES)
    assert all(v["inside"] and v["lo"] is None for v in idx.values())
