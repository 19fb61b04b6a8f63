"""The execution backend (wsn_ugv/app/execution.py) without a cluster: local batches, the
build check on every result, and the scheduler addresses refused at once."""

from __future__ import annotations

import time

import pytest

from tests.ports import free_ports
from wsn_ugv.app import execution
from wsn_ugv.app.cli import main
from wsn_ugv.app.execution import Backend, ExecutionError, in_order
from wsn_ugv.app.table1 import _one_run


def _square(x):
    return x * x


@pytest.mark.parametrize("jobs", [1, 2])
def test_each_job_is_yielded_once_with_its_index(jobs):
    work = list(range(23))
    with Backend(jobs=jobs) as b:
        got = list(b.map_unordered(_square, work))
        again = in_order(b.map_unordered(_square, work[:5]), 5)  # a second batch, same pool
    assert sorted(i for i, _ in got) == work
    assert all(r == work[i] ** 2 for i, r in got)
    assert again == [0, 1, 4, 9, 16]


def test_a_pool_gives_the_runs_of_this_process_bit_for_bit():
    jobs = [(None, "e", 1), (None, "d", 2), (None, "e", 3)]
    with Backend(jobs=2) as b:
        pooled = in_order(b.map_unordered(_one_run, jobs), 3)
    assert pooled == [_one_run(j) for j in jobs]


def test_a_result_from_another_build_is_refused(monkeypatch):
    """The pool's processes start after the fingerprint is changed (as a worker that
    runs another numpy would report it): the first result is refused, naming the key."""
    with Backend(jobs=2) as b:
        other = dict(execution.fingerprint(), packages={"numpy": "0.0"})
        monkeypatch.setattr(execution, "_FINGERPRINT", other)
        with pytest.raises(ExecutionError, match="packages: here .* there .*0.0"):
            list(b.map_unordered(_square, [1, 2, 3]))


def test_an_exception_of_a_run_reaches_the_caller_as_it_is():
    with Backend(jobs=2) as b, pytest.raises(ZeroDivisionError):
        list(b.map_unordered(_inverse, [1, 0, 2]))


def _inverse(x):
    return 1 / x


def test_jobs_and_a_scheduler_together_are_refused():
    with pytest.raises(ExecutionError, match="--jobs is for local runs"):
        Backend("tcp://127.0.0.1:8786", 2)


@pytest.mark.parametrize("address, words", [
    ("nonsense://x:1", ["not a scheduler address", "nonsense://"]),
    ("127.0.0.1", ["not a scheduler address", "port"]),
    ("tcp://127.0.0.1:{free}", ["nothing listens at", "connection refused"]),
])
def test_an_unreachable_scheduler_is_a_clear_error_at_once(address, words, capsys, tmp_path):
    """No retry until a time-out for an address that cannot work: the error in well under
    the connect time-out (10 s), from table1 and report alike, exit 1."""
    address = address.format(free=free_ports(1)[0])
    # Dask's import (seconds on a loaded host) is not the wait this test is about: a retry
    # until the connect time-out, twice (table1 and report) if it happened.
    import distributed  # noqa: F401

    t0 = time.monotonic()
    rc = main(["table1", "--runs", "1", "--scenarios", "e", "--quiet", "--scheduler", address])
    assert main(["report", "--runs", "1", "--scenarios", "e", "--quiet", "--out",
                 str(tmp_path / "r"), "--scheduler", address]) == 1
    took = time.monotonic() - t0
    err = capsys.readouterr().err
    print(f"{address}: error after {took:.2f} s")
    assert rc == 1
    for w in words:
        assert w in err, err
    assert took < execution.CONNECT_TIMEOUT_S


def test_soak_connects_before_it_writes(tmp_path, capsys):
    out = tmp_path / "soak"
    rc = main(["soak", "--axis", "loss=0.1", "--seeds", "1", "--out", str(out), "--quiet",
               "--scheduler", f"tcp://127.0.0.1:{free_ports(1)[0]}"])
    assert rc == 1 and "nothing listens at" in capsys.readouterr().err
    assert not out.exists()  # a retry needs no --resume


def test_the_fingerprint_follows_the_source(tmp_path, monkeypatch):
    """A changed line of the project changes the digest (a worker with an edited tree is
    another build)."""
    fp = execution.fingerprint()
    assert len(fp["wsn_ugv_source_sha256"]) == 64
    assert {"numpy", "scipy", "control"} <= set(fp["packages"])
    assert execution.differences(fp, dict(fp)) == []
    monkeypatch.setattr(execution, "_FINGERPRINT", None)
    import importlib.util
    import shutil

    import common

    src = tmp_path / "common"
    shutil.copytree(common.__path__[0], src)
    (src / "stats.py").write_text((src / "stats.py").read_text() + "\n# edited\n")
    real = importlib.util.find_spec

    def spec(name, *a):
        s = real(name, *a)
        if name == "common":
            s.submodule_search_locations = [str(src)]
        return s

    monkeypatch.setattr(importlib.util, "find_spec", spec)
    edited = execution.fingerprint()
    assert edited["wsn_ugv_source_sha256"] != fp["wsn_ugv_source_sha256"]
    assert [d.split(":")[0] for d in execution.differences(fp, edited)] == [
        "wsn_ugv_source_sha256"]


def test_a_worker_keeps_a_bounded_number_of_systems():
    """Sweep after sweep on a long-lived worker: the oldest built systems are dropped."""
    cache, made = {}, []
    for k in range(execution.KEEP_SYSTEMS + 5):
        assert execution.kept(cache, k, lambda k=k: made.append(k) or f"system {k}") == (
            f"system {k}")
    assert len(cache) == execution.KEEP_SYSTEMS and 0 not in cache
    assert execution.kept(cache, execution.KEEP_SYSTEMS + 4, lambda: "again") == (
        f"system {execution.KEEP_SYSTEMS + 4}")  # a kept one is not made again
    assert len(made) == execution.KEEP_SYSTEMS + 5


def test_in_order_reports_progress_as_results_arrive():
    """The progress bars of table1, report, soak --find-limit and tune count through it."""
    from wsn_ugv.app.execution import in_order

    seen = []
    got = in_order(iter([(2, "c"), (0, "a"), (1, "b")]), 3, lambda d, n: seen.append((d, n)))
    assert got == ["a", "b", "c"] and seen == [(1, 3), (2, 3), (3, 3)]
