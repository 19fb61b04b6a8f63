"""`wsn-ugv tune`: the energy-accuracy front of a scenario, searched with optuna (issue 18).

Any dotted configuration keys are the search space (``--param KEY=LO:HI[:log|:int]`` or
``KEY=A,B,...``, or a ``[tune.space]`` table in ``--space FILE``); two summary figures are
the objectives (``--objectives J4,J1_true`` by default, each minimized; ``max:KEY``
maximizes). Every candidate runs the same seeds 1..R (common random numbers), in virtual
time, through the virtual-run batches (:func:`wsn_ugv.app.batch.run_jobs`), a batch of
candidates at a time. The study lives in an optuna RDB storage (``--storage``, SQLite by
default): a run stopped with Ctrl-C resumes where it stopped, and a second process given
the same storage and study joins it. DIR receives ``pareto.csv``, ``trials.csv``,
``pareto.png`` (the front, with the paper's e and b on the same seeds) and ``tune.md``.
``--best "J4<=13"`` prints the best feasible point under those bounds as TOML that
``--config`` takes (a scenario preset).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.config import ConfigError, load_config, resolve_scenario, with_overrides
from wsn_io.args import add_config_argument
from wsn_ugv.app import batch
from wsn_ugv.app.execution import ExecutionError, add_scheduler_argument
from wsn_ugv.app.provenance import describe, provenance
from wsn_ugv.app.summary import by_name, figures_for

DEFAULT_OBJECTIVES = "J4,J1_true"
DEFAULT_STORAGE = "sqlite:///runs/tune.db"
DEFAULT_TRIALS = 40
DEFAULT_SEEDS = 5
#: A candidate is feasible when at least this fraction of its runs completed the path.
DEFAULT_MIN_COMPLETION = 1.0
#: The reference points marked on the front: the paper's scenarios on the same seeds.
REFERENCES = ("e", "b")
_BOUND = re.compile(r"^\s*(max:)?([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|<|>)\s*([-+0-9.eE]+)\s*$")


@dataclass(frozen=True)
class Param:
    """One dimension of the search space: a dotted key and its range or choices."""

    key: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    choices: tuple[Any, ...] | None = None

    def suggest(self, trial: Any) -> Any:  # noqa: ANN401 - an optuna Trial, a key's value
        """This dimension's value for an optuna trial."""
        if self.choices is not None:
            return trial.suggest_categorical(self.key, list(self.choices))
        if self.integer:
            return trial.suggest_int(self.key, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.key, float(self.low), float(self.high), log=self.log)


@dataclass(frozen=True)
class Objective:
    """A summary figure (the mean over the seeds) and its direction."""

    key: str
    maximize: bool = False

    @property
    def direction(self) -> str:
        """optuna's name for the direction."""
        return "maximize" if self.maximize else "minimize"


def parse_param(text: str) -> Param:
    """``KEY=LO:HI[:log][:int]`` (a range) or ``KEY=A,B,...`` (choices, TOML scalars)."""
    key, sep, spec = text.partition("=")
    key, spec = key.strip(), spec.strip()
    if not sep or not key or not spec:
        raise ConfigError(f"--param {text!r}: expected KEY=LO:HI[:log|:int] or KEY=A,B,...")
    if ":" in spec and "," not in spec:
        parts = [p.strip() for p in spec.split(":")]
        flags = set(parts[2:])
        if len(parts) < 2 or not flags <= {"log", "int"}:
            raise ConfigError(f"--param {key}: expected LO:HI[:log][:int] (got {spec!r})")
        lo, hi = batch.parse_value(parts[0]), batch.parse_value(parts[1])
        return _range_param(key, lo, hi, "log" in flags, "int" in flags)
    choices = tuple(batch.parse_value(v) for v in spec.split(","))
    return Param(key, choices=choices)


def _range_param(key: str, lo: Any, hi: Any, log: bool, integer: bool) -> Param:  # noqa: ANN401
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"--param {key}: the range ends must be numbers (got {v!r})")
    if not lo < hi:
        raise ConfigError(f"--param {key}: empty range {lo}:{hi} (need LO < HI)")
    if log and lo <= 0:
        raise ConfigError(f"--param {key}: a log range needs LO > 0 (got {lo})")
    if integer and (int(lo) != lo or int(hi) != hi):
        raise ConfigError(f"--param {key}: an int range needs whole ends (got {lo}:{hi})")
    return Param(key, float(lo), float(hi), log, integer)


