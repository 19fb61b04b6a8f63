"""`wsn-ugv tune` (issue 18): the search finds a known front, the study survives Ctrl-C and
takes a second process, the --best preset is a config that runs, and bad input is named."""

from __future__ import annotations

import multiprocessing
import os
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest

from common.config import load_config, resolve_scenario
from wsn_ugv.app import tune
from wsn_ugv.app.cli import main

OBJS = [tune.Objective("f1"), tune.Objective("f2")]
SPACE = [tune.Param("x", 0.0, 1.0), tune.Param("y", 0.0, 1.0)]


@pytest.fixture
def db(tmp_path):
    """A SQLite URL for a study, in a tmpfs folder where there is one (/dev/shm): the same
    SQLite, without a disk's fsync per commit (seconds per test on a busy disk)."""
    shm = Path("/dev/shm")
    if not (shm.is_dir() and os.access(shm, os.W_OK)):
        yield f"sqlite:///{tmp_path}/t.db"
        return
    with tempfile.TemporaryDirectory(dir=shm, prefix="wsn-ugv-tune-") as d:
        yield f"sqlite:///{d}/t.db"


def toy(cands):
    """ZDT1-like: f1 = x, f2 = 1 - sqrt(x) + 2 y; the front is y = 0, f2 = 1 - sqrt(f1)."""
    return [{"f1": c["x"], "f2": 1.0 - np.sqrt(c["x"]) + 2.0 * c["y"], "completed": 1.0}
            for c in cands]


def _study(storage, trials, name="toy", evaluator=toy, sampler="nsga2", batch=4):
    return tune.run_study(None, "e", SPACE, OBJS, trials, [1], storage, name,
                          sampler=sampler, batch=batch, evaluator=evaluator)


@pytest.mark.parametrize("sampler", ["nsga2", "tpe"])
def test_a_small_budget_finds_the_known_front(sampler):
    # The sampler's search, in optuna's in-memory storage (the same trials as in a SQLite
    # file, 100x cheaper); the storage's own part is the resume, join and Ctrl-C tests'.
    study = _study(None, 80, sampler=sampler)
    pts = tune.study_points(study, 1.0)
    assert len(pts) == 80
    front = tune.pareto(pts, OBJS)
    f1 = np.array([p["values"][0] for p in front])
    f2 = np.array([p["values"][1] for p in front])
    gap = f2 - (1.0 - np.sqrt(f1))  # >= 0; 0 on the true front
    assert len(front) >= 5
    assert np.median(gap) < 0.1, gap
    assert f1.max() - f1.min() > 0.5  # it spans the front, not one end of it
    # Non-dominated among themselves, and sorted along the first objective.
    assert np.all(np.diff(f1) > 0) and np.all(np.diff(f2) < 0)


def test_pareto_and_best_point():
    pts = [{"number": i, "values": v, "figures": {"f1": v[0], "f2": v[1]}, "params": {}}
           for i, v in enumerate([[1, 5], [2, 3], [3, 4], [4, 1], [2, 3]])]
    assert [p["number"] for p in tune.pareto(pts, OBJS)] == [0, 1, 3]
    assert tune.best_point(pts, OBJS, [("f1", "<=", 2.5)])["number"] == 1
    assert tune.best_point(pts, OBJS, [("f2", "<=", 4)])["number"] == 1
    assert tune.best_point(pts, OBJS, [("f1", "<", 1)]) is None
    # Maximizing f2: (1, 5) dominates the others; (0.5, 2) is smaller on f1.
    pts.append({"number": 5, "values": [0.5, 2], "figures": {}, "params": {}})
    mx = [tune.Objective("f1"), tune.Objective("f2", maximize=True)]
    assert [p["number"] for p in tune.pareto(pts, mx)] == [5, 0]


def test_an_interrupted_study_resumes_where_it_stopped(db):
    storage = db
    calls = []

    def stops(cands):
        calls.append(len(cands))
        if len(calls) == 3:
            raise KeyboardInterrupt
        return toy(cands)

    with pytest.raises(KeyboardInterrupt):
        _study(storage, 20, evaluator=stops)
    import optuna

    study = optuna.load_study(study_name="toy", storage=storage)
    states = [t.state.name for t in study.trials]
    assert states.count("COMPLETE") == 8 and states.count("FAIL") == 4  # none left RUNNING
    study = _study(storage, 20)
    assert len(tune.study_points(study, 1.0)) == 20


@pytest.fixture
def default_sigint():
    """Python's own SIGINT handler (KeyboardInterrupt) for the test's duration, whatever
    disposition pytest inherited; the previous one back after."""
    import signal

    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.mark.parametrize("write", ["create_new_trial", "set_trial_state_values"])
