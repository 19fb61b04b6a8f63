"""Where batches of virtual-time runs execute: local processes, or a Dask cluster (issue 19).

``soak``, ``table1`` and ``report`` hand their runs to this module, and so will any other
command that runs batches (a tuner): one way to run many seeded runs, whatever runs them.
The API (:class:`Backend` says more)::

    with Backend(scheduler=None, jobs=None) as backend:   # or scheduler="tcp://host:8786"
        for index, result in backend.map_unordered(fn, jobs):
            ...                                            # each job exactly once, as it ends

``fn`` is a module-level function of the project and each job a picklable value that
alone decides the result (a configuration travels as its TOML text, never as a path):
so the result is the same bit for bit in this process, in a local pool or on any
worker. Results come in completion order with their index (:func:`in_order` puts them
back in job order, as a caller that sums them must). Errors the operator can act on are
:class:`ExecutionError`; an exception of ``fn`` reaches the caller as it is.
"""

from __future__ import annotations

import os

from common.errors import ExecutionError

TYPE_CHECKING = False  # the CLI imports this module to build its parser: typing costs time
if TYPE_CHECKING:
    from collections.abc import Callable, Iterator, Sequence
    from typing import Any

#: How long to try to reach the scheduler before saying it is unreachable (s).
CONNECT_TIMEOUT_S = 10.0
#: How long to wait for a first worker on a scheduler that has none (s).
WORKER_WAIT_S = 60.0
#: The project's packages whose source decides a run's numbers.
PROJECT_PACKAGES = ("common", "sensor_node", "base_station", "netem", "wsn_ugv")


_FINGERPRINT: dict[str, Any] | None = None


