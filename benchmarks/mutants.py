"""A mutation audit of the fast tier (issue 23, item 6): does `make check` catch the bugs it
exists for?

:data:`MUTANTS` is the list, as data: each a realistic one-line bug of the newest code (the
file, the exact text it replaces, the new text, what kind of bug it is, and the tests that
should kill it quickly). For each, the audit copies the project's files (``git ls-files``,
tracked and new) to a scratch folder once, plants the mutant there (never in the tree it
runs from), runs its targeted tests with ``-x`` and, if they pass, the whole fast tier
(make check's: ``-m "not wallclock and not live" -x -p no:randomly``), with ``PYTHONPATH``
at the scratch copy and this interpreter (the venv's), then puts the file back. A mutant
whose old text is not found exactly once is refused before anything runs, so the list
cannot rot silently
(tests/test_mutants.py checks that every one still applies, in the fast tier).

    .venv/bin/python benchmarks/mutants.py                # every mutant
    .venv/bin/python benchmarks/mutants.py --only a-repeated-switch-slot,f-t-dof
    .venv/bin/python benchmarks/mutants.py --check        # only that each one applies

Before the first mutant of each stage, the same tests run on the unmutated copy: a test
red there cannot tell a mutant from the tree, so it is deselected from every run, named on
the last line and in the report, and the audit does not pass until it is fixed (found so:
the byte golden of tests/base_station/test_checkpoint_compat.py, red on this CPU kind,
would otherwise have "killed" every mutant that reached the fast tier).

Prints one line per mutant and the kill rate, and writes ``runs/mutants/report.json``
(``--out``): per mutant killed / survived / error, the stage (targeted or fast tier) and the
test that killed it. Exit status 0 when the kill rate reaches ``--goal`` (0.95), no mutant
errored and no test was red on the unmutated copy; 1 otherwise; 2 for a list that does not
apply or a baseline that could not run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FAST = ["-m", "not wallclock and not live"]
BASE_ARGS = ["-q", "-x", "-p", "no:randomly", "-p", "no:cacheprovider"]


@dataclass(frozen=True)
class Mutant:
    """One planted bug: in ``file`` (relative to the project root), ``old`` (found exactly
    once) becomes ``new``; ``what`` says what kind of bug; ``tests`` are the test paths or
    node ids that should kill it quickly (the whole fast tier runs if they do not)."""

    id: str
    file: str
    old: str
    new: str
    what: str
    tests: tuple[str, ...] = ()


class MutantError(ValueError):
    """A mutant that does not apply (its old text is not found exactly once)."""


def apply(m: Mutant, text: str) -> str:
    """``text`` with the mutant planted; MutantError unless its old text occurs once."""
    n = text.count(m.old)
    if n != 1:
        raise MutantError(f"{m.id}: the old text occurs {n} times in {m.file}, not once: "
                          f"{m.old!r:.120}")
    if m.old == m.new:
        raise MutantError(f"{m.id}: the new text is the old one")
    return text.replace(m.old, m.new)


def check_all(
    root: Path = ROOT, mutants: list[Mutant] | None = None, targeted: bool = True
) -> list[str]:
    """What is wrong with the list against the tree at ``root`` (empty: every mutant
    applies, its ids are unique and, with ``targeted``, its targeted test files exist)."""
    problems = []
    seen = set()
    for m in MUTANTS if mutants is None else mutants:
        if m.id in seen:
            problems.append(f"{m.id}: a second mutant with this id")
        seen.add(m.id)
        path = root / m.file
        if not path.is_file():
            problems.append(f"{m.id}: no file {m.file}")
            continue
        try:
            mutated = apply(m, path.read_text())
        except MutantError as e:
            problems.append(str(e))
            continue
        if m.file.endswith(".py"):
            try:
                compile(mutated, m.file, "exec")
            except SyntaxError as e:
                problems.append(f"{m.id}: the mutant does not compile ({e})")
        for t in m.tests if targeted else ():
            if not (root / t.split("::")[0]).exists():
                problems.append(f"{m.id}: no test file {t}")
    return problems


# -- the list -----------------------------------------------------------------------------
# a-h: the kinds the audit of issue 23 found uncaught; the rest planted since, across the
# newest code (cores, floor, app). Each old text is exact, whitespace included.
MUTANTS: list[Mutant] = [
    Mutant(
        "a-repeated-switch-slot", "base_station/checkpoint.py",
        "if slots != sorted(slots) or len(set(slots)) != len(slots):",
        "if slots != sorted(slots):",
        "the checkpoint validator lets a repeated switch slot through",
        ("tests/base_station/test_checkpoint_validation.py",),
    ),
    Mutant(
        "a2-ledger-duplicate-switch", "base_station/inputs.py",
        "        i = bisect.bisect_left(self.slots, first)",
        "        i = bisect.bisect_right(self.slots, first)",
        "the actuator ledger adds a second switch at a known slot instead of replacing it",
        ("tests/base_station/test_checkpoint_validation.py", "tests/base_station/test_inputs.py"),
    ),
    Mutant(
        "b-backlog-epoch-ignored", "base_station/station.py",
        "if newest is None or (msg.epoch, msg.k) > (newest[0].epoch, newest[0].k):",
        "if newest is None or msg.k > newest[0].k:",
        "the backlog's newest measurement judged by k alone across a sensor reboot",
        ("tests/base_station/test_backlog_epochs.py",),
    ),
    Mutant(
        "c-fingerprint-missing-key", "wsn_ugv/app/execution.py",
        "    for k in sorted(set(mine) | set(theirs)):",
        "    for k in sorted(theirs):",
        "the worker build check passes a fingerprint that lacks a key",
        ("tests/wsn_ugv/app/test_execution_fingerprint.py",),
    ),
    Mutant(
        "d-tune-grouping", "wsn_ugv/app/tune.py",
        "    jobs = [(dict(c), s) for c in candidates for s in seeds]",
        "    jobs = [(dict(c), s) for s in seeds for c in candidates]",
        "tune groups the runs to the wrong candidate (several candidates and seeds)",
        ("tests/wsn_ugv/app/test_tune_grouping.py",),
    ),
    Mutant(
        "e-rate-bucket-1000x", "netem/bucket.py",
        "self.tokens + dt * self.rate_per_s / 1e9",
        "self.tokens + dt * self.rate_per_s / 1e6",
        "the --max-rate token bucket refills 1000x too fast",
        ("tests/netem/test_rate_bucket.py",),
    ),
    Mutant(
        "f-t-dof", "common/stats.py",
        "stats.t.ppf(0.5 + level / 2, len(x) - 1)",
        "stats.t.ppf(0.5 + level / 2, len(x))",
        "the t-interval with n degrees of freedom instead of n - 1",
        ("tests/common/test_stats_interval.py",),
    ),
    Mutant(
        "g-sensor-u-max-loosened", "sensor_node/node.py",
        "if float(np.max(np.abs(actions))) > self.buffer.u_max * (1 + 1e-9):",
        "if float(np.max(np.abs(actions))) > 2 * self.buffer.u_max:",
        "the sensor's plausibility bound on a received action loosened to twice u_max",
        ("tests/sensor_node/test_control_plausibility.py",),
    ),
    Mutant(
        "h-reconfigure-drops-cap", "netem/stages.py",
        "            law = ShiftedExponentialDelay(params.eta, params.phi, params.cap)",
        "            law = ShiftedExponentialDelay(params.eta, params.phi,\n"
        "                                          params.cap if 'cap' in mine else None)",
        "a live reconfiguration of eta or phi drops the delay cap",
        ("tests/netem/test_reconfigure_keeps.py",),
    ),
    # -- planted across the newest code ----------------------------------------------------
    Mutant(
        "replay-window-off-by-one", "common/auth.py",
        "        if d >= self.size:\n            return f\"seq {seq} is {d} behind",
        "        if d > self.size:\n            return f\"seq {seq} is {d} behind",
        "the replay window one entry longer than its bitmap (a replay at its edge passes)",
        ("tests/common/test_auth.py",),
    ),
    Mutant(
        "replay-window-top-again", "common/auth.py",
        "        if seq > self.top:\n            return None",
        "        if seq >= self.top:\n            return None",
        "the newest (epoch, seq) accepted a second time (a wrong comparison)",
        ("tests/common/test_auth.py",),
    ),
    Mutant(
        "replay-window-forgets-late", "common/auth.py",
        "        else:\n            self.bits |= 1 << (self.top - seq)",
        "        else:\n            pass",
        "a late datagram inside the window is not recorded (a forgotten state update)",
        ("tests/common/test_auth.py",),
    ),
    Mutant(
        "station-t0-wrong-way", "base_station/station.py",
        "        if self._t0_ns is None or t0 < self._t0_ns:",
        "        if self._t0_ns is None or t0 > self._t0_ns:",
        "the time reference t0 raised by a later measurement instead of lowered",
        ("tests/base_station/test_station_edges.py",),
    ),
    Mutant(
        "station-lead-same-sample", "base_station/station.py",
        "if lead is not None and k > lead[1] and abs(cand - lead[0]) <= slack:",
        "if lead is not None and k >= lead[1] and abs(cand - lead[0]) <= slack:",
        "the same far-ahead sample twice taken for a second one on its timeline",
        ("tests/base_station/test_station_edges.py",),
    ),
    Mutant(
        "station-superseded-not-counted", "base_station/station.py",
        "        self.stats.superseded += 1\n",
        "",
        "a superseded measurement of a backlog not counted",
        ("tests/base_station/test_backlog_epochs.py", "tests/base_station/test_restarts.py"),
    ),
    Mutant(
        "station-resync-keeps-mission", "base_station/station.py",
        "        self._fresh_mission()\n        self.sensor_epoch = int(sensor_epoch)",
        "        self.sensor_epoch = int(sensor_epoch)",
        "a sensor reboot served from the old mission's state (a forgotten reset on restart)",
        ("tests/base_station/test_backlog_epochs.py", "tests/base_station/test_restarts.py"),
    ),
    Mutant(
        "station-history-one-short", "base_station/station.py",
        "        if len(self._history) > self.history_len:\n            del self._history[0]",
        "        if len(self._history) >= self.history_len:\n            del self._history[0]",
        "the disorder history keeps one measurement fewer than filter.history",
        ("tests/base_station/test_station_edges.py",),
    ),
    Mutant(
        "ledger-switch-at-sample-refused", "base_station/inputs.py",
        "if kp <= k and kp * N <= first <= k * N:",
        "if kp <= k and kp * N <= first < k * N:",
        "a switch at the measurement's own sampling slot ignored (off by one)",
        ("tests/base_station/test_inputs.py",),
    ),
    Mutant(
        "ledger-expected-own-sample", "base_station/inputs.py",
        "        older = [q for q in self.sent if q < k]\n        if not older or D <= 0:",
        "        older = [q for q in self.sent if q <= k]\n        if not older or D <= 0:",
        "the inputs expected until sample k's packet arrives taken from that packet itself",
        ("tests/base_station/test_station_edges.py",),
    ),
    Mutant(
        "ledger-prune-in-force", "base_station/inputs.py",
        "        for q in [q for q in sent if q < keep]:",
        "        for q in [q for q in sent if q <= keep]:",
        "pruning forgets the packet in force (off by one)",
        ("tests/base_station/test_inputs.py", "tests/base_station/test_station.py"),
    ),
    Mutant(
        "play-delay-repeat-counted", "base_station/play_delay.py",
        "        if kp <= self._last_kp:\n            return",
        "        if kp < self._last_kp:\n            return",
        "a repeated switch report counted again as a play delay",
        ("tests/base_station/test_play_delay.py",),
    ),
    Mutant(
        "play-delay-restore-forgets-kp", "base_station/play_delay.py",
        "        self._seen.extend(samples)\n        self._last_kp = int(last_kp)",
        "        self._seen.extend(samples)",
        "a restored station forgets the newest packet counted (a forgotten state on restart)",
        ("tests/base_station/test_play_delay.py", "tests/base_station/test_checkpoint_fields.py"),
    ),
    Mutant(
        "checkpoint-drops-accepted", "base_station/station.py",
        "        self.decoder.accepted = state.accepted\n",
        "",
        "a restore drops the decoder's accepted count (a dropped field)",
        ("tests/base_station/test_checkpoint_fields.py",),
    ),
    Mutant(
        "checkpoint-drops-t0-lead", "base_station/checkpoint.py",
        '        "t0_lead": None if s.t0_lead is None else list(s.t0_lead),',
        '        "t0_lead": None,',
        "a checkpoint drops the second timeline candidate (a dropped field in a copy)",
        ("tests/base_station/test_checkpoint_fields.py",),
    ),
    Mutant(
        "sensor-next-slot", "sensor_node/node.py",
        "        next_slot = self.slot + (1 if self._acted is not None else 0)",
        "        next_slot = self.slot",
        "a packet arriving between act() and advance() taken for the slot already acted",
        ("tests/sensor_node/test_packet_between_act_and_advance.py",),
    ),
    Mutant(
        "buffer-equal-kp-accepted", "sensor_node/actuator_buffer.py",
        "        if newest is not None and kp <= newest:",
        "        if newest is not None and kp < newest:",
        "a duplicate of the packet in the buffer accepted again (a wrong comparison)",
        ("tests/sensor_node/test_actuator_buffer.py",),
    ),
    Mutant(
        "buffer-log-one-more", "sensor_node/actuator_buffer.py",
        "            if first <= since_slot:\n                break",
        "            if first < since_slot:\n                break",
        "the switch log reports one switch before the one in force at its start",
        ("tests/sensor_node/test_actuator_buffer.py",),
    ),
    Mutant(
        "watchdog-stop-not-counted", "sensor_node/watchdog.py",
        "            self.safe_stops += 1\n",
        "",
        "a safe stop not counted",
        ("tests/sensor_node/test_watchdog.py",),
    ),
    Mutant(
        "link-tie-reordered", "netem/link.py",
        "                if prev is not None and release < prev:",
        "                if prev is not None and release <= prev:",
        "two datagrams released at the same instant counted as reordered",
        ("tests/netem/test_link.py", "tests/netem/test_impairments.py"),
    ),
    Mutant(
        "link-due-now-held", "netem/link.py",
        "        while heap and heap[0][0] <= due:",
        "        while heap and heap[0][0] < due:",
        "a datagram due exactly now held to the next timer (off by one)",
        ("tests/netem/test_link.py", "tests/netem/test_engine.py"),
    ),
    Mutant(
        "rate-queue-off-by-one", "netem/stages.py",
        "            if limit is not None and held >= limit:",
        "            if limit is not None and held > limit:",
        "the rate stage's queue holds one datagram more than queue_packets (off by one)",
        ("tests/netem/test_rate_stage.py",),
    ),
    Mutant(
        "rate-tail-not-updated", "netem/stages.py",
        "            if self._tail_ns is None or out > self._tail_ns:\n"
        "                self._tail_ns = out\n",
        "",
        "the rate stage forgets the queue's tail: datagrams overlap on the link",
        ("tests/netem/test_rate_stage.py",),
    ),
    Mutant(
        "stage-field-undeclared", "netem/stages.py",
        '    FIELDS = ("gemodel",)',
        "    FIELDS = ()",
        "a LinkParams field no stage declares (validated, then not applied)",
        ("tests/netem/test_stages.py",),
    ),
    Mutant(
        "bucket-backwards-credited", "netem/bucket.py",
        "        if dt > 0:",
        "        if dt != 0:",
        "a clock going backwards takes tokens back and credits the interval again",
        ("tests/netem/test_rate_bucket.py",),
    ),
    Mutant(
        "loss-one-accepted", "common/link_params.py",
        "    if not (math.isfinite(f) and 0.0 <= f < 1.0):",
        "    if not (math.isfinite(f) and 0.0 <= f <= 1.0):",
        "a loss probability of 1 accepted (a link that never delivers)",
        ("tests/common/test_link_params.py",),
    ),
    Mutant(
        "soak-completion-boundary", "wsn_ugv/app/soak/limits.py",
        "    if c is None or c < COMPLETION_LIMIT or m is None or j1_first is None:",
        "    if c is None or c <= COMPLETION_LIMIT or m is None or j1_first is None:",
        "a point completing exactly the criterion's 95 % fails it",
        ("tests/wsn_ugv/app/test_soak.py",),
    ),
    Mutant(
        "soak-limit-continues", "wsn_ugv/app/soak/limits.py",
        "        if not good:\n            break\n        last = v",
        "        if not good:\n            continue\n        last = v",
        "a value that passes again after a failure taken for the limit",
        ("tests/wsn_ugv/app/test_soak.py",),
    ),
    Mutant(
        "soak-two-axes-swapped", "wsn_ugv/app/soak/limits.py",
        "            return (v, w) if i == 0 else (w, v)",
        "            return (w, v) if i == 0 else (v, w)",
        "the limit along one axis read with the two axes' values swapped",
        ("tests/wsn_ugv/app/test_soak.py",),
    ),
    Mutant(
        "soak-resume-last-seed", "wsn_ugv/app/soak/resume.py",
        '        if row["seed"] is None or not 1 <= row["seed"] <= seeds:',
        '        if row["seed"] is None or not 1 <= row["seed"] < seeds:',
        "a resumed soak refuses the rows of its last seed (off by one)",
        ("tests/wsn_ugv/app/test_soak_resume.py",),
    ),
    Mutant(
        "soak-resume-torn-line", "wsn_ugv/app/soak/resume.py",
        '        keep = data.rfind(b"\\n") + 1',
        '        keep = data.rfind(b"\\n")',
        "a resumed soak cuts the line end before a torn line (off by one)",
        ("tests/wsn_ugv/app/test_soak_resume.py",),
    ),
    Mutant(
        "find-limit-invalid-sticks", "wsn_ugv/app/find_limit.py",
        "        else:\n            hi, hi_invalid = mid, False",
        "        else:\n            hi = mid",
        "a bisection that finds a failing valid value keeps the 'invalid end' flag (a "
        "forgotten state update)",
        ("tests/wsn_ugv/app/test_find_limit.py",),
    ),
    Mutant(
        "find-limit-bisect-swapped", "wsn_ugv/app/find_limit.py",
        "        if good:\n            lo = mid\n        else:",
        "        if not good:\n            lo = mid\n        else:",
        "the bisection moves the wrong end of the bracket (a swapped direction)",
        ("tests/wsn_ugv/app/test_find_limit.py",),
    ),
    Mutant(
        "demo-summary-stop-across-boots", "wsn_ugv/app/demo_summary.py",
        "    starts[1:] &= ~tl.safe[:-1] | (tl.boot[1:] != tl.boot[:-1])",
        "    starts[1:] &= ~tl.safe[:-1]",
        "a safe stop in a new sensor boot right after one in the old boot not counted",
        ("tests/wsn_ugv/app/test_demo_summary_counts.py",),
    ),
    Mutant(
        "tune-pareto-equal-dominates", "wsn_ugv/app/tune.py",
        "            (b := key(q))[0] <= a[0] and b[1] <= a[1] and b != a for q in pts",
        "            (b := key(q))[0] <= a[0] and b[1] <= a[1] for q in pts",
        "a point dominated by itself: the front is empty",
        ("tests/wsn_ugv/app/test_tune.py",),
    ),
    Mutant(
        "split-deadline-arrival-after", "sensor_node/shell.py",
        "        if item[1] > deadline_ns or len(before) >= most:",
        "        if item[1] >= deadline_ns or len(before) >= most:",
        "a datagram that arrived exactly at the actuation instant handed over after it",
        ("tests/sensor_node/test_shell_split.py",),
    ),
    Mutant(
        "split-one-too-many", "sensor_node/shell.py",
        "        if item[1] > deadline_ns or len(before) >= most:",
        "        if item[1] > deadline_ns or len(before) > most:",
        "one datagram more than MAX_BEFORE_ACT handled before the actuation",
        ("tests/sensor_node/test_shell_split.py",),
    ),
    Mutant(
        "in-order-progress-index", "wsn_ugv/app/execution.py",
        "            progress(done, n)",
        "            progress(i, n)",
        "the progress callback given the job's index, not how many are done",
        ("tests/wsn_ugv/app/test_execution.py",),
    ),
    Mutant(
        "events-dropped-not-counted", "common/events.py",
        "            q.popleft()\n            self.dropped += 1",
        "            q.popleft()",
        "an event dropped from a full queue not counted",
        ("tests/common/test_event_queue.py",),
    ),
    Mutant(
        "checkpoint-sent-unbounded", "base_station/checkpoint.py",
        '''            arr, f"sent[{i}]", (None, 2), bound=u_max * (1 + 1e-9)''',
        '''            arr, f"sent[{i}]", (None, 2)''',
        "a restored checkpoint's packets beyond u_max accepted (a validator loosened)",
        ("tests/base_station/test_checkpoint_validation.py",),
    ),
    Mutant(
        "trigger-max-silent-off-by-one", "sensor_node/trigger.py",
        "        elif self.max_silent is not None and k - self.k_last >= self.max_silent:",
        "        elif self.max_silent is not None and k - self.k_last > self.max_silent:",
        "the sensor stays silent one period longer than trigger.max_silent",
        ("tests/sensor_node/test_trigger.py", "tests/sensor_node/test_node.py"),
    ),
    Mutant(
        "trigger-k-last-forgotten", "sensor_node/trigger.py",
        "            self.y_bar = y.copy()\n            self.k_last = k",
        "            self.y_bar = y.copy()",
        "the trigger forgets when it last sent (a forgotten state update)",
        ("tests/sensor_node/test_trigger.py", "tests/sensor_node/test_node.py"),
    ),
    Mutant(
        "gemodel-default-r", "netem/gemodel.py",
        "        self.r: float = 1.0 - self.p if r is None else _prob(\"r\", r)",
        "        self.r: float = self.p if r is None else _prob(\"r\", r)",
        "the Gilbert-Elliott r defaults to p instead of tc's 1 - p",
        ("tests/netem/test_impairments.py", "tests/netem/test_models.py"),
    ),
    Mutant(
        "gemodel-bad-state-swapped", "netem/gemodel.py",
        "            lost = u_loss < self.one_minus_h",
        "            lost = u_loss < self.one_minus_k",
        "the bad state loses with the good state's probability (swapped)",
        ("tests/netem/test_impairments.py", "tests/netem/test_models.py"),
    ),
    Mutant(
        "reconfigure-gemodel-state-lost", "netem/stages.py",
        "            if ge is not None and self.law is not None:\n"
        "                ge.bad = self.law.bad",
        "            if ge is not None and self.law is not None:\n"
        "                pass",
        "a live change of the gemodel resets the chain to the good state",
        ("tests/netem/test_reconfigure_keeps.py",),
    ),
]


# -- the runs -----------------------------------------------------------------------------
def _files(root: Path) -> list[str]:
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=root,
                         check=True, capture_output=True).stdout
    return [f for f in out.decode().split("\0") if f and (root / f).is_file()]


def scratch_copy(root: Path, dest: Path) -> Path:
    """The project's files (tracked and new, not ignored) copied under ``dest``."""
    for f in _files(root):
        target = dest / f
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / f, target)
    return dest