def space_from_toml(path: str) -> list[Param]:
    """``[tune.space]`` of a TOML file: ``KEY = {low = .., high = .., log = .., int = ..}``
    or ``KEY = [A, B, ...]`` (choices); dotted keys are quoted."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"--space {path}: {e}") from None
    table = data.get("tune", {}).get("space")
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"--space {path}: no [tune.space] table")
    out = []
    for key, spec in table.items():
        if isinstance(spec, list):
            if not spec:
                raise ConfigError(f"--space {path}: tune.space.{key}: no choices")
            out.append(Param(key, choices=tuple(spec)))
        elif isinstance(spec, dict):
            extra = set(spec) - {"low", "high", "log", "int"}
            if extra or "low" not in spec or "high" not in spec:
                raise ConfigError(f"--space {path}: tune.space.{key}: expected low, high "
                                  f"(and log, int), got {sorted(spec)}")
            out.append(_range_param(key, spec["low"], spec["high"], bool(spec.get("log")),
                                    bool(spec.get("int"))))
        else:
            raise ConfigError(f"--space {path}: tune.space.{key}: expected a table or a list")
    return out


def parse_objectives(text: str) -> list[Objective]:
    """``A,B``: two summary figures, ``max:`` before one to maximize it."""
    objs = []
    for part in text.split(","):
        part = part.strip()
        mx = part.startswith("max:")
        key = part[4:] if mx else part
        if not key:
            raise ConfigError(f"--objectives {text!r}: an empty name")
        _check_figure(key, "--objectives")
        objs.append(Objective(key, mx))
    if len(objs) != 2 or objs[0].key == objs[1].key:
        raise ConfigError(f"--objectives {text!r}: expected two different summary figures")
    return objs


def objective_figures() -> tuple[str, ...]:
    """The figures an objective or a bound may name: every number of a run's summary
    (:mod:`wsn_ugv.app.summary`)."""
    return tuple(f.name for f in figures_for("summary") if f.kind != "bool")


def _check_figure(key: str, flag: str) -> None:
    if key not in objective_figures():
        raise ConfigError(f"{flag}: {key!r} is not a number of a run's summary; use one of "
                          f"{', '.join(objective_figures())}")


def _label(o: Objective) -> str:
    unit = by_name(o.key).unit
    return o.key + (f" ({unit})" if unit else "") + (" (max)" if o.maximize else "")


def parse_bounds(text: str) -> list[tuple[str, str, float]]:
    """``"J4<=13"`` (comma-separated for several): (key, operator, value) each."""
    out = []
    for part in text.split(","):
        m = _BOUND.match(part)
        if m is None or m.group(1):
            raise ConfigError(f"--best {text!r}: expected KEY<=V, KEY>=V, KEY<V or KEY>V")
        _check_figure(m.group(2), "--best")
        out.append((m.group(2), m.group(3), float(m.group(4))))
    return out


def check_space(cfg: dict[str, Any], scenario: str, space: list[Param]) -> None:
    """Every range end and choice makes a valid configuration; else a ConfigError naming it."""
    keys = [p.key for p in space]
    if not space:
        raise ConfigError("no search space: give --param KEY=LO:HI (or --space FILE)")
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--param: a key is given twice ({', '.join(keys)})")
    fixed = _fixed_choices(space)
    for p in space:
        vals = p.choices if p.choices is not None else (p.low, p.high)
        for v in vals:
            if p.integer:
                v = int(v)
            try:
                with_overrides(cfg, scenario, {**fixed, p.key: v})
            except ConfigError as e:
                raise ConfigError(f"--param {p.key}={v!r}: {e}") from None


def _fixed_choices(space: list[Param]) -> dict[str, Any]:
    """The first choice of every categorical key (a plug-in's kind, so that its parameters
    check against it)."""
    return {p.key: p.choices[0] for p in space if p.choices is not None and p.key.endswith(".kind")}


# -- evaluation --------------------------------------------------------------------------
def evaluate(
    config: str | None,
    scenario: str,
    candidates: Sequence[dict[str, Any]],
    seeds: Sequence[int],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    backend: Any = None,  # noqa: ANN401 - an open wsn_ugv.app.execution.Backend
) -> list[list[dict[str, Any]]]:
    """The run summaries of every candidate (its dotted overrides) on the same ``seeds``:
    one list of (overrides, seed) jobs through :func:`wsn_ugv.app.batch.run_jobs`."""
    jobs = [(dict(c), s) for c in candidates for s in seeds]
    flat = batch.run_jobs(config, scenario, jobs, workers, progress, backend=backend)
    n = len(seeds)
    return [flat[i * n : (i + 1) * n] for i in range(len(candidates))]


def figures(runs: list[dict[str, Any]], keys: Sequence[str]) -> dict[str, float | None]:
    """Mean of each summary figure over the runs (None if a run lacks it), and the
    completion fraction."""
    out: dict[str, float | None] = {}
    for k in keys:
        vals = [r.get(k) for r in runs]
        ok = [float(v) for v in vals if isinstance(v, int | float) and math.isfinite(v)]
        out[k] = sum(ok) / len(ok) if ok and len(ok) == len(vals) else None
    out["completed"] = sum(1 for r in runs if r.get("completed")) / len(runs) if runs else None
    return out


def pareto(points: list[dict[str, Any]], objs: list[Objective]) -> list[dict[str, Any]]:
    """The non-dominated points (each with ``values``: the two objectives), sorted by the
    first objective."""
    def key(p: dict[str, Any]) -> tuple[float, float]:
        return tuple(-v if o.maximize else v for v, o in zip(p["values"], objs, strict=True))

    pts = [p for p in points if all(v is not None for v in p["values"])]
    front = []
    for p in pts:
        a = key(p)
        dominated = any(
            (b := key(q))[0] <= a[0] and b[1] <= a[1] and b != a for q in pts
        )
        if not dominated:
            front.append(p)
    front.sort(key=key)
    # Equal points: keep the first trial of each.
    out, seen = [], set()
    for p in front:
        if key(p) not in seen:
            seen.add(key(p))
            out.append(p)
    return out


def best_point(
    points: list[dict[str, Any]], objs: list[Objective], bounds: list[tuple[str, str, float]]
) -> dict[str, Any] | None:
    """The point within ``bounds`` (on its figures) that is best on the objective the
    bounds leave free (the second if they bound the first, else the first)."""
    def within(p: dict[str, Any]) -> bool:
        for k, op, v in bounds:
            x = p["figures"].get(k)
            if x is None:
                return False
            if not {"<=": x <= v, ">=": x >= v, "<": x < v, ">": x > v}[op]:
                return False
        return True

    bounded = {k for k, _, _ in bounds}
    i = 1 if objs[0].key in bounded and objs[1].key not in bounded else 0
    ok = [p for p in points if within(p) and p["values"][i] is not None]
    if not ok:
        return None
    sign = -1.0 if objs[i].maximize else 1.0
    return min(ok, key=lambda p: (sign * p["values"][i], p["number"]))


def preset_toml(cfg: dict[str, Any], scenario: str, name: str, params: dict[str, Any]) -> str:
    """A scenario preset ``[scenarios.NAME]`` that stands alone: ``scenario``'s flags, then
    every key of the tuned candidate's resolved configuration that differs from the
    defaults (the user's files, the scenario's overrides, the tuned keys; a plug-in point
    whose kind differs with its kind and all its parameters), as dotted keys. Loaded by
    ``--config`` on the defaults alone, it resolves to the configuration the study ran."""
    from common.config import PLUGIN_SECTIONS, SCENARIO_KEYS, dump_toml

    eff = resolve_scenario(with_overrides(cfg, scenario, params), scenario).cfg
    base = load_config()
    keys: dict[str, Any] = {k: cfg["scenarios"][scenario][k] for k in SCENARIO_KEYS}

    def walk(prefix: str, got: dict[str, Any], want: dict[str, Any]) -> None:
        for k, v in got.items():
            dotted = f"{prefix}{k}"
            if isinstance(v, dict) and isinstance(want.get(k), dict):
                walk(f"{dotted}.", v, want[k])
            elif v != want.get(k):
                keys[dotted] = v

    for section, table in eff.items():
        if section == "scenarios" or not isinstance(table, dict):
            continue
        if section in PLUGIN_SECTIONS and table["kind"] != base[section]["kind"]:
            keys[f"{section}.kind"] = table["kind"]
            keys.update({f"{section}.params.{k}": v for k, v in table["params"].items()})
            continue
        walk(f"{section}.", table, base[section])
    return dump_toml({"scenarios": {name: keys}})


def reference_config(config: str | list[str] | None, out: Path) -> str | None:
    """The configuration of tune's reference points: the defaults with nothing of the
    user's files but the network (``[network]``: the links the candidates ran over), written
    to ``out/reference.toml`` (None when the files set no network)."""
    from common.config import dump_toml, read_config_text

    text = read_config_text(config)
    network = tomllib.loads(text).get("network") if text else None
    if not network:
        return None
    path = out / "reference.toml"
    path.write_text(dump_toml({"network": network}))
    return str(path)


def command_line(args: argparse.Namespace) -> str:
    """The ``wsn-ugv tune`` command that ``args`` are, every flag that differs from its
    default, so that tune.md says how to run the study again."""
    import shlex

    p = argparse.ArgumentParser(add_help=False)
    add_arguments(p)
    words = ["wsn-ugv", "tune"]
    for a in p._actions:  # the parser's own flags, in their order
        if not a.option_strings:
            continue
        v = getattr(args, a.dest, a.default)
        if v == a.default:
            continue
        flag = a.option_strings[-1]
        if isinstance(a, argparse._StoreTrueAction):
            words.append(flag)
        elif isinstance(a, argparse._AppendAction):
            for x in v:
                words += [flag, str(x)]
        else:
            words += [flag, str(v)]
    return shlex.join(words)


# -- the study ---------------------------------------------------------------------------
def _sampler(name: str, seed: int, pop: int) -> Any:  # noqa: ANN401 - an optuna sampler
    import optuna

    if name == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=max(2, pop))
    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=max(2, pop))
    raise ConfigError(f"--sampler {name!r}: nsga2 or tpe")


def storage_for(url: str) -> Any:  # noqa: ANN401 - an optuna storage
    """The RDB storage at ``url`` (the folder of a SQLite file is made)."""
    import optuna

    if url.startswith("sqlite:///"):
        path = Path(url[len("sqlite:///"):])
        if str(path) and str(path) != ":memory:":
            path.parent.mkdir(parents=True, exist_ok=True)
    try:
        return optuna.storages.RDBStorage(url, engine_kwargs={"connect_args": {"timeout": 60}}
                                          if url.startswith("sqlite") else {})
    except Exception as e:  # noqa: BLE001 - a bad URL or an unreachable database, named
        raise ConfigError(f"--storage {url!r}: {type(e).__name__}: {e}") from None


def run_study(
    config: str | None,
    scenario: str,
    space: list[Param],
    objs: list[Objective],
    trials: int,
    seeds: Sequence[int],
    storage: Any,  # noqa: ANN401 - an optuna storage or URL
    study_name: str,
    sampler: str = "nsga2",
    batch: int = 2,
    workers: int | None = None,
    min_completion: float = DEFAULT_MIN_COMPLETION,
    sampler_seed: int = 1,
    progress: Callable[[int], None] | None = None,
    evaluator: Callable[[list[dict[str, Any]]], list[dict[str, Any]]] | None = None,
    scheduler: str | None = None,
) -> Any:  # noqa: ANN401 - an optuna Study
    """Ask and tell ``batch`` candidates at a time until the study holds ``trials``
    finished trials (counting those of an earlier or a joined run). ``evaluator`` maps a
    batch of candidates to their figures (default: the virtual runs on ``seeds``, on
    local processes or on the Dask cluster at ``scheduler``).
    A Ctrl-C fails the batch in flight (a later run asks new ones) and re-raises."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name=study_name,
        storage=storage,
        directions=[o.direction for o in objs],
        sampler=_sampler(sampler, sampler_seed, batch * 4),
        load_if_exists=True,
    )
    study.set_user_attr("objectives", [o.key for o in objs])
    study.set_user_attr("scenario", scenario)
    study.set_user_attr("seeds", list(seeds))
    keys = [o.key for o in objs]
    pool = None
    if evaluator is None:
        from wsn_ugv.app.execution import Backend

        # One backend for the whole study: its workers keep the systems they built.
        n = workers or min(batch * len(seeds), os.cpu_count() or 1)
        pool = Backend(scheduler, None if scheduler else n).__enter__()

        def evaluator(cands: list[dict[str, Any]]) -> list[dict[str, Any]]:
            runs = evaluate(config, scenario, cands, seeds, workers, backend=pool)
            return [figures(r, keys + [k for k in ("J1_true", "J3", "J4") if k not in keys])
                    for r in runs]
    try:
        _loop(study, space, keys, trials, batch, evaluator, min_completion, progress)
    finally:
        if pool is not None:
            pool.close()
    return study