def test_a_ctrl_c_inside_a_storage_write_leaves_no_trial_running(db, monkeypatch, write,
                                                                  default_sigint):
    """The window the process-group test found by chance: a SIGINT that lands inside
    optuna's ask() once the trial is in the storage but not yet in our hands, or inside a
    tell() once the state is written. It is held to the end of the write, then the
    trials of the batch not told are failed: none stays RUNNING, and the study resumes.

    The SIGINT is this process's own, so it must get Python's handler (KeyboardInterrupt),
    the one a terminal's process has: a pytest started with SIGINT ignored (``cmd &`` in a
    script, some CI runners) inherits SIG_IGN, and Python then installs no handler."""
    import os
    import signal

    import optuna

    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    from optuna.storages._cached_storage import _CachedStorage  # what ask() and tell() call

    storage = db
    calls = {"n": 0}
    real = getattr(_CachedStorage, write)

    def interrupted(self, *a, **kw):
        out = real(self, *a, **kw)
        calls["n"] += 1
        if calls["n"] == 6:
            os.kill(os.getpid(), signal.SIGINT)  # after the write, before its caller has it
        return out

    monkeypatch.setattr(_CachedStorage, write, interrupted)
    with pytest.raises(KeyboardInterrupt):
        _study(storage, 20)
    monkeypatch.setattr(_CachedStorage, write, real)
    assert calls["n"] >= 6
    states = [t.state.name for t in optuna.load_study(study_name="toy", storage=storage).trials]
    assert "RUNNING" not in states and states.count("COMPLETE") >= 4, states
    assert len(tune.study_points(_study(storage, 20), 1.0)) == 20


# The KeyboardInterrupt lost in the callback is reported as unraisable: that is the bug's
# trace, expected here.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_ctrl_c_that_lands_in_a_garbage_collector_callback_still_stops_the_study(
        db, default_sigint):
    """Python raises a SIGINT's KeyboardInterrupt in whatever the main thread runs; inside a
    weakref callback (SQLAlchemy's ``_collection_gced``: the process-group test's
    "Exception ignored in") it is printed and lost. Here the SIGINT's handler runs inside
    such a callback during the second batch: the study still stops at its next step, with
    no trial left RUNNING."""
    import gc
    import signal
    import weakref

    import optuna

    batches = []

    def evaluator(cands):
        batches.append(len(cands))
        if len(batches) == 2:
            class Held:
                pass

            def collected(_ref):  # what the garbage collector runs, where SIGINT landed
                signal.getsignal(signal.SIGINT)(signal.SIGINT, None)

            held = Held()
            ref = weakref.ref(held, collected)  # noqa: F841 - the callback needs it alive
            del held
            gc.collect()
        return toy(cands)

    with pytest.raises(KeyboardInterrupt):
        _study(db, 40, evaluator=evaluator)
    assert len(batches) == 2
    states = [t.state.name for t in optuna.load_study(study_name="toy", storage=db).trials]
    assert "RUNNING" not in states and states.count("COMPLETE") == 4, states


def _join(storage: str) -> None:
    _study(storage, 24, batch=2)


@pytest.mark.live
def test_a_second_process_joins_the_study(db):
    storage = db
    tune.storage_for(storage)
    _study(storage, 2)  # the study exists before both join it
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_join, args=(storage,)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    study = _study(storage, 0)
    n = len(tune.study_points(study, 1.0))
    # Both worked towards the same total; each stops once the study holds it.
    assert 24 <= n <= 24 + 2


def test_infeasible_candidates_are_off_the_front():
    def half(cands):
        out = toy(cands)
        for c, f in zip(cands, out, strict=True):
            f["completed"] = 0.5 if c["x"] < 0.5 else 1.0
        return out

    study = _study(None, 24, evaluator=half)
    pts = tune.study_points(study, 1.0)
    assert any(not p["feasible"] for p in pts)
    front = tune.pareto([p for p in pts if p["feasible"]], OBJS)
    assert all(p["params"]["x"] >= 0.5 for p in front)


def test_parse_param_and_space(tmp_path):
    assert tune.parse_param("trigger.delta_s=0.01:1:log") == tune.Param(
        "trigger.delta_s", 0.01, 1.0, log=True)
    assert tune.parse_param("trigger.max_silent=3:8:int").integer
    assert tune.parse_param("pure_pursuit.odometry_step=T,NT").choices == ("T", "NT")
    f = tmp_path / "s.toml"
    f.write_text('[tune.space]\n"trigger.delta_s" = {low = 0.01, high = 1.0, log = true}\n'
                 '"pure_pursuit.odometry_step" = ["T", "NT"]\n')
    sp = tune.space_from_toml(str(f))
    assert [p.key for p in sp] == ["trigger.delta_s", "pure_pursuit.odometry_step"]
    assert sp[0].log and sp[1].choices == ("T", "NT")


