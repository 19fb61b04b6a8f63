"""A Dask cluster on loopback for the tests and benchmarks/bench_scale.py: a ``dask
scheduler`` and ``dask worker`` processes, every socket on 127.0.0.1, on ports the
kernel picks (the scheduler's is read back from its --scheduler-file)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

DASK = Path(sys.executable).with_name("dask")


class Cluster:
    """A scheduler and workers as separate processes, every socket on 127.0.0.1."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.procs: dict[str, subprocess.Popen] = {}
        folder.mkdir(parents=True, exist_ok=True)
        info = folder / "scheduler.json"
        self.procs["scheduler"] = self._spawn(
            "scheduler", [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0",
                          "--no-dashboard", "--scheduler-file", str(info)])
        deadline = time.monotonic() + 60
        while not info.exists() or not info.read_text().strip():
            assert time.monotonic() < deadline, self.log("scheduler")
            assert self.procs["scheduler"].poll() is None, self.log("scheduler")
            time.sleep(0.05)
        self.address = json.loads(info.read_text())["address"]
        assert self.address.startswith("tcp://127.0.0.1:")

    def _spawn(self, name: str, argv: list) -> subprocess.Popen:
        log = open(self.folder / f"{name}.log", "w")  # noqa: SIM115 - the process keeps it
        return subprocess.Popen([str(a) for a in argv], stdout=log, stderr=subprocess.STDOUT,
                                cwd=self.folder)

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text()[-3000:]

    def worker(self, name: str, *extra: str) -> None:
        self.procs[name] = self._spawn(
            name, [DASK, "worker", self.address, "--name", name, "--nthreads", "1",
                   "--no-nanny", "--no-dashboard", "--host", "127.0.0.1",
                   "--local-directory", self.folder / name, *extra])

    def wait_workers(self, n: int, timeout: float = 90) -> dict[str, str]:
        """Worker address -> name, once n workers are connected."""
        from distributed import Client

        with Client(self.address, timeout=30, set_as_default=False) as c:
            c.wait_for_workers(n, timeout=timeout)
            return {a: w["name"] for a, w in c.scheduler_info()["workers"].items()}

    def processing(self) -> dict[str, int]:
        """Worker name -> the runs the scheduler has it working on."""
        from distributed import Client

        with Client(self.address, timeout=30, set_as_default=False) as c:
            names = {a: w["name"] for a, w in c.scheduler_info()["workers"].items()}
            return {names[a]: len(ks) for a, ks in c.processing().items() if a in names}

    def kill(self, name: str) -> None:
        self.procs[name].send_signal(signal.SIGKILL)
        self.procs[name].wait(30)

    def stop(self) -> None:
        # A test's cluster holds nothing to keep: a worker told to stop politely waits
        # for its scheduler's goodbye for many seconds.
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
        for p in self.procs.values():
            p.wait(20)

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
