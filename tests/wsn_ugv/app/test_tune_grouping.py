"""`wsn-ugv tune`'s evaluation (wsn_ugv/app/tune.py) groups the runs of one flat batch back
to their candidates: with several candidates and several seeds, each candidate's figures are
the mean over its own runs on seeds 1..R (common random numbers), never a neighbour's.
batch's run_jobs is a stand-in that returns each job's own identity, in job order, as the
real one does."""

from __future__ import annotations

import pytest

from wsn_ugv.app import batch, tune


@pytest.fixture
def echo(monkeypatch):
    """run_jobs that answers each (overrides, seed) job with a summary naming it."""
    calls = []

    def fake(config, scenario, jobs, workers=None, progress=None, backend=None,
             scheduler=None):
        calls.append(list(jobs))
        return [{"x": o["x"], "seed": s, "J4": 10.0 * o["x"] + s, "J1_true": o["x"] - s,
                 "completed": s != 2 or o["x"] != 3.0} for o, s in jobs]

    monkeypatch.setattr(batch, "run_jobs", fake)
    return calls


def test_each_candidate_gets_its_own_runs_on_every_seed(echo):
    cands = [{"x": 1.0}, {"x": 2.0}, {"x": 3.0}]
    seeds = [1, 2, 3, 4]
    runs = tune.evaluate(None, "e", cands, seeds)
    assert len(echo) == 1 and len(echo[0]) == 12  # one flat batch
    assert len(runs) == 3
    for c, got in zip(cands, runs, strict=True):
        assert [(r["x"], r["seed"]) for r in got] == [(c["x"], s) for s in seeds]


def test_the_figures_of_a_candidate_are_the_mean_over_its_seeds(echo):
    cands = [{"x": 1.0}, {"x": 3.0}]
    runs = tune.evaluate(None, "e", cands, [1, 2, 3])
    figs = [tune.figures(r, ["J4", "J1_true"]) for r in runs]
    assert figs[0] == {"J4": 12.0, "J1_true": -1.0, "completed": 1.0}
    assert figs[1]["J4"] == 32.0 and figs[1]["J1_true"] == 1.0
    assert figs[1]["completed"] == pytest.approx(2 / 3)


def test_a_figure_missing_from_one_run_is_no_figure():
    runs = [{"J4": 1.0, "completed": True}, {"completed": False}]
    f = tune.figures(runs, ["J4"])
    assert f == {"J4": None, "completed": 0.5}
    assert tune.figures([], ["J4"]) == {"J4": None, "completed": None}