@pytest.mark.parametrize("argv, words", [
    (["--param", "trigger.delta_s=1:0.1"], ["trigger.delta_s", "empty range"]),
    (["--param", "trigger.delta_s=0:1:log"], ["log", "LO > 0"]),
    (["--param", "trigger.delta_z=0.1:1"], ["trigger.delta_z"]),
    (["--param", "trigger.delta_s=-1:1"], ["trigger.delta_s", "-1"]),
    (["--param", "trigger.max_silent=1.5:3:int"], ["whole"]),
    (["--param", "nonsense"], ["KEY=LO:HI"]),
    ([], ["no search space"]),
    (["--param", "trigger.delta_s=0.1:1", "--objectives", "J4"], ["two"]),
    (["--param", "trigger.delta_s=0.1:1", "--best", "J4=<13"], ["--best", "KEY<=V"]),
    (["--param", "trigger.delta_s=0.1:1", "--scenario", "zz"], ["zz", "unknown scenario"]),
    (["--param", "trigger.delta_s=0.1:1", "--seeds", "0"], ["--seeds"]),
    (["--param", "trigger.delta_s=0.1:1", "--storage", "nosuchdb://x"], ["--storage"]),
    (["--param", "estimator.params.set_scale=0.5:2"], ["set_scale", "tvdrkf"]),
    (["--space", "/nonexistent.toml"], ["--space", "nonexistent"]),
])
def test_bad_input_is_a_clear_error_and_runs_nothing(argv, words, tmp_path, db, capsys):
    out = tmp_path / "o"
    rc = main(["tune", "--out", str(out), "--storage", db,
               "--quiet", "--trials", "1", *argv])
    assert rc == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert not out.exists()


