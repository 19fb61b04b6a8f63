"""The host's own timing limit, measured beside a wall-clock process in the same run.

No user-space loop wakes up more precisely than the host lets a timer wake up, so a run's added
error (netem) or actuation lateness (sensor node) is stated beside the wake-up lateness of a
timer of the same kind, under the same policy, on the same CPUs, at the same moment.
:class:`HostProbe` runs one child process per CPU the caller may run on (a child, so that the
parent's own work and GIL are never measured; one per CPU, because the host delays and steals
each vCPU on its own), pinned to it, one SCHED_FIFO level above the caller (so the caller's
spin is not counted as the host's), each waking on an absolute timerfd every ``period_s``
through epoll and recording how late.  A wake-up later than ``stall_threshold_ms`` is a host
stall, its window kept; the parent adds the steal of its CPUs from /proc/stat.
:meth:`HostProbe.summary` is the ``host`` object of the summaries and ``netem_stats.json``;
:func:`host_ratio` and :func:`host_limited` turn it into the figures a run is judged by
(docs/design.md, "Real time on a noisy host").  Run as a script for the child, this file
imports only the standard library, so the child starts in a few tens of ms.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import select
import subprocess
import sys
import time
from typing import Any

__all__ = [
    "HostProbe",
    "host_ratio",
    "host_limited",
    "HOST_NOISE_SHARE",
    "apply_realtime",
    "undo_realtime",
]

#: A run is ``host_limited`` when the host timer's p99 exceeds this share of the mean delay.
HOST_NOISE_SHARE = 0.05
# Histogram of the lateness in 1 us bins up to this bound (exact p50/p99 in bounded memory,
# however long the run); later wake-ups are kept one by one (they are stalls or near).
_HIST_US = 20_000
_MAX_WINDOWS = 1000
#: At most this many CPUs get a probe child each.
MAX_PROBE_CPUS = 4


def _child(period_ns: int, threshold_ns: int, fifo: int, cpu: int) -> int:
    """The probe's loop: until stdin closes, then one JSON line on stdout."""
    if cpu >= 0:
        os.sched_setaffinity(0, {cpu})
    if fifo > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
        except OSError:
            pass
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)

    class Ts(ctypes.Structure):
        _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]

    class Its(ctypes.Structure):
        _fields_ = [("it_interval", Ts), ("it_value", Ts)]

    libc.prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK 1 ns, as the parents' loops
    fd = libc.timerfd_create(1, os.O_NONBLOCK | os.O_CLOEXEC)  # CLOCK_MONOTONIC
    if fd < 0:
        print(json.dumps({"error": "timerfd_create failed"}), flush=True)
        return 1
    spec = Its()
    ep = select.epoll()
    ep.register(fd, select.EPOLLIN)
    ep.register(sys.stdin.fileno(), select.EPOLLIN | select.EPOLLHUP)
    hist = [0] * _HIST_US
    big: list[int] = []
    windows: list[list[int]] = []
    n = n_stalls = 0
    stall_total = late_max = 0
    mono = time.monotonic_ns
    cpu0, t0 = time.process_time(), mono()
    prev = t0
    deadline = t0 + period_ns
    stdin_fd = sys.stdin.fileno()
    running = True
    print("ready", flush=True)
    while running:
        spec.it_value.tv_sec, spec.it_value.tv_nsec = divmod(deadline, 1_000_000_000)
        libc.timerfd_settime(fd, 1, ctypes.byref(spec), None)  # TFD_TIMER_ABSTIME
        fired = False
        while not fired:
            for efd, _ in ep.poll():
                if efd == stdin_fd:
                    running = False
                elif efd == fd:
                    fired = True
            if not running:
                break
        if not running:
            break
        now = mono()
        try:
            os.read(fd, 8)
        except BlockingIOError:
            pass
        late = now - deadline
        n += 1
        us = late // 1000
        if 0 <= us < _HIST_US:
            hist[us] += 1
        else:
            big.append(max(late, 0))
        if late > late_max:
            late_max = late
        if late > threshold_ns:
            n_stalls += 1
            stall_total += late
            if len(windows) < _MAX_WINDOWS:
                windows.append([prev, now])
        prev = now
        # Skip missed periods rather than firing a burst after a stall.
        deadline += period_ns * max(1, (now - deadline) // period_ns + 1)
    up = mono() - t0
    out = {
        "n": n, "hist": {str(i): c for i, c in enumerate(hist) if c}, "big_ns": big[:10_000],
        "big_n": len(big), "max_ns": late_max, "stalls": n_stalls, "stall_total_ns": stall_total,
        "windows_ns": windows, "cpu_s": time.process_time() - cpu0, "uptime_s": up / 1e9,
    }
    print(json.dumps(out), flush=True)
    return 0


def _merge(results: list[dict[str, Any]]) -> dict[str, Any]:
    """One result of the children's: their samples pooled (a wake-up on any probed CPU)."""
    hist: dict[str, int] = {}
    for r in results:
        for k, c in r["hist"].items():
            hist[k] = hist.get(k, 0) + c
    windows = sorted(w for r in results for w in r["windows_ns"])[:_MAX_WINDOWS]
    return {
        "n": sum(r["n"] for r in results),
        "hist": hist,
        "big_ns": [v for r in results for v in r["big_ns"]],
        "max_ns": max(r["max_ns"] for r in results),
        "stalls": sum(r["stalls"] for r in results),
        "stall_total_ns": sum(r["stall_total_ns"] for r in results),
        "windows_ns": windows,
        "cpu_s": sum(r["cpu_s"] for r in results),
        "uptime_s": max(r["uptime_s"] for r in results),
        "children": len(results),
        "per_cpu": {
            str(r["cpu"]): {"n": r["n"], "p99_us": _percentile_us(r["hist"], r["big_ns"],
                                                                  r["n"], 0.99),
                            "stalls": r["stalls"]}
            for r in results
        },
    }


def _percentile_us(hist: dict[str, int], big_ns: list[int], n: int, q: float) -> float | None:
    """The q-quantile (0..1) in us of the histogram (1 us bins) plus the large values."""
    if n <= 0:
        return None
    rank = q * (n - 1)
    seen = 0
    for b in sorted(int(k) for k in hist):
        seen += hist[str(b)]
        if seen > rank:
            return b + 0.5
    big = sorted(big_ns)
    i = min(len(big) - 1, max(0, int(rank) - seen + 1))
    return big[i] / 1e3 if big else None


def _cpu_jiffies(cpus: set[int] | None) -> tuple[int, int] | None:
    """(steal, total) jiffies over ``cpus`` (all if None) from /proc/stat."""
    try:
        steal = total = 0
        with open("/proc/stat") as f:
            for line in f:
                if not line.startswith("cpu"):
                    break
                name, *vals = line.split()
                if name == "cpu":
                    if cpus is None:
                        v = [int(x) for x in vals]
                        return v[7], sum(v[:8])
                    continue
                if cpus is None or int(name[3:]) in cpus:
                    v = [int(x) for x in vals]
                    steal += v[7]
                    total += sum(v[:8])
        return steal, total
    except (OSError, ValueError, IndexError):
        return None


def _policy() -> tuple[str, int]:
    try:
        pol = os.sched_getscheduler(0)
        prio = os.sched_getparam(0).sched_priority
    except (OSError, AttributeError):
        return "unknown", 0
    names = {getattr(os, n, -1): n[6:].lower() for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR",
                                                           "SCHED_BATCH", "SCHED_IDLE")}
    return names.get(pol, str(pol)), prio