def _loop(
    study: Any,  # noqa: ANN401 - an optuna Study
    space: list[Param],
    keys: list[str],
    trials: int,
    batch: int,
    evaluator: Callable[[list[dict[str, Any]]], list[dict[str, Any]]],
    min_completion: float,
    progress: Callable[[int], None] | None,
) -> None:
    from optuna.trial import TrialState

    def finished() -> int:
        return len(study.get_trials(deepcopy=False,
                                    states=(TrialState.COMPLETE, TrialState.PRUNED)))

    with _sigint_remembered() as ctrl_c:
        _batches(study, space, keys, trials, batch, evaluator, min_completion, progress,
                 finished, ctrl_c)


def _batches(
    study: Any,  # noqa: ANN401 - an optuna Study
    space: list[Param],
    keys: list[str],
    trials: int,
    batch: int,
    evaluator: Callable[[list[dict[str, Any]]], list[dict[str, Any]]],
    min_completion: float,
    progress: Callable[[int], None] | None,
    finished: Callable[[], int],
    ctrl_c: _sigint_remembered,
) -> None:
    from optuna.trial import TrialState

    failed = 0
    # Candidates whose figures cannot be had (e.g. a summary figure that does not exist)
    # fail; as many failures as trials asked end the study rather than loop.
    while (left := trials - finished()) > 0 and failed < trials:
        pending: list[Any] = []
        told: set[int] = set()
        try:
            ctrl_c.check()
            for _ in range(min(batch, left)):
                # A Ctrl-C inside ask() would leave its trial RUNNING in the storage with
                # nobody to tell it: it is held until the trial is ours to fail.
                with _sigint_deferred():
                    pending.append(study.ask())
            cands = [{p.key: p.suggest(t) for p in space} for t in pending]
            figs = evaluator(cands)
            ctrl_c.check()
            for t, f in zip(pending, figs, strict=True):
                vals = [f.get(k) for k in keys]
                comp = f.get("completed")
                with _sigint_deferred():
                    t.set_user_attr("figures", {k: v for k, v in f.items() if v is not None})
                    # Feasible (<= 0) when the completion reaches the minimum: both
                    # samplers read it.
                    t.set_constraint("completion", float(min_completion - (comp or 0.0)))
                    if any(v is None or not math.isfinite(v) for v in vals):
                        study.tell(t, state=TrialState.FAIL)
                        failed += 1
                    else:
                        study.tell(t, vals)
                    told.add(t.number)
        except BaseException:
            with _sigint_deferred():
                for t in pending:
                    if t.number not in told:
                        study.tell(t, state=TrialState.FAIL)
            raise
        if progress:
            progress(finished())