def test_tune_end_to_end_and_best_is_a_config_that_runs(tmp_path, db, capsys):
    """Two real candidates on one seed: the outputs, and the --best preset loaded back
    with --config gives the trial's configuration."""
    out = tmp_path / "o"
    # The user's own file (a controller-side key): the study runs with it, the references
    # do not (they are the paper's scenarios on the defaults).
    mine = tmp_path / "mine.toml"
    mine.write_text("[trigger]\ndelta_c = 1.5\n")
    argv = ["tune", "--scenario", "e", "--config", str(mine), "--param",
            "trigger.delta_s=0.02:0.2:log",
            "--param", "estimator.kind=silent_kf", "--trials", "2", "--seeds", "1",
            "--batch", "2", "--jobs", "2", "--storage", db,
            "--out", str(out), "--quiet"]
    assert main(argv) == 0
    for f in ("pareto.csv", "pareto.png", "trials.csv", "tune.md"):
        assert (out / f).stat().st_size > 0, f
    md = (out / "tune.md").read_text()
    assert f"--config {mine}" in md  # the whole command, --config included
    assert "Provenance" in md and "made by wsn-ugv" in md
    from wsn_ugv.app import batch

    for name in ("e", "b"):
        (ref,) = batch.run_jobs(None, name, [({}, 1)], 1)
        row = f"| paper {name} | {tune._f(ref['J4'])} | {tune._f(ref['J1_true'])} |"
        assert row in md, (row, md)
    capsys.readouterr()
    assert main([*argv[:-1], "--trials", "0", "--best", "J4<=100", "--name", "e_best",
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    preset = tomllib.loads(text)["scenarios"]["e_best"]
    cfg_file = Path(tmp_path / "best.toml")
    cfg_file.write_text(text)
    sc = resolve_scenario(load_config(str(cfg_file)), "e_best")
    assert sc.cfg["estimator"]["kind"] == "silent_kf"
    assert sc.cfg["trigger"]["delta_s"] == preset["trigger.delta_s"]
    assert 0.02 <= preset["trigger.delta_s"] <= 0.2
    assert sc.event_triggered and sc.filter


def test_every_candidate_runs_the_same_seeds(db, monkeypatch):
    """Common random numbers: the study's own evaluation gives every candidate seeds 1..R,
    through batch.run_jobs, as one list of (overrides, seed) jobs per batch."""
    from wsn_ugv.app import batch

    batches = []

    def fake(config, scenario, jobs, workers=None, progress=None, backend=None,
             scheduler=None):
        batches.append(list(jobs))
        return [{"J4": o["trigger.delta_s"] * 100, "J1_true": 1.0 / o["trigger.delta_s"],
                 "J3": 22.0, "completed": True} for o, _ in jobs]

    monkeypatch.setattr(batch, "run_jobs", fake)
    space = [tune.Param("trigger.delta_s", 0.01, 1.0, log=True)]
    objs = [tune.Objective("J4"), tune.Objective("J1_true")]
    tune.run_study(None, "e", space, objs, 6, [1, 2, 3], db, "crn",
                   batch=3, workers=1)
    assert len(batches) == 2
    for jobs in batches:
        per = {}
        for over, seed in jobs:
            per.setdefault(over["trigger.delta_s"], []).append(seed)
        assert len(per) == 3 and all(s == [1, 2, 3] for s in per.values())


@pytest.mark.live
def test_ctrl_c_of_the_process_group_leaves_a_study_that_resumes(tmp_path, db):
    """A terminal's Ctrl-C (SIGINT to the whole group, the pool's workers too): exit 130,
    no trial left RUNNING, the finished ones kept; the same command resumes to the
    total."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import optuna

    argv = [sys.executable, "-m", "wsn_ugv.app.cli", "tune", "--scenario", "e",
            "--param", "trigger.delta_s=0.01:0.5:log", "--seeds", "1", "--batch", "2",
            "--jobs", "2", "--storage", db, "--study", "c", "--out", str(tmp_path / "o"),
            "--quiet"]

    # The storage's schema is made here, before tune starts: this test polls it from its
    # own process, and two processes creating a new SQLite storage at once race on its
    # schema version (a fresh-clone run failed in the poll with alembic's UNIQUE
    # constraint, the poll's doing, not tune's).
    optuna.storages.RDBStorage(db)

    def states():
        try:
            st = optuna.load_study(study_name="c", storage=db)
        except KeyError:
            return []
        return [t.state.name for t in st.trials]

    def restore_sigint():  # a shell's background job would have it ignored
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.setsid()

    p = subprocess.Popen([*argv, "--trials", "500"], preexec_fn=restore_sigint,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while states().count("COMPLETE") < 4:
        assert p.poll() is None and time.monotonic() - t0 < 120, p.stderr.read()
        time.sleep(0.2)
    os.killpg(p.pid, signal.SIGINT)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 130, err
    assert "resume" in err
    s = states()
    assert "RUNNING" not in s and 4 <= s.count("COMPLETE") < 500
    n = s.count("COMPLETE") + 2
    assert subprocess.run([*argv, "--trials", str(n)], capture_output=True).returncode == 0
    assert states().count("COMPLETE") == n


# -- presets that stand alone, references on the defaults, the whole command (issue 25) -----


def test_a_best_preset_loads_alone_into_the_configuration_the_study_ran(tmp_path):
    """The user's file picks a plug-in (send_on_delta) and sets another key; the study tunes
    the plug-in's parameter. The preset, loaded on the defaults alone, resolves to exactly
    the candidate's configuration: the kind and every key it depends on are in it."""
    from common.config import with_overrides

    mine = tmp_path / "mine.toml"
    mine.write_text('[sensor_trigger]\nkind = "send_on_delta"\n[sensor_trigger.params]\n'
                    "max_silent = 7\n[run]\nend_tolerance = 0.2\n")
    cfg = load_config(str(mine))
    params = {"sensor_trigger.params.delta": 0.123}
    want = resolve_scenario(with_overrides(cfg, "e", params), "e").cfg
    text = tune.preset_toml(cfg, "e", "e_best", params)
    preset = tomllib.loads(text)["scenarios"]["e_best"]
    assert preset["sensor_trigger.kind"] == "send_on_delta"
    alone = tmp_path / "preset.toml"
    alone.write_text(text)
    got = resolve_scenario(load_config(str(alone)), "e_best").cfg
    assert {k: v for k, v in got.items() if k != "scenarios"} == \
        {k: v for k, v in want.items() if k != "scenarios"}


def test_the_references_take_nothing_of_the_users_files_but_the_network(tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text('[sensor_trigger]\nkind = "send_on_delta"\n[network.sc]\nloss = 0.2\n')
    ref = tune.reference_config([str(mine)], tmp_path)
    ref_cfg = load_config(ref)
    defaults = load_config()
    assert ref_cfg["network"]["sc"]["loss"] == 0.2
    assert ref_cfg["sensor_trigger"] == defaults["sensor_trigger"]
    plain = tmp_path / "plain.toml"
    plain.write_text('[sensor_trigger]\nkind = "send_on_delta"\n')
    assert tune.reference_config([str(plain)], tmp_path / "x") is None  # the defaults


def test_tune_md_gives_the_whole_command():
    import shlex
    from argparse import ArgumentParser

    p = ArgumentParser()
    tune.add_arguments(p)
    argv = ["--scenario", "d", "--config", "a.toml", "--config", "b b.toml", "--param",
            "trigger.delta_s=0.01:0.5:log", "--space", "s.toml", "--seeds", "3",
            "--batch", "4", "--min-completion", "0.9", "--sampler-seed", "5", "--quiet"]
    args = p.parse_args(argv)
    line = tune.command_line(args)
    words = shlex.split(line)
    assert words[:2] == ["wsn-ugv", "tune"]
    assert vars(p.parse_args(words[2:])) == vars(args)