def fingerprint() -> dict[str, Any]:
    """What decides a run's numbers besides its job, in this process: the digest of the
    project's source (``.py`` and ``.toml``, as installed), the wsn-ugv version, the
    numerical environment (:func:`wsn_ugv.app.environment.environment`: Python, numpy,
    scipy, control, BLAS kernels, SIMD targets) and the installed plug-ins. Computed once
    per process: a worker upgraded in place must be restarted."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        import hashlib
        from importlib import metadata, util
        from pathlib import Path

        from common.plugins import installed
        from wsn_ugv.app.environment import environment

        h = hashlib.sha256()
        for pkg in PROJECT_PACKAGES:
            spec = util.find_spec(pkg)
            for loc in (spec.submodule_search_locations or []) if spec else []:
                root = Path(loc)
                files = sorted(p for p in root.rglob("*") if p.suffix in (".py", ".toml")
                               and "__pycache__" not in p.parts)
                for p in files:
                    rel = f"{pkg}/{p.relative_to(root).as_posix()}"
                    h.update(rel.encode() + b"\0" + p.read_bytes() + b"\0")
        _FINGERPRINT = {
            "wsn_ugv_source_sha256": h.hexdigest(),
            "wsn_ugv": metadata.version("wsn-ugv"),
            **environment(),
            "plugins": sorted(f"{r['group']}:{r['name']}={r['distribution']} {r['version']}"
                              for r in installed()),
        }
    return _FINGERPRINT


def differences(mine: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """The keys where two fingerprints differ, as ``key: here X, there Y``."""
    out = []
    for k in sorted(set(mine) | set(theirs)):
        if mine.get(k) != theirs.get(k):
            out.append(f"{k}: here {mine.get(k)!r}, there {theirs.get(k)!r}")
    return out


def _task(fn: Callable[[Any], Any], job: Any) -> tuple[dict[str, Any], str, Any]:
    """One job where it runs: its worker's fingerprint, the worker's name, the result."""
    from common.blas import one_blas_thread

    one_blas_thread()  # a Dask worker started on its own did not go through the CLI
    where = f"pid {os.getpid()}"
    try:
        from distributed import get_worker

        where = get_worker().address
    except (ImportError, ValueError):
        pass  # not on a Dask worker
    return fingerprint(), where, fn(job)


def _preload() -> None:
    """Import the runs' modules (python-control and SciPy among them: over a second of CPU)
    in this process before a local pool forks its workers, so that they inherit them instead
    of each importing them anew at its first job: a batch of short runs (tune's reference
    points, a find-limit step) otherwise costs more in imports than in running."""
    import base_station.dual_rate  # noqa: F401
    import wsn_ugv.app.sim  # noqa: F401


def _ignore_sigint() -> None:
    import signal

    # Ctrl-C reaches the whole process group: the parent cancels the batch; a pool
    # process that raised KeyboardInterrupt mid-run would only print a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Backend:
    """Local processes or a Dask cluster, for batches of runs; one ``Backend`` serves many
    batches (a tuner's) on the same processes or the same cluster connection.

    ``scheduler=None``: local. ``jobs=1`` runs in this process, one run after the other;
    otherwise a pool of ``jobs`` processes (default: the cores). A pool, not a Dask
    ``LocalCluster``: ``benchmarks/bench_scale.py`` measures the start-up of both, and a
    pool is ready in hundredths of a second where a LocalCluster takes seconds, longer
    than a whole small batch.

    ``scheduler="tcp://host:port"``: the Dask scheduler there and its workers (``dask
    scheduler``, ``dask worker tcp://...``; docs/cluster.md). Entering
    checks the address at once (scheme, port, host, something listening), connects
    (:data:`CONNECT_TIMEOUT_S`), waits for a first worker (:data:`WORKER_WAIT_S`), runs
    Dask's version check (dask, distributed, Python, ...) and compares every worker's
    :func:`fingerprint` with this process's (the wsn-ugv source, numeric packages, BLAS
    kernels, plug-ins). Every result carries its worker's fingerprint too, so a worker
    that joins later with another build is refused before its result is used. A worker
    that dies (kill -9, a lost machine) loses nothing: the scheduler runs its tasks again
    elsewhere, and each job's result is yielded once. Each batch's tasks have keys of
    their own, so batches never see each other's results.

    :class:`ExecutionError` (the message says what to do): an unreachable scheduler, no
    worker, a worker of another build, a scheduler lost mid-batch (the results already
    yielded stay yielded: a caller that stored them resumes from there), a run that
    killed every worker that tried it. KeyboardInterrupt cancels the batch's outstanding
    runs and propagates; the pool's processes ignore SIGINT (the parent decides).
    """

    def __init__(
        self,
        scheduler: str | None = None,
        jobs: int | None = None,
        *,
        connect_timeout_s: float = CONNECT_TIMEOUT_S,
        worker_wait_s: float = WORKER_WAIT_S,
    ) -> None:
        if scheduler is not None and jobs is not None:
            raise ExecutionError("--jobs is for local runs: with --scheduler the cluster's "
                                 "workers run them (start more workers for more)")
        if jobs is not None and jobs < 1:
            raise ExecutionError(f"--jobs must be >= 1 (got {jobs})")
        self.scheduler = scheduler
        self.jobs = jobs
        self.connect_timeout_s = connect_timeout_s
        self.worker_wait_s = worker_wait_s
        self._pool: Any = None
        self._client: Any = None
        self._fingerprint = fingerprint()

    # -- lifetime ---------------------------------------------------------------------
    def __enter__(self) -> Backend:
        if self.scheduler is not None:
            self._connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the local pool or leave the cluster (its scheduler and workers go on)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            try:
                self._client.close(timeout=5)
            except Exception:  # noqa: BLE001 - a lost scheduler cannot be left politely
                pass
            self._client = None

    def describe(self) -> str:
        """Where the runs execute, for a progress line."""
        if self._client is None:
            n = self.jobs or os.cpu_count() or 1
            return "this process" if n == 1 else f"{n} local processes"
        info = self._client.scheduler_info()
        ws = info.get("workers", {})
        threads = sum(w.get("nthreads", 0) for w in ws.values())
        return f"Dask scheduler {self.scheduler}: {len(ws)} workers, {threads} threads"

    def _connect(self) -> None:
        import logging

        from distributed import Client

        # distributed logs each failed connection attempt and the traceback of a lost
        # scheduler; the ExecutionError says it once, with what to do.
        for name in ["distributed", *logging.root.manager.loggerDict]:
            if name.startswith("distributed"):
                logging.getLogger(name).setLevel(logging.CRITICAL)
        addr = self.scheduler
        self._reachable(addr)
        try:
            self._client = Client(addr, timeout=self.connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as e:
            raise ExecutionError(
                f"cannot reach the Dask scheduler at {addr} within "
                f"{self.connect_timeout_s:g} s ({type(e).__name__}: {e}); is "
                f"`dask scheduler` running there, and is the address tcp://HOST:PORT?"
            ) from None
        try:
            self._client.wait_for_workers(1, timeout=self.worker_wait_s)
        except TimeoutError:
            self.close()
            raise ExecutionError(
                f"the Dask scheduler at {addr} has no worker after {self.worker_wait_s:g} s: "
                f"start some with `dask worker {addr} --nthreads 1`"
            ) from None
        self._check_workers()

    def _reachable(self, addr: str) -> None:
        """A clear error at once for an address that cannot be a scheduler's: another
        scheme, no port, an unknown host, nothing listening (Dask itself would retry a
        refused connection until its timeout)."""
        import socket

        from distributed.comm.addressing import parse_address, parse_host_port

        try:
            scheme, loc = parse_address(addr)
            if scheme not in ("tcp", "tls"):
                raise ValueError(f"the scheme is {scheme}://, expected tcp:// (or tls://)")
            host, port = parse_host_port(loc)
        except (ValueError, TypeError) as e:
            raise ExecutionError(f"--scheduler {addr!r} is not a scheduler address "
                                 f"tcp://HOST:PORT ({e})") from None
        try:
            socket.create_connection((host, port), timeout=self.connect_timeout_s).close()
        except socket.gaierror as e:
            raise ExecutionError(f"cannot resolve the scheduler's host {host!r} ({e})") from None
        except ConnectionRefusedError:
            raise ExecutionError(
                f"nothing listens at {addr} (connection refused): is `dask scheduler` "
                "running there, on that port?"
            ) from None
        except OSError as e:  # a time-out, an unreachable network
            raise ExecutionError(f"cannot reach the Dask scheduler at {addr} within "
                                 f"{self.connect_timeout_s:g} s ({e})") from None

    def _check_workers(self) -> None:
        """Dask's version check, then every connected worker's fingerprint."""
        try:
            self._client.get_versions(check=True)
        except ValueError as e:
            self.close()
            raise ExecutionError(
                f"the Dask cluster at {self.scheduler} runs other versions than this "
                f"client:\n{e}"
            ) from None
        try:
            prints = self._client.run(fingerprint)
        except Exception as e:  # noqa: BLE001 - a worker without the project, say
            self.close()
            raise ExecutionError(
                f"a worker of {self.scheduler} cannot run wsn-ugv ({type(e).__name__}: "
                f"{e}); install this wsn-ugv on every worker (the same requirements.lock)"
            ) from None
        for worker, fp in sorted(prints.items()):
            self._check(worker, fp)

    def _check(self, worker: str, fp: dict[str, Any]) -> None:
        diff = differences(self._fingerprint, fp)
        if diff:
            self.close()
            raise ExecutionError(
                f"worker {worker} runs another build of wsn-ugv or numerical environment, "
                "whose runs would not be the same bit for bit: " + "; ".join(diff)
                + ". Install the same wsn-ugv and requirements.lock there (and restart it)"
            )

    # -- batches ----------------------------------------------------------------------
    def map_unordered(
        self, fn: Callable[[Any], Any], jobs: Sequence[Any]
    ) -> Iterator[tuple[int, Any]]:
        """``(index, fn(jobs[index]))`` for every job, once each, as the runs finish."""
        if not jobs:
            return
        if self._client is not None:
            yield from self._dask(fn, jobs)
        elif (self.jobs or os.cpu_count() or 1) == 1:
            for i, job in enumerate(jobs):
                yield i, _task(fn, job)[2]
        else:
            yield from self._local(fn, jobs)

    def _local(self, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        if self._pool is None:
            n = min(len(jobs), self.jobs or os.cpu_count() or 1)
            _preload()
            self._pool = ProcessPoolExecutor(max_workers=n, initializer=_ignore_sigint)
        futures = {self._pool.submit(_task, fn, job): i for i, job in enumerate(jobs)}
        try:
            for f in as_completed(futures):
                fp, where, result = f.result()
                self._check(where, fp)
                yield futures.pop(f), result
        finally:
            for f in futures:
                f.cancel()

    def _dask(self, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        import uuid
        from concurrent.futures import CancelledError

        from distributed import KilledWorker, as_completed

        batch = uuid.uuid4().hex[:12]
        name = getattr(fn, "__name__", "run")
        keys = [f"wsn-ugv-{name}-{batch}-{i}" for i in range(len(jobs))]
        try:
            futures = self._client.map(_task, [fn] * len(jobs), list(jobs), key=keys)
        except (OSError, CancelledError) as e:
            raise self._lost(0, len(jobs), e) from None
        index = {f.key: i for i, f in enumerate(futures)}
        pending = set(index)
        done = 0
        try:
            for f in as_completed(futures, loop=self._client.loop):
                if f.status == "cancelled" or self._client.status != "running":
                    raise self._lost(done, len(jobs), None)
                try:
                    fp, where, result = f.result()
                except CancelledError as e:
                    raise self._lost(done, len(jobs), e) from None
                except KilledWorker as e:
                    raise ExecutionError(
                        f"a run of this batch killed every worker that tried it ({e}); "
                        "the workers' logs say why (memory?)"
                    ) from None
                self._check(where, fp)
                i = index[f.key]
                if f.key in pending:  # each job once, whatever the cluster went through
                    pending.discard(f.key)
                    done += 1
                    f.release()
                    yield i, result
        finally:
            if pending and self._client is not None and self._client.status == "running":
                try:
                    self._client.cancel([f for f in futures if f.key in pending])
                except Exception:  # noqa: BLE001 - cancelling on the way out, best effort
                    pass

    def _lost(self, done: int, total: int, e: BaseException | None) -> ExecutionError:
        why = f" ({type(e).__name__}: {e})" if e is not None and str(e) else ""
        self.close()
        return ExecutionError(
            f"lost the Dask scheduler at {self.scheduler} after {done} of {total} runs of "
            f"this batch{why}"
        )


#: Systems a worker process keeps built (:func:`kept`): a long-lived Dask worker serves
#: sweep after sweep, and a tuner's configurations are many.
KEEP_SYSTEMS = 32


def kept(cache: dict[Any, Any], key: Any, make: Callable[[], Any]) -> Any:
    """``cache[key]``, made by ``make()`` when missing; the oldest of more than
    :data:`KEEP_SYSTEMS` entries is dropped, so that a worker's memory stays bounded."""
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = make()
        while len(cache) > KEEP_SYSTEMS:
            cache.pop(next(iter(cache)))
    return hit


def add_scheduler_argument(p: Any) -> None:
    """The ``--scheduler ADDRESS`` flag of a command that runs batches (argparse)."""
    p.add_argument(
        "--scheduler", default=None, metavar="ADDRESS",
        help="run on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786; "
        "docs/cluster.md); default: local processes (--jobs)",
    )


def run_jobs(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    scheduler: str | None = None,
    workers: int | None = None,
) -> Iterator[tuple[int, Any]]:
    """One batch on its own :class:`Backend`: ``(index, fn(job))`` as the runs finish."""
    with Backend(scheduler, workers) as b:
        yield from b.map_unordered(fn, jobs)


def in_order(
    results: Iterator[tuple[int, Any]],
    n: int,
    progress: Callable[[int, int], None] | None = None,
) -> list[Any]:
    """The results of :meth:`Backend.map_unordered` in job order (all ``n`` of them);
    ``progress(done, n)`` after each one as it arrives."""
    out: list[Any] = [None] * n
    seen = [False] * n
    for done, (i, r) in enumerate(results, 1):
        out[i], seen[i] = r, True
        if progress:
            progress(done, n)
    missing = [i for i, s in enumerate(seen) if not s]
    if missing:
        raise ExecutionError(f"{len(missing)} of {n} runs gave no result")
    return out


def digest(obj: Any) -> str:
    """A stable digest of a JSON-able value (a configuration, a grid)."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()