_FAILED = re.compile(r"^(FAILED|ERROR) (\S+)", re.M)


def run_pytest(tree: Path, args: list[str], timeout_s: float) -> tuple[int | None, str, float]:
    """pytest in ``tree`` with this interpreter and PYTHONPATH there (no bytecode written,
    so a planted file is always read from its source): (exit status or None on a time-out,
    the output's tail, seconds)."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    t0 = time.monotonic()
    try:
        p = subprocess.run([sys.executable, "-m", "pytest", *args], cwd=tree, env=env,
                           capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired as e:
        out = (e.stdout or b"")
        text = out.decode(errors="replace") if isinstance(out, bytes) else out
        return None, text[-4000:], time.monotonic() - t0
    return p.returncode, (p.stdout + p.stderr)[-6000:], time.monotonic() - t0


def _verdict(rc: int | None, out: str) -> tuple[str, str | None]:
    """killed / survived / error, and the first failing test (or why)."""
    if rc is None:
        return "killed", "time-out"
    if rc == 0:
        return "survived", None
    if rc in (1, 2):  # failed tests, or an error in collection (the mutant broke an import)
        m = _FAILED.search(out)
        return "killed", m.group(2) if m else "collection error"
    return "error", f"pytest exit status {rc}"


def failing(out: str) -> list[str]:
    """The node ids pytest's short summary (``-ra``) names as failed or in error."""
    return sorted({m.group(2) for m in _FAILED.finditer(out)})