class HostProbe:
    """A timer wake-up probe beside the calling process (see the module docstring).

    ``start()`` after the caller has set its own scheduling policy and CPU affinity (the
    children follow both); ``stop()`` ends them and returns :meth:`summary`.  If no child can
    be started the summary says so (``error``) rather than failing the run.
    """

    def __init__(
        self, period_s: float = 0.002, stall_threshold_ms: float = 5.0,
        fifo: int | None = None,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_ns = int(period_s * 1e9)
        self.threshold_ns = int(stall_threshold_ms * 1e6)
        self._procs: list[subprocess.Popen[str]] = []
        self._probe_cpus: list[int | None] = []
        self._result: dict[str, Any] | None = None
        self._error: str | None = None
        self._j0: tuple[int, int] | None = None
        self._cpus: set[int] | None = None
        self._policy = ("unknown", 0)
        self._steal: float | None = None
        # Probe as if the caller ran under SCHED_FIFO ``fifo`` (a harness beside another
        # process, e.g. the benchmark beside a proxy of an older version).
        self._fifo_as = fifo

    def start(self) -> None:
        """Start the children on the caller's policy, priority and CPUs: one pinned to each
        CPU the caller may run on (up to MAX_PROBE_CPUS), since the host steals and delays
        each vCPU on its own and the caller's loop runs on whichever it is given."""
        try:
            self._cpus = set(os.sched_getaffinity(0))
        except (OSError, AttributeError):
            self._cpus = None
        self._policy = _policy()
        self._j0 = _cpu_jiffies(self._cpus)
        # Under SCHED_FIFO one level above the caller: at the same level the probe would wait
        # whenever the caller itself runs (spins, sends), and report the caller's own work as
        # the host's; one level up it sees only what the host and other RT work do to a timer
        # on these CPUs, at the cost of preempting the caller for ~10 us per wake-up.
        if self._fifo_as is not None:
            self._policy = ("fifo", self._fifo_as)
        pol, prio = self._policy
        fifo = min(prio + 1, 99) if pol in ("fifo", "rr") else 0
        self.probe_priority = fifo or prio
        cpus: list[int | None] = (
            sorted(self._cpus)[:MAX_PROBE_CPUS] if self._cpus else [None]
        )
        for cpu in cpus:
            try:
                p = subprocess.Popen(
                    [sys.executable, "-S", "-E", os.path.abspath(__file__), "--child",
                     str(self.period_ns), str(self.threshold_ns), str(fifo),
                     str(-1 if cpu is None else cpu)],
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                    text=True, close_fds=True,
                )
            except OSError as e:
                self._error = f"cannot start the host probe: {e}"
                break
            self._procs.append(p)
            self._probe_cpus.append(cpu)
        # Wait for their first period: they measure the whole of what follows.
        for p in self._procs:
            assert p.stdout is not None
            if not select.select([p.stdout], [], [], 10.0)[0] or \
                    p.stdout.readline().strip() != "ready":
                self._error = "the host probe did not start within 10 s"

    @property
    def running(self) -> bool:
        """True between :meth:`start` and :meth:`stop` while a child lives."""
        return any(p.poll() is None for p in self._procs)

    @property
    def pids(self) -> list[int]:
        """The children's process ids, one per probed CPU."""
        return [p.pid for p in self._procs]

    def stop(self) -> dict[str, Any]:
        """End the children (they report on stdin's close) and return :meth:`summary`."""
        if self._procs and self._result is None:
            procs, self._procs = self._procs, []
            j1 = _cpu_jiffies(self._cpus)
            results = []
            for p, cpu in zip(procs, self._probe_cpus, strict=True):
                try:
                    out, _ = p.communicate(input="", timeout=10)
                    r = json.loads(out.strip().splitlines()[-1])
                    if "error" not in r:
                        r["cpu"] = cpu
                        results.append(r)
                    else:
                        self._error = r["error"]
                except (subprocess.TimeoutExpired, ValueError, IndexError, OSError) as e:
                    p.kill()
                    p.wait()
                    self._error = f"host probe gave no result: {e!r}"
            if results:
                self._result = _merge(results)
            if self._j0 is not None and j1 is not None and j1[1] > self._j0[1]:
                self._steal = 100.0 * (j1[0] - self._j0[0]) / (j1[1] - self._j0[1])
        return self.summary()

    def summary(self) -> dict[str, Any]:
        """The ``host`` object (see the module docstring); ``error`` if there is none."""
        if self._result is None or "error" in self._result:
            return {"error": self._error or (self._result or {}).get("error", "not run")}
        r = self._result
        n = r["n"]
        hist, big = r["hist"], r["big_ns"]
        up = r["uptime_s"]
        pol, prio = self._policy
        return {
            "timer_wake_us": {
                "n": n,
                "p50": _percentile_us(hist, big, n, 0.50),
                "p99": _percentile_us(hist, big, n, 0.99),
                # For a product figure over few samples: the p99 of 30 actuations is about
                # their maximum, which the host's p99 is exceeded by in a quarter of runs of
                # the same distribution; its p99.9 in 3 %.
                "p99_9": _percentile_us(hist, big, n, 0.999),
                "max": r["max_ns"] / 1e3 if n else None,
            },
            "steal_percent": self._steal,
            "stalls": {
                "count": r["stalls"],
                "total_ms": r["stall_total_ns"] / 1e6,
                "max_ms": (r["max_ns"] / 1e6) if r["stalls"] else 0.0,
                "threshold_ms": self.threshold_ns / 1e6,
                # The share of the run's time the host held a probe off for a stall (the
                # mean over the probed CPUs).
                "share": (r["stall_total_ns"] / 1e9 / up / r["children"]) if up > 0 else None,
                "windows_ns": r["windows_ns"],
            },
            "probe": {
                "period_us": self.period_ns / 1e3,
                # All the children together, in % of one core.
                "cpu_percent": 100.0 * r["cpu_s"] / up if up > 0 else None,
                "policy": pol,
                "priority": getattr(self, "probe_priority", prio),
                "caller_priority": prio,
                "cpus": sorted(self._cpus) if self._cpus is not None else None,
                "uptime_s": up,
                "per_cpu": r["per_cpu"],
            },
        }

    def stall_windows(self) -> list[tuple[int, int]]:
        """Every recorded host stall as (start_ns, end_ns) of CLOCK_MONOTONIC (up to 1000)."""
        if self._result is None or "windows_ns" not in self._result:
            return []
        return [(a, b) for a, b in self._result["windows_ns"]]


def host_ratio(product_p99_us: float | None, host: dict[str, Any]) -> float | None:
    """``product p99 / host timer_wake p99`` of the same run (None when either is missing)."""
    tw = host.get("timer_wake_us") or {}
    hp = tw.get("p99")
    if product_p99_us is None or hp is None or hp <= 0:
        return None
    return float(product_p99_us) / float(hp)


def host_limited(
    host: dict[str, Any], mean_delay_s: float | None, share: float = HOST_NOISE_SHARE
) -> dict[str, Any]:
    """Whether the host's noise (its timer p99) exceeded ``share`` of the mean delay:
    ``{"host_limited": bool, "host_noise_share": figure, "host_noise_limit": share}``."""
    tw = host.get("timer_wake_us") or {}
    hp = tw.get("p99")
    if hp is None or not mean_delay_s:
        return {"host_limited": None, "host_noise_share": None, "host_noise_limit": share}
    figure = hp * 1e-6 / mean_delay_s
    return {"host_limited": bool(figure > share), "host_noise_share": figure,
            "host_noise_limit": share}


_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4
_PREVIOUS: dict[int, tuple[int, Any, set[int]]] = {}


def apply_realtime(
    who: str, priority: int | None, cpus: set[int] | None = None, lock: bool = True
) -> dict[str, Any]:
    """SCHED_FIFO ``priority`` (None: leave the policy), ``mlockall`` (pages locked as they
    fault, so no page-in ever lands on a release) and CPU affinity ``cpus``, each where
    permitted; one line on stderr for each that is not.  Returns what took effect."""
    got: dict[str, Any] = {"rt_priority": None, "mlockall": False, "cpus": None}
    try:
        _PREVIOUS[id(got)] = (os.sched_getscheduler(0), os.sched_getparam(0),
                              os.sched_getaffinity(0))
    except (OSError, AttributeError):
        pass
    if priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            got["rt_priority"] = priority
        except (OSError, AttributeError) as e:
            print(f"{who}: note: no SCHED_FIFO {priority} ({e}); running at normal priority, "
                  "so other processes can delay its timers", file=sys.stderr)
    if lock:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            rc = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT)
            if rc != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            got["mlockall"] = True
        except (OSError, AttributeError) as e:
            print(f"{who}: note: no mlockall ({e}); a page fault can delay a release",
                  file=sys.stderr)
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
            got["cpus"] = sorted(cpus)
        except (OSError, AttributeError, ValueError) as e:
            print(f"{who}: note: cannot pin to CPUs {sorted(cpus)} ({e})", file=sys.stderr)
    return got


def undo_realtime(got: dict[str, Any]) -> None:
    """Back to the policy, priority and CPUs from before :func:`apply_realtime` returned
    ``got``, and unlock the memory: for a caller that ran a shell in-process (a test, an
    embedding program) and goes on."""
    prev = _PREVIOUS.pop(id(got), None)
    if got.get("mlockall"):
        try:
            ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").munlockall()
        except (OSError, AttributeError):
            pass
    if prev is None:
        return
    policy, param, cpus = prev
    try:
        os.sched_setscheduler(0, policy, param)
        os.sched_setaffinity(0, cpus)
    except OSError:
        pass


if __name__ == "__main__" and sys.argv[1:2] == ["--child"]:
    sys.exit(_child(*(int(a) for a in sys.argv[2:6])))