class _sigint_remembered:  # noqa: N801 - used as a context manager, like contextlib's
    """Python's Ctrl-C, remembered for the block: SIGINT raises KeyboardInterrupt as
    Python's handler does, and is recorded, so that :meth:`check` raises it again at the
    loop's next step. Python raises it in whatever the main thread runs, and one raised
    inside a weakref callback or a finalizer (SQLAlchemy's ``_collection_gced``, run by the
    garbage collector inside an optuna call) is printed as "Exception ignored" and lost: the
    study went on to its end. A no-op outside the main thread, or where SIGINT is not
    Python's handler (ignored, as in a shell's background job, or the caller's own)."""

    def __enter__(self) -> _sigint_remembered:
        import signal
        import threading

        self.got = False
        self._old: Any = None
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            def remember(signum: int, frame: Any) -> None:  # noqa: ANN401
                self.got = True
                signal.default_int_handler(signum, frame)

            remember.raises_keyboard_interrupt = True  # type: ignore[attr-defined]
            self._old = signal.signal(signal.SIGINT, remember)
        return self

    def check(self) -> None:
        """Raise the Ctrl-C that came, if one did (whether or not it was lost)."""
        if self.got:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


class _sigint_deferred:  # noqa: N801 - used as a context manager, like contextlib's
    """Hold a SIGINT (Ctrl-C) that arrives inside the block until its end, then hand it to
    the handler it came for (Python's, or :class:`_sigint_remembered`'s): a storage write is
    never cut in half. A no-op outside the main thread or where SIGINT is not one of those."""

    def __enter__(self) -> None:
        import signal
        import threading

        self._got = False
        self._old: Any = None
        current = signal.getsignal(signal.SIGINT)
        if (threading.current_thread() is threading.main_thread()
                and (current is signal.default_int_handler
                     or getattr(current, "raises_keyboard_interrupt", False))):
            def hold(signum: int, frame: Any) -> None:  # noqa: ANN401
                self._got = True

            self._old = signal.signal(signal.SIGINT, hold)

    def __exit__(self, *exc: object) -> None:
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            if self._got and exc[0] is None:
                self._old(signal.SIGINT, None)  # raises KeyboardInterrupt