class Audit:
    """The runs on one scratch copy ``tree``. Tests already red on the unmutated copy (a
    baseline, taken once per stage before the first mutant that needs it) cannot tell a
    mutant from the tree: they are deselected from every run and reported (``red``), and
    the audit does not pass while there are any (a red test is a bug to fix first)."""

    def __init__(self, tree: Path, workers: int, timeout_s: float) -> None:
        self.tree = tree
        self.workers = workers
        self.timeout_s = timeout_s
        self.red: dict[str, list[str]] = {}
        self._full_baseline = False

    def _args(self, *extra: str) -> list[str]:
        deselect = [a for t in sorted({t for ts in self.red.values() for t in ts})
                    for a in ("--deselect", t)]
        return [*BASE_ARGS, *FAST, *deselect, *extra]

    def _xdist(self) -> list[str]:
        return ["-n", str(self.workers)] if self.workers > 1 else []

    def baseline(self, stage: str, tests: list[str]) -> tuple[int | None, float]:
        """Run ``tests`` (the fast tier if empty) on the unmutated copy, without ``-x``;
        what fails there is red."""
        args = [a for a in self._args(*(tests or self._xdist())) if a != "-x"]
        rc, out, dt = run_pytest(self.tree, args, self.timeout_s * (3 if tests else 6))
        red = failing(out)
        if rc not in (0, 1) or (rc == 1 and not red):
            raise RuntimeError(f"the {stage} baseline did not run (exit {rc}):\n{out[-3000:]}")
        if red:
            self.red[stage] = red
        return rc, dt

    def run(self, m: Mutant, full: bool, targeted: bool = True) -> dict:
        """``m`` planted, its targeted tests, then the fast tier if they let it live; the
        file put back."""
        path = self.tree / m.file
        original = path.read_text()
        res = {**asdict(m), "tests": list(m.tests), "status": None, "stage": None,
               "killed_by": None, "seconds": 0.0}
        tests = m.tests if targeted else ()
        if full and not tests:
            self._ensure_full_baseline()
        path.write_text(apply(m, original))
        try:
            if tests:
                rc, out, dt = run_pytest(self.tree, self._args(*tests), self.timeout_s)
                res["seconds"] += dt
                res["status"], res["killed_by"] = _verdict(rc, out)
                res["stage"] = "targeted"
                if res["status"] == "error":
                    res["output"] = out[-2000:]
            if full and res["status"] in (None, "survived"):
                path.write_text(original)
                self._ensure_full_baseline()
                path.write_text(apply(m, original))
                rc, out, dt = run_pytest(self.tree, self._args(*self._xdist()),
                                         self.timeout_s * 6)
                res["seconds"] += dt
                res["status"], res["killed_by"] = _verdict(rc, out)
                res["stage"] = "fast tier"
                if res["status"] == "error":
                    res["output"] = out[-2000:]
        finally:
            path.write_text(original)
        return res

    def _ensure_full_baseline(self) -> None:
        if not self._full_baseline:
            self._full_baseline = True
            rc, dt = self.baseline("fast tier", [])
            print(f"baseline: the fast tier on the unmutated copy, {dt:.0f} s"
                  + (f"; red there, deselected: {', '.join(self.red['fast tier'])}"
                     if "fast tier" in self.red else ", green"), flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", default=None, help="comma-separated mutant ids")
    p.add_argument("--list", action="store_true", help="print the mutants and exit")
    p.add_argument("--check", action="store_true",
                   help="only check that every mutant applies (exactly one match)")
    p.add_argument("--no-full", action="store_true",
                   help="targeted tests only (a survivor is not run against the fast tier)")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip the run of the targeted tests on the unmutated copy (the fast "
                   "tier's baseline still runs before the first fast-tier run)")
    p.add_argument("--workers", type=int, default=2,
                   help="xdist workers for the fast-tier runs (default 2; 1: none)")
    p.add_argument("--timeout", type=float, default=300.0,
                   help="seconds per targeted run (the fast tier gets 6x)")
    p.add_argument("--goal", type=float, default=0.95, help="the kill rate to reach")
    p.add_argument("--out", default=str(ROOT / "runs" / "mutants" / "report.json"))
    p.add_argument("--tree", default=str(ROOT),
                   help="the source tree to copy and mutate (default this one; another "
                   "checkout, e.g. an older commit, asks what its own suite catches)")
    p.add_argument("--no-targeted", action="store_true",
                   help="straight to the fast tier (for a --tree without the targeted tests)")
    args = p.parse_args(argv)

    root = Path(args.tree).resolve()
    chosen = MUTANTS
    if args.only:
        want = [s.strip() for s in args.only.split(",") if s.strip()]
        known = {m.id: m for m in MUTANTS}
        unknown = [w for w in want if w not in known]
        if unknown:
            print(f"mutants: unknown ids {unknown}", file=sys.stderr)
            return 2
        chosen = [known[w] for w in want]
    # The whole list must apply here; with --only on another tree, the mutants chosen.
    problems = check_all(root, MUTANTS if root == ROOT else chosen,
                         targeted=not args.no_targeted)
    if problems:
        print("mutants: the list does not apply to this tree:\n  " + "\n  ".join(problems),
              file=sys.stderr)
        return 2
    if args.list:
        for m in chosen:
            print(f"{m.id:34} {m.file:32} {m.what}")
        return 0
    if args.check:
        print(f"mutants: all {len(MUTANTS)} apply (each old text found exactly once)")
        return 0

    t0 = time.monotonic()
    results = []
    with tempfile.TemporaryDirectory(prefix="wsn-ugv-mutants-") as d:
        audit = Audit(scratch_copy(root, Path(d)), args.workers, args.timeout)
        try:
            if not args.no_baseline and not args.no_targeted:
                targeted = sorted({t for m in chosen for t in m.tests})
                _, dt = audit.baseline("targeted", targeted)
                print(f"baseline: the targeted tests on the unmutated copy, {dt:.0f} s"
                      + (f"; red there, deselected: {', '.join(audit.red['targeted'])}"
                         if "targeted" in audit.red else ", green"), flush=True)
            for i, m in enumerate(chosen, 1):
                res = audit.run(m, not args.no_full, not args.no_targeted)
                results.append(res)
                print(f"[{i}/{len(chosen)}] {res['status']:8} {m.id:34} {res['stage'] or '':9}"
                      f" {res['seconds']:6.1f} s  {res['killed_by'] or ''}", flush=True)
        except RuntimeError as e:
            print(f"mutants: {e}", file=sys.stderr)
            return 2
    killed = sum(r["status"] == "killed" for r in results)
    errors = [r["id"] for r in results if r["status"] == "error"]
    survived = [r["id"] for r in results if r["status"] == "survived"]
    rate = killed / len(results) if results else 0.0
    red = sorted({t for ts in audit.red.values() for t in ts})
    report = {
        "mutants": len(results), "killed": killed, "survived": survived, "errors": errors,
        "kill_rate": rate, "goal": args.goal, "red_on_the_unmutated_tree": red,
        "seconds": round(time.monotonic() - t0, 1),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "results": results,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"mutants: {killed}/{len(results)} killed ({rate:.0%}; goal {args.goal:.0%}), "
          f"survived: {', '.join(survived) or 'none'}"
          + (f", errors: {', '.join(errors)}" if errors else "")
          + (f"; red on the unmutated tree (deselected, fix them): {', '.join(red)}"
             if red else "") + f"; wrote {out}")
    return 0 if rate >= args.goal and not errors and not red else 1


if __name__ == "__main__":
    sys.exit(main())
