"""Virtual-time runs of one scenario's ``(overrides, seed)`` jobs, and the values of the
dotted keys they set: the one evaluation path of ``soak`` (its grid and ``--find-limit``)
and ``tune``.

:func:`run_summary` is the job a worker runs (one seed at one set of dotted overrides; the
run's summary, :mod:`wsn_ugv.app.summary`); :func:`run_jobs` runs a list of them through
the execution backend (:mod:`wsn_ugv.app.execution`); :func:`parse_value` reads a value
given on the command line for a dotted key.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from typing import Any

from common.config import load_config, resolve_scenario, with_overrides

__all__ = ["parse_value", "run_jobs", "run_summary"]

def parse_value(text: str) -> Any:
    """One axis value: a TOML scalar (number, true/false, quoted string) or a bare string."""
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


_SYSTEMS: dict[tuple[Any, ...], Any] = {}


def run_summary(job: tuple[str | None, str, tuple[tuple[str, Any], ...], int]) -> dict[str, Any]:
    """One seed of one grid point in virtual time (where the execution backend runs it);
    the run's summary. The configuration comes as its TOML text (a worker on another
    machine has no file of ours)."""
    from common.system import build_system
    from wsn_ugv.app.execution import kept
    from wsn_ugv.app.sim import VirtualRunner

    config_text, scenario, over, seed = job

    def make() -> Any:
        cfg = with_overrides(load_config(text=config_text, source="--config"), scenario,
                             dict(over))
        return build_system(resolve_scenario(cfg, scenario))

    system = kept(_SYSTEMS, (config_text, scenario, over), make)
    # Rings, not every record: a soak point may be a long run (run.laps).
    return VirtualRunner(system, seed, keep_records=False).run().summary()


def run_jobs(
    config: str | None,
    scenario: str,
    jobs: list[tuple[dict[str, Any], int]],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    backend: Any = None,  # noqa: ANN401 - an open wsn_ugv.app.execution.Backend
    scheduler: str | None = None,
) -> list[dict[str, Any]]:
    """The run summaries of ``(overrides, seed)`` jobs of one scenario in virtual time, in
    job order: the one evaluation path of ``soak --find-limit`` and ``tune``, through the
    execution backend (an open ``backend``, kept across a caller's batches so its workers
    keep the systems they built; or one made of ``workers`` and ``scheduler``)."""
    from contextlib import nullcontext

    from common.config import read_config_text
    from wsn_ugv.app.execution import Backend, in_order

    text = read_config_text(config)
    work = [(text, scenario, tuple(sorted(over.items())), seed) for over, seed in jobs]
    if not work:
        return []

    with nullcontext(backend) if backend is not None else Backend(scheduler, workers) as b:
        return in_order(b.map_unordered(run_summary, work), len(work), progress)