def study_points(study: Any, min_completion: float) -> list[dict[str, Any]]:  # noqa: ANN401
    """Every complete trial as a point: number, params, figures, values, feasible."""
    from optuna.trial import TrialState

    out = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        figs = t.user_attrs.get("figures", {})
        out.append({
            "number": t.number,
            "params": dict(t.params),
            "figures": figs,
            "values": list(t.values),
            "feasible": (figs.get("completed") or 0.0) >= min_completion,
        })
    return out


# -- the reports ---------------------------------------------------------------------------
def write_points_csv(path: Path, points: list[dict[str, Any]], space_keys: list[str]) -> None:
    """One row per point: trial number, the tuned keys, the figures, feasible."""
    fig_keys = sorted({k for p in points for k in p["figures"]})
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trial", *space_keys, *fig_keys, "feasible"])
        for p in points:
            w.writerow([p["number"], *(p["params"].get(k) for k in space_keys),
                        *(p["figures"].get(k) for k in fig_keys), p["feasible"]])


def plot(path: Path, points: list[dict[str, Any]], front: list[dict[str, Any]],
         objs: list[Objective], refs: dict[str, dict[str, Any]], title: str) -> None:
    """pareto.png: every trial, the front, and the reference scenarios."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    feas = [p for p in points if p["feasible"]]
    bad = [p for p in points if not p["feasible"]]
    if feas:
        ax.scatter([p["values"][0] for p in feas], [p["values"][1] for p in feas], s=12,
                   color="0.6", label="trials")
    if bad:
        ax.scatter([p["values"][0] for p in bad], [p["values"][1] for p in bad], s=12,
                   marker="x", color="0.8", label="trials (not all completed)")
    if front:
        ax.plot([p["values"][0] for p in front], [p["values"][1] for p in front], "o-",
                color="tab:blue", label="Pareto front")
    for (name, f), mk in zip(refs.items(), ("s", "^", "D", "v"), strict=False):
        x, y = f.get(objs[0].key), f.get(objs[1].key)
        if x is not None and y is not None:
            ax.scatter([x], [y], marker=mk, s=80, color="tab:red", zorder=5)
            ax.annotate(f"paper {name}", (x, y), textcoords="offset points", xytext=(6, 6))
    ax.set_xlabel(_label(objs[0]))
    ax.set_ylabel(_label(objs[1]))
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render_md(info: dict[str, Any], front: list[dict[str, Any]], objs: list[Objective],
              refs: dict[str, dict[str, Any]], space_keys: list[str]) -> str:
    """tune.md: the study, the reference points and the front."""
    a, b = objs[0].key, objs[1].key
    lines = [
        f"# wsn-ugv tune: {info['scenario']}, {a} against {b}",
        "",
        f"`{info['command']}`",
        "",
        f"Study `{info['study']}` in `{info['storage']}`: {info['trials']} finished trials, "
        f"seeds {info['seeds'][0]}..{info['seeds'][-1]} for every candidate (common random "
        f"numbers), sampler {info['sampler']}; feasible: completion >= "
        f"{info['min_completion'] * 100:.0f} %.",
        "",
        f"Reference points (the paper's scenarios: {info['references']}; the same seeds):",
        "",
        f"| scenario | {a} | {b} | completed |",
        "|---|---|---|---|",
    ]
    for name, f in refs.items():
        lines.append(f"| paper {name} | {_f(f.get(a))} | {_f(f.get(b))} | "
                     f"{_f((f.get('completed') or 0) * 100)} % |")
    lines += ["", f"Pareto front ({len(front)} points, feasible trials):", "",
              "| trial | " + " | ".join([a, b, *space_keys]) + " |",
              "|" + "---|" * (3 + len(space_keys))]
    for p in front:
        lines.append(f"| {p['number']} | {_f(p['values'][0])} | {_f(p['values'][1])} | "
                     + " | ".join(_f(p["params"].get(k)) for k in space_keys) + " |")
    if info.get("provenance"):
        lines += ["", "Provenance (the study's configuration before the tuned keys):", "",
                  *(f"- {line}" for line in describe(info["provenance"]))]
    return "\n".join(lines) + "\n"


def _f(v: Any) -> str:  # noqa: ANN401
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


# -- the command ---------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``wsn-ugv tune``."""
    p.add_argument("--scenario", default="e", help="scenario (default e)")
    add_config_argument(p)
    p.add_argument("--param", action="append", default=[], metavar="KEY=LO:HI[:log|:int]",
                   help="a dotted key and its range (or KEY=A,B,... choices); repeatable")
    p.add_argument("--space", default=None, metavar="FILE",
                   help="a TOML file with a [tune.space] table (KEY = {low, high, log, int} "
                   "or a list of choices), with or instead of --param")
    p.add_argument("--objectives", default=DEFAULT_OBJECTIVES, metavar="A,B",
                   help=f"two summary figures, minimized; max:KEY maximizes "
                   f"(default {DEFAULT_OBJECTIVES})")
    p.add_argument("--trials", type=int, default=DEFAULT_TRIALS,
                   help=f"finished trials the study should hold (default {DEFAULT_TRIALS}; "
                   "0: only report)")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS,
                   help=f"seeds 1..R for every candidate (default {DEFAULT_SEEDS})")
    p.add_argument("--sampler", default="nsga2", choices=("nsga2", "tpe"))
    p.add_argument("--sampler-seed", type=int, default=1, help="the sampler's seed")
    p.add_argument("--batch", type=int, default=2,
                   help="candidates evaluated together (default 2)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: cores)")
    p.add_argument("--storage", default=DEFAULT_STORAGE,
                   help=f"optuna RDB storage URL (default {DEFAULT_STORAGE})")
    p.add_argument("--study", default=None, help="study name (default tune-<scenario>)")
    p.add_argument("--min-completion", type=float, default=DEFAULT_MIN_COMPLETION,
                   help="a candidate is feasible at this completion fraction (default 1)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default runs/tune-<scenario>)")
    p.add_argument("--best", default=None, metavar="BOUNDS",
                   help='print the best feasible point within BOUNDS (e.g. "J4<=13") as TOML')
    p.add_argument("--name", default=None,
                   help="the scenario name of the --best preset (default <scenario>_tuned)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_scheduler_argument(p)


def run(args: argparse.Namespace) -> int:
    """``wsn-ugv tune``: the study, its reports, and the --best preset."""
    from tqdm import tqdm

    try:
        if args.seeds < 1:
            raise ConfigError("--seeds must be >= 1")
        if args.scheduler and args.jobs is not None:
            raise ConfigError("--jobs is for local runs: with --scheduler the cluster's "
                              "workers run them")
        if args.trials < 0:
            raise ConfigError("--trials must be >= 0")
        if args.batch < 1:
            raise ConfigError("--batch must be >= 1")
        if not 0.0 <= args.min_completion <= 1.0:
            raise ConfigError("--min-completion must be in [0, 1]")
        objs = parse_objectives(args.objectives)
        space = [parse_param(t) for t in args.param]
        if args.space:
            space += space_from_toml(args.space)
        bounds = parse_bounds(args.best) if args.best else []
        cfg = load_config(args.config)
        resolve_scenario(cfg, args.scenario)
        check_space(cfg, args.scenario, space)
        storage = storage_for(args.storage)
    except ConfigError as e:
        print(f"tune: error: {e}", file=sys.stderr)
        return 2
    study_name = args.study or f"tune-{args.scenario}"
    seeds = list(range(1, args.seeds + 1))
    out = Path(args.out) if args.out else Path("runs") / f"tune-{args.scenario}"
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=args.trials, desc="tune", unit="trial", file=sys.stderr,
               disable=args.quiet)
    t0 = time.monotonic()
    try:
        study = run_study(
            args.config, args.scenario, space, objs, args.trials, seeds, storage, study_name,
            args.sampler, args.batch, args.jobs, args.min_completion, args.sampler_seed,
            lambda n: bar.update(min(n, args.trials) - bar.n), scheduler=args.scheduler,
        )
    except ExecutionError as e:
        bar.close()
        print(f"tune: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        bar.close()
        print(f"tune: interrupted; the study {study_name!r} in {args.storage} keeps the "
              "finished trials (run again to resume)", file=sys.stderr)
        return 130
    bar.close()
    keys = [o.key for o in objs]
    # The paper's scenarios on the same seeds and network, nothing else of the user's: what
    # the front is measured against.
    ref_config = reference_config(args.config, out)
    refs = {
        name: figures(batch.run_jobs(ref_config, name, [({}, s) for s in seeds], args.jobs,
                                    scheduler=args.scheduler),
                      keys + ["J1_true", "J3", "J4"])
        for name in REFERENCES
    }
    points = study_points(study, args.min_completion)
    front = pareto([p for p in points if p["feasible"]], objs)
    space_keys = [p.key for p in space]
    info = {
        "scenario": args.scenario, "study": study_name, "storage": args.storage,
        "trials": len(points), "seeds": seeds, "sampler": args.sampler,
        "min_completion": args.min_completion,
        "command": command_line(args),
        "references": "the defaults" + (" with the network of " + " + ".join(
            args.config) if ref_config else ""),
        # What ran the study: the scenario's configuration before the tuned keys.
        "provenance": provenance({args.scenario: resolve_scenario(cfg, args.scenario).cfg}),
    }
    write_points_csv(out / "pareto.csv", front, space_keys)
    write_points_csv(out / "trials.csv", points, space_keys)
    plot(out / "pareto.png", points, front, objs, refs,
         f"{args.scenario}: {len(points)} trials, seeds 1..{args.seeds}")
    md = render_md(info, front, objs, refs, space_keys)
    (out / "tune.md").write_text(md)
    print(f"tune: {len(points)} trials ({time.monotonic() - t0:.0f} s); outputs in {out}",
          file=sys.stderr)
    if args.best is None:
        print(md)
        return 0
    best = best_point([p for p in points if p["feasible"]], objs, bounds)
    if best is None:
        print(f"tune: no feasible trial within {args.best}", file=sys.stderr)
        return 1
    print(f"# trial {best['number']}: " + ", ".join(
        f"{k} = {_f(v)}" for k, v in best["figures"].items()), file=sys.stderr)
    print(preset_toml(cfg, args.scenario, args.name or f"{args.scenario}_tuned",
                      best["params"]))
    return 0
