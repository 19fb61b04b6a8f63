"""soak.csv streamed row by row and ``soak --resume`` (issue 19, item 1), in this process.

The cluster itself (a real scheduler, workers, kill -9) is in test_dask.py; here the
file: what an interrupted sweep leaves, what a resume accepts and what it refuses.
"""

from __future__ import annotations

import csv
import json
import shutil

import pytest

from wsn_ugv.app import batch
from wsn_ugv.app.cli import main
from wsn_ugv.app.soak import grid, resume

GRID = ["--axis", "loss=0.1,0.3", "--axis", "timing.N=4,5", "--seeds", "2"]  # 8 runs


def _soak(out, *extra):
    return main(["soak", *GRID, "--jobs", "1", "--out", str(out), "--quiet", *extra])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep run once without interruption."""
    out = tmp_path_factory.mktemp("ref") / "soak"
    assert _soak(out) == 0
    return out


def _json(out):
    s = json.loads((out / "soak.json").read_text())
    s.pop("time_s")
    return s


def _rows(path):
    return list(csv.reader(open(path, newline="")))


@pytest.fixture
def count_runs(monkeypatch):
    """The runs this process executes (the jobs reach batch.run_summary by name)."""
    calls = []
    real = batch.run_summary

    def counted(job):
        calls.append(job[2:])
        return real(job)

    monkeypatch.setattr(batch, "run_summary", counted)
    return calls


def test_an_interrupted_sweep_keeps_whole_rows_and_resume_finishes_it_the_same(
        tmp_path, reference, monkeypatch, capsys):
    """Ctrl-C after three runs: exit 130, soak.csv holds the header and exactly those
    three rows, the message gives the command that continues; --resume runs the five
    others only and ends with the bytes of the uninterrupted sweep's soak.csv and the
    same soak.json."""
    out = tmp_path / "soak"
    real = batch.run_summary
    calls = []

    def interrupted(job):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(job)
        return real(job)

    monkeypatch.setattr(batch, "run_summary", interrupted)
    assert _soak(out) == 130
    err = capsys.readouterr().err
    assert "3 of 8 runs are in" in err and "--resume" in err
    rows = _rows(out / "soak.csv")
    assert rows[0] == grid.csv_header([grid.Axis("loss", ()), grid.Axis("timing.N", ())])
    assert len(rows) == 4 and all(len(r) == len(rows[0]) for r in rows)
    assert (out / "soak.csv").read_bytes().endswith(b"\n")
    assert not (out / "soak.json").exists()  # the reports wait for the whole grid

    resumed = []
    monkeypatch.setattr(batch, "run_summary", lambda job: (resumed.append(job), real(job))[1])
    assert _soak(out, "--resume") == 0
    assert "resuming" in capsys.readouterr().err
    assert len(resumed) == 5 and not {j[2:] for j in resumed} & {j[2:] for j in calls}
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()
    assert _json(out) == _json(reference)


def _partial(reference, out, rows):
    """An interrupted sweep's folder: the reference's identity and some of its rows."""
    out.mkdir()
    shutil.copy(reference / "soak.sweep.json", out)
    lines = (reference / "soak.csv").read_text().splitlines(keepends=True)
    (out / "soak.csv").write_text(lines[0] + "".join(lines[i] for i in rows))
    return lines


def test_resume_drops_a_torn_last_line_and_runs_it_again(tmp_path, reference, count_runs,
                                                         capsys, monkeypatch):
    """Rows in another order than the grid (as they finished), then a line cut short by
    a crash: the torn run and the missing ones run, nothing else. The resumed rows start
    on a line of their own: interrupted again, the file is whole rows."""
    out = tmp_path / "soak"
    lines = _partial(reference, out, [5, 2, 7])
    with open(out / "soak.csv", "a") as f:
        f.write(lines[4][:30])  # no line end
    counted = batch.run_summary

    def once_then_stop(job):
        if count_runs:
            raise KeyboardInterrupt
        return counted(job)

    monkeypatch.setattr(batch, "run_summary", once_then_stop)
    assert _soak(out, "--resume") == 130
    assert "dropped a torn last line" in capsys.readouterr().err
    axes = [grid.parse_axis("loss=0.1,0.3"), grid.parse_axis("timing.N=4,5")]
    rows, whole, notes = resume.read_resume(out / "soak.csv", axes, 2)
    assert len(rows) == 4 and notes == []
    monkeypatch.setattr(batch, "run_summary", counted)
    assert _soak(out, "--resume") == 0
    assert len(count_runs) == 5  # rows 1, 3, 4 (the torn one), 6, 8
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()
    assert _json(out) == _json(reference)


def test_resume_of_a_finished_sweep_runs_nothing_and_rewrites_its_reports(
        tmp_path, reference, count_runs):
    out = tmp_path / "soak"
    shutil.copytree(reference, out)
    (out / "soak.json").unlink()
    assert _soak(out, "--resume") == 0
    assert count_runs == []
    assert _json(out) == _json(reference)


def test_without_resume_an_existing_soak_csv_is_not_overwritten(tmp_path, reference, capsys):
    out = tmp_path / "soak"
    _partial(reference, out, [1, 2])
    before = (out / "soak.csv").read_bytes()
    assert _soak(out) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--overwrite" in err
    assert (out / "soak.csv").read_bytes() == before


def test_overwrite_starts_the_sweep_anew_even_over_another_sweep(tmp_path, reference, capsys):
    """A script that re-runs a sweep into the same --out says so with --overwrite: the old
    rows (here of another seed count) go, and the new sweep is the uninterrupted one."""
    out = tmp_path / "soak"
    assert main(["soak", *GRID[:-1], "1", "--jobs", "1", "--out", str(out), "--quiet"]) == 0
    assert _soak(out, "--overwrite") == 0
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()
    assert _soak(out, "--overwrite", "--resume") == 2
    assert "give one" in capsys.readouterr().err


@pytest.mark.parametrize("change, words", [
    (["--seeds", "3"], ["the seeds per point", "there 2, here 3"]),
    (["--axis", "loss=0.1,0.4"], ["the axes", "loss=0.1,0.3", "loss=0.1,0.4"]),
    (["--scenario", "d"], ["the scenario"]),
    ("config", ["the configuration"]),
])
def test_resume_refuses_a_soak_csv_of_another_sweep(tmp_path, reference, change, words,
                                                    capsys, count_runs):
    out = tmp_path / "soak"
    _partial(reference, out, [1, 2])
    before = (out / "soak.csv").read_bytes()
    argv = ["soak", *GRID, "--jobs", "1", "--out", str(out), "--quiet", "--resume"]
    if change == "config":
        cfg = tmp_path / "c.toml"
        cfg.write_text("[network.sc]\neta = 0.016\n")
        argv += ["--config", str(cfg)]
    elif change[0] == "--axis":
        argv[argv.index("loss=0.1,0.3")] = change[1]
    else:
        argv += change
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "another sweep" in err and "choose another --out" in err
    for w in words:
        assert w in err, err
    assert (out / "soak.csv").read_bytes() == before and count_runs == []


def _cell(line, column, text):
    """A soak.csv line with one cell replaced (0: loss, 1: timing.N, 2: seed, 3: J1)."""
    fields = line.rstrip("\n").split(",")
    fields[column] = text
    return ",".join(fields) + "\n"


@pytest.mark.parametrize("edit, words", [
    (lambda ls: ls + [ls[1]], ["line 4 repeats the run of line 2", "loss=0.1", "seed=1"]),
    (lambda ls: ls + [_cell(ls[1], 0, "0.2")], ["line 4", "loss=0.2 is not on this sweep's"]),
    (lambda ls: ls + [_cell(ls[1], 1, "4.0")], ["line 4", "timing.N=4.0 is not on"]),
    (lambda ls: ls + [_cell(ls[1], 2, "9")], ["line 4", "seed '9' is not in 1..2"]),
    (lambda ls: ls + [_cell(ls[1], 2, "")], ["line 4", "seed '' is not in 1..2"]),
    (lambda ls: [ls[0], _cell(ls[1], 3, "86l.5")], ["line 2", "J1", "is not a number"]),
    (lambda ls: [ls[0], ls[1].rstrip("\n") + ",extra\n"], ["line 2", "fields, expected"]),
    (lambda ls: [ls[0].replace("J1,", "J_one,")] + ls[1:], ["its columns are"]),
    (lambda ls: [ls[0], ls[1].replace(",True,", ",yes,")], ["column completed", "'yes'"]),
])
def test_resume_refuses_a_hand_edited_row_naming_its_line(tmp_path, reference, edit, words,
                                                          capsys, count_runs):
    out = tmp_path / "soak"
    lines = _partial(reference, out, [1, 2])
    (out / "soak.csv").write_text("".join(edit(lines[:3])))
    before = (out / "soak.csv").read_bytes()
    assert _soak(out, "--resume") == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert (out / "soak.csv").read_bytes() == before and count_runs == []


def test_resume_refuses_a_soak_csv_with_no_identity_beside_it(tmp_path, reference, capsys):
    out = tmp_path / "soak"
    _partial(reference, out, [1])
    (out / "soak.sweep.json").unlink()
    assert _soak(out, "--resume") == 2
    assert "soak.sweep.json is missing" in capsys.readouterr().err


def test_resume_with_nothing_to_resume_runs_the_sweep(tmp_path, reference):
    """A retry loop may pass --resume from the start."""
    out = tmp_path / "soak"
    assert _soak(out, "--resume") == 0
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()


def test_the_rows_read_back_are_the_rows_written(reference):
    """Every cell of soak.csv reads back to the value written, bit for bit (floats in
    their shortest exact form): a resumed sweep aggregates the same numbers."""
    axes = [grid.parse_axis("loss=0.1,0.3"), grid.parse_axis("timing.N=4,5")]
    rows, whole, notes = resume.read_resume(reference / "soak.csv", axes, 2)
    assert notes == [] and whole == (reference / "soak.csv").stat().st_size
    header = grid.csv_header(axes)
    text = "".join(resume.csv_line(r, header) for r in rows.values())
    assert text.encode() == (reference / "soak.csv").read_bytes().split(b"\n", 1)[1]
    assert all(isinstance(r["timing.N"], int) and isinstance(r["completed"], bool)
               for r in rows.values())
