"""Process life-cycle of the wall-clock shells: the flags every process has, and the
run wrapper that turns bad input into exit 2 and I/O errors into exit 1."""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from collections.abc import Callable
from typing import Any

from wsn_io.args import add_config_argument, bind_addr_arg, dest_addr_arg
from wsn_io.keyfiles import add_key_arguments
from wsn_io.transport import add_zenoh_arguments
from wsn_io.viz import add_rerun_arguments

# argparse types for an address to bind (port 0 allowed) and one to send to.
bind_addr = bind_addr_arg
dest_addr = dest_addr_arg


def add_process_arguments(
    p: argparse.ArgumentParser,
    listen: str,
    peer: str,
    listen_help: str,
    peer_help: str,
    out_help: str,
    rt_default: int | None = None,
) -> None:
    """The flags every process shell has: addresses, scenario, config, robot, output folder,
    transport (with the Zenoh flags), the live view (with the Rerun flags) and the key of the
    datagram MAC (``--key-file``/``--insecure``)."""
    p.add_argument(
        "--listen",
        type=bind_addr,
        default=bind_addr(listen),
        help=f"{listen_help} (default {listen})",
    )
    p.add_argument(
        "--peer", type=dest_addr, default=dest_addr(peer), help=f"{peer_help} (default {peer})"
    )
    p.add_argument("--scenario", default="e", help="scenario preset (default e)")
    add_config_argument(p)
    p.add_argument("--robot", default="ugv1", help="robot id (default ugv1)")
    p.add_argument("--out", default=None, help=out_help)
    p.add_argument(
        "--transport",
        choices=["udp", "zenoh"],
        default="udp",
        help="udp (--listen/--peer) or zenoh (keys wsn/ugv/<robot>/...; default udp)",
    )
    add_zenoh_arguments(p, raw_flag=True)
    add_rerun_arguments(p)
    add_key_arguments(p)
    add_realtime_arguments(p, rt_default)


#: The environment variable that replaces a process's default ``--rt-priority`` (N or
#: "off"), e.g. for every child of a demo: ``WSN_UGV_RT_PRIORITY=off wsn-ugv demo``.
RT_PRIORITY_ENV = "WSN_UGV_RT_PRIORITY"


def add_realtime_arguments(p: argparse.ArgumentParser, rt_default: int | None) -> None:
    """``--rt-priority``, ``--cpus`` and ``--host-probe`` (wsn_io.hostprobe)."""
    from wsn_io.args import cpus_arg, rt_priority_arg

    env = os.environ.get(RT_PRIORITY_ENV)
    if env is not None:
        try:
            rt_default = rt_priority_arg(env)
        except argparse.ArgumentTypeError as e:
            p.error(f"{RT_PRIORITY_ENV}: {e}")
    p.add_argument(
        "--rt-priority",
        type=rt_priority_arg,
        default=rt_default,
        metavar="N|off",
        help="run under SCHED_FIFO priority N with the memory locked (mlockall), where "
        f"permitted (one line on stderr when not); default {rt_default or 'off'}",
    )
    p.add_argument("--cpus", type=cpus_arg, metavar="LIST",
                   help="pin the process (and its host probe) to these CPUs, e.g. '0'")
    p.add_argument(
        "--host-probe",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="measure the host's timer wake-up lateness beside the process, same policy and "
        "CPUs; reported as 'host' in the summary (default on)",
    )


def add_stop_when_argument(p: argparse.ArgumentParser, what: str) -> None:
    """``--stop-when FILE``: stop cleanly once FILE is written (see :class:`StopFile`)."""
    p.add_argument(
        "--stop-when",
        metavar="FILE",
        default=None,
        help=f"stop cleanly once FILE is written after this process started, e.g. the base "
        f"station's base_summary.json in a shared folder ({what}; a file left by an earlier "
        f"run does not count)",
    )


class StopFile:
    """A file whose writing ends this process: ``--stop-when``.

    Where no parent process can stop the others (``docker compose up``), the base station's
    summary, written when it is done, tells the sensor node and the proxy that the mission
    is over. Only a file modified after this process started counts, so that one an earlier
    run left in the same folder does not stop a new run at once. ``due()`` is one
    ``stat``; the shells call it at most every ``every_s``.
    """

    def __init__(self, path: str | os.PathLike[str] | None, every_s: float = 0.2) -> None:
        self.path = None if path is None else os.fspath(path)
        self.every_ns = int(every_s * 1e9)
        self.started_wall_ns = time.time_ns()
        self._next_ns = 0

    def due(self, now_ns: int) -> bool:
        """Whether the file has been written since start (checked at most every ``every_s``
        of the monotonic ``now_ns``)."""
        if self.path is None or now_ns < self._next_ns:
            return False
        self._next_ns = now_ns + self.every_ns
        try:
            return os.stat(self.path).st_mtime_ns >= self.started_wall_ns
        except OSError:
            return False

    async def wait(self) -> None:
        """Until the file is due (never, without a path)."""
        if self.path is None:
            await asyncio.Event().wait()
        while not self.due(time.monotonic_ns()):
            await asyncio.sleep(self.every_ns / 1e9)


def die_with_parent() -> None:
    """For ``subprocess.Popen(preexec_fn=...)``: the child gets SIGTERM when the process
    that started it dies, even by SIGKILL (Linux ``prctl(PR_SET_PDEATHSIG)``), so that an
    orchestrator killed mid-run (a test's timeout, an OOM kill) leaves no child holding
    its ports. Runs in the child between fork and exec; a no-op where prctl is missing."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        return
    # The parent may have died between fork and prctl: then no signal would ever come.
    if os.getppid() == 1:
        os.kill(os.getpid(), signal.SIGTERM)


def run_process(name: str, make: Callable[[], Any]) -> int:
    """Build a process shell and run its ``run()`` coroutine; exit 2 on bad input, 1 on I/O."""
    try:
        proc = make()
    except ValueError as e:  # ConfigError is a ValueError
        print(f"{name}: error: {e}", file=sys.stderr)
        return 2
    from common.plugins import PluginError

    try:
        return asyncio.run(proc.run())
    except PluginError as e:  # a plug-in that failed to build: said, not a traceback
        print(f"{name}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        return 1


