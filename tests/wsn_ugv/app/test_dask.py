"""Sweeps on a real Dask cluster on loopback (issue 19, item 1): a ``dask scheduler`` and
two ``dask worker`` processes on 127.0.0.1, on ports the kernel picks.

The cluster's runs are this machine's local runs bit for bit; a worker killed with
kill -9 mid-sweep loses nothing and duplicates nothing; a scheduler killed mid-sweep
stops the sweep with whole rows and the command that continues it, and ``--resume``
finishes it with the bytes of an uninterrupted sweep; a worker of another build is
refused before it runs anything; Ctrl-C of a local sweep leaves whole rows.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.dask_cluster import Cluster
from wsn_ugv.app.cli import main
from wsn_ugv.app.table1 import run_grid

# Real processes (a scheduler, workers) but no timing figure: the parallel tier, on one xdist
# worker (the module's cluster is made once).
pytestmark = [pytest.mark.live, pytest.mark.xdist_group("dask")]

GRID = ["--axis", "loss=0.1,0.3", "--axis", "timing.N=4,5,6", "--seeds", "2"]  # 12 runs
RUNS = 12


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        c.worker("w1")
        c.worker("w2")
        c.wait_workers(2)
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep in this process, uninterrupted (test_execution.py shows the local pool
    gives this process's numbers; the Ctrl-C test below resumes a pool's rows to it)."""
    out = tmp_path_factory.mktemp("ref") / "soak"
    t0 = time.monotonic()
    assert main(["soak", *GRID, "--jobs", "1", "--out", str(out), "--quiet"]) == 0
    print(f"\nthis process: {RUNS} runs in {time.monotonic() - t0:.1f} s")
    return out


def _json(out: Path) -> dict:
    s = json.loads((out / "soak.json").read_text())
    s.pop("time_s")
    return s


