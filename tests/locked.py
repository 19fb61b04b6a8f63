"""Table 1's golden (docs/table1.json) through :mod:`tests.goldens`.

docs/table1.json records the numerical environment it was made in (``wsn-ugv table1
--json``: package versions, BLAS kernels, SIMD targets, python, machine). Within the lock
and in that environment the tests compare Table 1 with it exactly; elsewhere (another CPU,
or ``make test-latest``) within :data:`LATEST_RTOL` relative, and they print why, so that
the looser comparison is never silent. The comparison itself is :class:`tests.goldens.Golden`'s,
the one every float golden of the suite uses.
"""

from __future__ import annotations

import json
from functools import cache
from typing import Any

from tests.goldens import LATEST_RTOL, ROOT, Golden, drift, environment_drift, lock_pins

__all__ = ["LATEST_RTOL", "describe", "drift", "kernel_drift", "lock_pins", "table1",
           "table_differences", "within_lock"]

TABLE1 = ROOT / "docs" / "table1.json"


@cache
def table1() -> Golden:
    """docs/table1.json as a golden, with the environment it records."""
    return Golden("docs/table1.json", json.loads(TABLE1.read_text()).get("environment"))


def kernel_drift() -> dict[str, tuple[Any, Any]]:
    """Where this process's numerical environment (BLAS kernels, SIMD targets, python,
    machine, numeric packages) differs from the one that made docs/table1.json:
    key -> (recorded, here)."""
    return environment_drift(table1().environment)


def within_lock() -> bool:
    """The locked versions in the environment that made docs/table1.json: the same bits."""
    return table1().exact


def table_differences(got: Any, want: Any, where: str = "", rtol: float | None = None) -> list[str]:
    """Where ``got`` differs from ``want`` (nested dicts and lists of JSON values).

    ``rtol=None`` means: exactly within the lock, :data:`LATEST_RTOL` relative outside it
    (floats only; counts, flags and names are always compared exactly).
    """
    return table1().differences(got, want, where, rtol)


def describe() -> str:
    """One line for the test log: which comparison applies to Table 1, and why."""
    return table1().describe()
