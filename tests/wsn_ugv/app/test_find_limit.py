"""`wsn-ugv soak --find-limit KEY` (issue 18): expanding then bisecting finds a known limit
within its tolerance, with a bracket that holds it; the CLI writes its two outputs and
names bad input."""

from __future__ import annotations

import json

import pytest

from common.config import ConfigError
from wsn_ugv.app import batch
from wsn_ugv.app import find_limit as fl
from wsn_ugv.app.cli import main
from wsn_ugv.app.soak import limits


def synthetic(limit_j1=None, limit_completion=None, calls=None):
    """A point whose J1_true doubles the first point's past ``limit_j1`` and whose
    completion drops to 90 % past ``limit_completion``."""
    def point(v):
        if calls is not None:
            calls.append(v)
        if v > 1.0:
            raise ConfigError(f"value {v} out of range")
        j1 = 100.0 + (150.0 if limit_j1 is not None and v > limit_j1 else 0.0) + 10 * v
        done = 0.9 if limit_completion is not None and v > limit_completion else 1.0
        return {"completed": done, "indexes": {"J1_true": {"mean": j1}}}
    return point


@pytest.mark.parametrize("limit", [0.137, 0.5, 0.61, 0.93])
def test_the_limit_found_brackets_the_known_one(limit):
    res = fl.search(synthetic(limit_j1=limit), limits.passes, 0.0, 0.1, None, 0.01)
    lo, hi = res["bracket"]
    assert res["found"] and res["limit"] == hi
    assert lo <= limit < hi and hi - lo <= 0.01
    assert [p["passes"] for p in res["points"]][0] is True


def test_completion_fails_as_well_as_j1():
    res = fl.search(synthetic(limit_completion=0.42), limits.passes, 0.0, 0.1, None, 0.005)
    lo, hi = res["bracket"]
    assert lo <= 0.42 < hi and hi - lo <= 0.005


def test_the_search_expands_geometrically_then_bisects():
    calls = []
    fl.search(synthetic(limit_j1=0.61, calls=calls), limits.passes, 0.0, 0.1, None, 0.05)
    assert calls[:5] == [0.0, 0.1, 0.3, 0.7, 0.5]  # steps 0.1, 0.2, 0.4; then the midpoint


def test_no_limit_up_to_upper_or_the_end_of_the_valid_range():
    res = fl.search(synthetic(), limits.passes, 0.0, 0.1, 0.8, 0.01)
    assert not res["found"] and res["bracket"] == [0.8, None]
    # 0.0, 0.3, 0.9, then 2.1: invalid; the bisection finds the end of the valid range.
    res = fl.search(synthetic(), limits.passes, 0.0, 0.3, None, 0.01)
    lo, _ = res["bracket"]
    assert not res["found"] and 0.99 <= lo <= 1.0 and "not a valid" in res["note"]


def test_a_failing_first_point_is_its_own_limit():
    res = fl.search(lambda v: {"completed": 0.5, "indexes": {"J1_true": {"mean": 1.0}}},
                    limits.passes, 0.0, 0.1, None, 0.01)
    assert res["found"] and res["bracket"] == [None, 0.0]


def test_an_integer_axis_stays_integer():
    def point(v):
        assert isinstance(v, int)
        return {"completed": 1.0 if v <= 13 else 0.5, "indexes": {"J1_true": {"mean": 1.0}}}

    res = fl.search(point, limits.passes, 2, 1, None, 1, integer=True)
    assert res["bracket"] == [13, 14]


def test_find_limit_cli_writes_json_and_md(tmp_path, monkeypatch, capsys):
    """The command on loss, with the runs replaced by the synthetic law (limit 0.55):
    every point gets the same seeds and soak's overrides; find_limit.json and .md."""
    seen = []

    def fake_run_jobs(config, scenario, jobs, workers=None, progress=None, backend=None,
                      scheduler=None):
        over = jobs[0][0]
        seen.append((scenario, over, [s for _, s in jobs]))
        v = over["network.sc.loss"]
        assert over["network.ca.loss"] == v
        return [{"completed": True, "J1_true": 100.0 + (500.0 if v > 0.55 else 0.0),
                 "J1": 1.0, "J2": 1.0, "J3": 22.0, "J4": 25.0, "J2_true": 1.0,
                 "max_path_error_m": 0.01, "late_fraction": 0.0} for _ in jobs]

    monkeypatch.setattr(batch, "run_jobs", fake_run_jobs)
    out = tmp_path / "o"
    rc = main(["soak", "--scenario", "e", "--find-limit", "loss", "--seeds", "3",
               "--tol", "0.02", "--out", str(out), "--quiet"])
    assert rc == 0
    res = json.loads((out / "find_limit.json").read_text())
    lo, hi = res["bracket"]
    assert lo <= 0.55 < hi and hi - lo <= 0.02 and res["limit"] == hi
    assert res["start"] == 0.1  # e's own sensor-to-controller loss
    assert all(s == "e" and seeds == [1, 2, 3] for s, _, seeds in seen)
    md = (out / "find_limit.md").read_text()
    assert f"Limit of `loss`: {hi}" in md
    assert md in capsys.readouterr().out


def test_the_first_point_is_the_scenarios_own_value():
    from common.config import load_config

    cfg = load_config()
    assert fl.start_value(cfg, "e", "delay_mean") == pytest.approx(0.04)  # eta + phi of sc
    assert fl.start_value(cfg, "e", "loss") == 0.1
    assert fl.start_value(cfg, "e", "trigger.max_silent") == 3
    assert fl.start_value(cfg, "b", "timing.N") == 1  # the scenario's override
    for key in ("delay_mean", "loss"):
        assert key in fl.DEFAULTS  # a step and an upper end of their own


@pytest.mark.parametrize("argv, words", [
    (["--find-limit", "network.sc.lose"], ["network.sc.lose", "unknown"]),
    (["--find-limit", "packet.dry_policy"], ["packet.dry_policy", "not a number"]),
    (["--find-limit", "loss", "--axis", "loss=0.1,0.2"], ["--axis"]),
    (["--find-limit", "loss", "--from", "x"], ["--from"]),
    (["--find-limit", "loss", "--from", "1.5"], ["1.5", "--upper"]),
    (["--find-limit", "loss", "--from", "1.5", "--upper", "2"], ["1.5", "not valid"]),
    (["--find-limit", "loss", "--step", "0"], ["--step"]),
    (["--find-limit", "loss", "--upper", "0.05"], ["--upper"]),
    (["--find-limit", "trigger.delta_s"], ["--step"]),
    (["--find-limit", "loss", "--seeds", "0"], ["--seeds"]),
    (["--find-limit", "loss", "--scenario", "zz"], ["zz"]),
])
def test_bad_input_is_a_clear_error_and_writes_nothing(argv, words, tmp_path, capsys,
                                                        monkeypatch):
    monkeypatch.setattr(batch, "run_jobs", lambda *a, **k: pytest.fail("ran"))
    out = tmp_path / "o"
    assert main(["soak", "--out", str(out), "--quiet", *argv]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert not out.exists()
