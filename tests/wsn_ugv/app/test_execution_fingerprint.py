"""The worker build check of the execution backend (wsn_ugv/app/execution.py) without a
cluster: a worker's fingerprint that lacks a key, has one more, or differs in one is another
build, whichever side has the key; the check Dask's connection runs on every worker refuses
it, naming the key. The Dask client is a stand-in that answers as a connected one would."""

from __future__ import annotations

import pytest

from wsn_ugv.app import execution
from wsn_ugv.app.execution import Backend, ExecutionError, differences


@pytest.fixture(scope="module")
def fp() -> dict:
    return dict(execution.fingerprint())


@pytest.mark.parametrize("key", ["wsn_ugv_source_sha256", "wsn_ugv", "packages", "plugins"])
def test_a_fingerprint_without_a_key_differs_by_that_key(fp, key):
    lacking = {k: v for k, v in fp.items() if k != key}
    assert key in fp
    for mine, theirs in ((fp, lacking), (lacking, fp)):
        diff = differences(mine, theirs)
        assert [d.split(":")[0] for d in diff] == [key], diff


def test_every_differing_key_is_named_once_in_order(fp):
    other = dict(fp, wsn_ugv="0.0", extra="x")
    del other["plugins"]
    assert [d.split(":")[0] for d in differences(fp, other)] == sorted(
        ["wsn_ugv", "extra", "plugins"])
    assert differences(fp, dict(fp)) == []


class _Client:
    """What ``distributed.Client`` answers to the backend's build check."""

    status = "running"

    def __init__(self, prints: dict[str, dict]) -> None:
        self.prints = prints
        self.closed = False

    def get_versions(self, check: bool = False) -> dict:
        return {}

    def run(self, fn):  # noqa: ANN001, ANN201 - Client.run's shape
        assert fn is execution.fingerprint
        return self.prints

    def close(self, timeout: float | None = None) -> None:
        self.closed = True


def _check(prints: dict[str, dict]) -> _Client:
    b = Backend(jobs=1)
    client = _Client(prints)
    b._client = client
    b.scheduler = "tcp://127.0.0.1:1"
    b._check_workers()
    return client


def test_workers_of_this_build_pass_the_check(fp):
    client = _check({"tcp://a:1": dict(fp), "tcp://b:1": dict(fp)})
    assert not client.closed


@pytest.mark.parametrize("key", ["packages", "wsn_ugv_source_sha256"])
def test_a_worker_whose_fingerprint_lacks_a_key_is_refused(fp, key):
    lacking = {k: v for k, v in fp.items() if k != key}
    client = _Client({"tcp://a:1": dict(fp), "tcp://b:1": lacking})
    b = Backend(jobs=1)
    b._client, b.scheduler = client, "tcp://127.0.0.1:1"
    with pytest.raises(ExecutionError, match=f"worker tcp://b:1 runs another build.*{key}"):
        b._check_workers()
    assert client.closed  # the connection is left, not kept for a batch


def test_a_result_whose_fingerprint_lacks_a_key_is_refused(fp):
    b = Backend(jobs=1)
    lacking = {k: v for k, v in fp.items() if k != "plugins"}
    with pytest.raises(ExecutionError, match="plugins: here"):
        b._check("pid 1", lacking)
    b._check("pid 1", dict(fp))