def _soak_process(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "wsn_ugv", "soak", *GRID, "--out", str(out), "--quiet",
         *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _rows(out: Path) -> int:
    try:
        return max(0, (out / "soak.csv").read_bytes().count(b"\n") - 1)
    except FileNotFoundError:
        return 0


def _wait_rows(out: Path, n: int, proc: subprocess.Popen, timeout: float = 180) -> float:
    t0 = time.monotonic()
    while _rows(out) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, f"{_rows(out)} rows after {timeout} s"
        time.sleep(0.02)
    return time.monotonic() - t0


def _whole_rows(out: Path) -> list[list[str]]:
    """soak.csv's lines: each ends with its line end and has every column."""
    data = (out / "soak.csv").read_bytes()
    assert data.endswith(b"\n")
    rows = list(csv.reader(data.decode().splitlines()))
    assert all(len(r) == len(rows[0]) for r in rows), rows
    return rows


def test_the_clusters_runs_are_the_local_runs_bit_for_bit(cluster, reference, tmp_path):
    """table1's summaries and soak's files from the two workers equal those of this
    process and of the local pool, to the last bit."""
    t0 = time.monotonic()
    remote = run_grid(None, 2, ("d", "e"), scheduler=cluster.address)
    t_remote = time.monotonic() - t0
    t0 = time.monotonic()
    here = run_grid(None, 2, ("d", "e"), jobs=1)
    print(f"\ntable1 d, e x 2 seeds: cluster {t_remote:.1f} s, this process "
          f"{time.monotonic() - t0:.1f} s")
    assert remote == here
    out = tmp_path / "soak"
    t0 = time.monotonic()
    assert main(["soak", *GRID, "--scheduler", cluster.address, "--out", str(out),
                 "--quiet"]) == 0
    print(f"soak on the cluster: {RUNS} runs in {time.monotonic() - t0:.1f} s")
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()
    assert _json(out) == _json(reference)


def test_tune_and_find_limit_on_the_cluster_are_the_local_ones(cluster, tmp_path):
    """The two searches of issue 18 run their batches through the same backend: with
    --scheduler, the same trials (same sampler seed, same seeds) and the same limit."""
    def tune(where, *extra, rc=0):
        out = tmp_path / f"tune-{where}"
        argv = ["tune", "--scenario", "e", "--param", "trigger.delta_s=0.05:0.2",
                "--trials", "4", "--batch", "2", "--seeds", "2", "--storage",
                f"sqlite:///{tmp_path}/{where}.db", "--out", str(out), "--quiet", *extra]
        assert main(argv) == rc
        return (out / "trials.csv").read_text() if rc == 0 else None

    # The flag reaches the study's backend: a scheduler that is not there is an error
    # before any trial runs (none runs here instead).
    import optuna

    nowhere = ("--scheduler", "tcp://127.0.0.1:1")
    tune("nowhere", *nowhere, rc=1)
    try:
        ran = optuna.load_study(study_name="tune-e", storage=f"sqlite:///{tmp_path}/nowhere.db")
    except KeyError:
        ran = None
    assert ran is None or not [t for t in ran.trials if t.state.name == "COMPLETE"]
    assert tune("cluster", "--scheduler", cluster.address) == tune("here", "--jobs", "1")

    def limit(where, *extra, rc=0):
        out = tmp_path / f"limit-{where}"
        argv = ["soak", "--scenario", "e", "--find-limit", "loss", "--from", "0.5",
                "--step", "0.2", "--tol", "0.1", "--seeds", "2", "--out", str(out),
                "--quiet", *extra]
        assert main(argv) == rc
        if rc:
            return None
        res = json.loads((out / "find_limit.json").read_text())
        res.pop("time_s")
        return res

    limit("nowhere", *nowhere, rc=1)
    here = limit("here", "--jobs", "1")
    assert limit("cluster", "--scheduler", cluster.address) == here
    assert here["points"], here


def test_one_connection_serves_batch_after_batch(cluster):
    """A tuner's use: batches one after the other on one Backend; each batch gets its own
    results (its tasks are its own, not an earlier batch's of the same position)."""
    from wsn_ugv.app.execution import Backend, in_order

    with Backend(cluster.address) as b:
        assert "2 workers" in b.describe()
        for k in range(1, 6):
            jobs = [-(10 * k + i) for i in range(4)]
            assert in_order(b.map_unordered(abs, jobs), 4) == [-j for j in jobs]


def test_the_configuration_reaches_the_workers_as_text(cluster, tmp_path, monkeypatch):
    """--config by a relative path, which the workers (another working folder, as on
    another machine) cannot open: the cluster's rows are this process's, and differ from
    the defaults' (the file was applied, not lost)."""
    monkeypatch.chdir(tmp_path)
    Path("c.toml").write_text("[network.sc]\neta = 0.016\n")
    grid = ["--axis", "loss=0.1,0.3", "--seeds", "2", "--quiet"]
    for name, extra in (("here", ["--jobs", "1"]), ("there", ["--scheduler", cluster.address]),
                        ("defaults", ["--jobs", "1"])):
        cfg = [] if name == "defaults" else ["--config", "c.toml"]
        assert main(["soak", *grid, *cfg, *extra, "--out", name]) == 0
    here, there = (Path(n, "soak.csv").read_bytes() for n in ("here", "there"))
    assert here == there
    assert here != Path("defaults", "soak.csv").read_bytes()


def test_a_killed_sweep_leaves_whole_rows_and_resume_finishes_it(reference, tmp_path):
    """kill -9 of the soak process itself (a crash, an OOM kill) between or during row
    writes: what is in soak.csv is whole rows, and --resume ends with the bytes of the
    uninterrupted sweep."""
    out = tmp_path / "soak"
    proc = _soak_process(out, "--jobs", "1")
    try:
        _wait_rows(out, 3, proc)
        proc.kill()
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = _rows(out)
    print(f"\nkill -9 of soak at >= 3 rows: {kept} rows kept")
    assert len(_whole_rows(out)) == kept + 1 and kept < RUNS
    assert main(["soak", *GRID, "--jobs", "1", "--out", str(out), "--quiet",
                 "--resume"]) == 0
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()


def test_a_worker_killed_mid_sweep_loses_nothing(cluster, reference, tmp_path):
    """kill -9 of a worker that is running a run: the scheduler gives its runs to the
    other worker, the sweep completes, every row is there exactly once and the file is
    the local sweep's, byte for byte."""
    cluster.wait_workers(2)
    out = tmp_path / "soak"
    proc = _soak_process(out, "--scheduler", cluster.address)
    try:
        first = _wait_rows(out, 2, proc)
        busy = cluster.processing()
        victim = next(n for n in ("w1", "w2") if busy.get(n))
        rows_at_kill = _rows(out)
        t_kill = time.monotonic()
        cluster.kill(victim)
        stdout, stderr = proc.communicate(timeout=240)
        after = time.monotonic() - t_kill
    finally:
        if proc.poll() is None:
            proc.kill()
    print(f"\nfirst 2 rows after {first:.1f} s; killed {victim} (processing {busy}) at "
          f"{rows_at_kill} of {RUNS} rows; the sweep completed {after:.1f} s later")
    assert proc.returncode == 0, stderr
    rows = _whole_rows(out)
    keys = [tuple(r[:3]) for r in rows[1:]]
    assert len(keys) == RUNS and len(set(keys)) == RUNS
    assert rows_at_kill < RUNS  # the kill was mid-sweep
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()
    assert _json(out) == _json(reference)
    cluster.worker(victim)  # the cluster as it was, for the tests after this one
    cluster.wait_workers(2)


def test_a_lost_scheduler_stops_the_sweep_and_resume_finishes_it(cluster, reference,
                                                                 tmp_path):
    """kill -9 of the scheduler mid-sweep: the sweep stops at once (exit 1) with whole
    rows and the command that continues it; --resume on another scheduler (the module's)
    runs only the missing rows and ends with the uninterrupted sweep's bytes."""
    doomed = Cluster(tmp_path / "doomed")
    try:
        doomed.worker("d1")
        doomed.wait_workers(1)
        out = tmp_path / "soak"
        proc = _soak_process(out, "--scheduler", doomed.address)
        _wait_rows(out, 2, proc)
        t_kill = time.monotonic()
        doomed.kill("scheduler")
        _stdout, stderr = proc.communicate(timeout=120)
        stopped = time.monotonic() - t_kill
    finally:
        doomed.stop()
    kept = _rows(out)
    print(f"\nscheduler killed at >= 2 rows; the sweep stopped {stopped:.1f} s later "
          f"with {kept} rows")
    assert proc.returncode == 1, stderr
    assert f"lost the Dask scheduler at {doomed.address}" in stderr
    assert f"{kept} of {RUNS} runs are in" in stderr and "--resume" in stderr
    assert "Traceback" not in stderr
    assert 2 <= kept < RUNS and len(_whole_rows(out)) == kept + 1
    assert not (out / "soak.json").exists()
    t0 = time.monotonic()
    assert main(["soak", *GRID, "--scheduler", cluster.address, "--out", str(out),
                 "--quiet", "--resume"]) == 0
    print(f"resumed on the other cluster: {RUNS - kept} runs in {time.monotonic() - t0:.1f} s")
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()
    assert _json(out) == _json(reference)


PRELOAD = """
import wsn_ugv.app.execution as e

fp = dict(e.fingerprint())
fp["packages"] = dict(fp["packages"], numpy="1.0.0")
e._FINGERPRINT = fp
"""


def test_a_worker_of_another_build_is_refused_before_it_runs(tmp_path, capsys):
    """A worker whose numpy is another version (its fingerprint says so, as
    ``dask worker --preload`` makes it): the sweep stops before any run with an error
    naming the worker and the package, and writes nothing."""
    (tmp_path / "other_numpy.py").write_text(PRELOAD)
    other = Cluster(tmp_path / "other")
    try:
        other.worker("odd", "--preload", str(tmp_path / "other_numpy.py"))
        (addr,) = other.wait_workers(1)
        out = tmp_path / "soak"
        t0 = time.monotonic()
        rc = main(["soak", *GRID, "--scheduler", other.address, "--out", str(out),
                   "--quiet"])
        took = time.monotonic() - t0
    finally:
        other.stop()
    err = capsys.readouterr().err
    print(f"refused after {took:.1f} s: {err.strip()[:300]}")
    assert rc == 1
    assert f"worker {addr} runs another build" in err and "1.0.0" in err, err
    assert not out.exists()


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_of_a_local_sweep_leaves_whole_rows_and_resume_finishes_it(reference,
                                                                          tmp_path):
    """SIGINT to the process group, as a terminal's Ctrl-C (the pool's processes get it
    too): exit 130, no traceback, whole rows; --resume completes the same bytes."""
    out = tmp_path / "soak"
    # As a terminal starts it: SIGINT at its default. A pytest started in the background of
    # a script (`cmd &`) ignores SIGINT, and an ignored signal stays ignored across exec:
    # the sweep would never see the Ctrl-C.
    proc = subprocess.Popen(
        [sys.executable, "-m", "wsn_ugv", "soak", *GRID, "--jobs", "2", "--out", str(out),
         "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, preexec_fn=_default_sigint)
    try:
        _wait_rows(out, 2, proc)
        os.killpg(proc.pid, signal.SIGINT)
        _stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    kept = _rows(out)
    print(f"\nCtrl-C at >= 2 rows: exit {proc.returncode}, {kept} rows kept")
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "--resume" in stderr
    assert len(_whole_rows(out)) == kept + 1
    assert main(["soak", *GRID, "--jobs", "1", "--out", str(out), "--quiet",
                 "--resume"]) == 0
    assert (out / "soak.csv").read_bytes() == (reference / "soak.csv").read_bytes()
