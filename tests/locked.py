"""The lock file, as the tests see it: is this the environment docs/table1.json was made in?

Table 1 is bit-for-bit deterministic for one numerical environment: the package versions
(numpy's and scipy's kernels change the last bits of a sum between releases) and the
kernels OpenBLAS and numpy pick for the CPU at run time (recorded in docs/table1.json's
``environment`` by ``wsn-ugv table1 --json``). Within the lock and on the same kernels
the tests compare Table 1 with docs/table1.json exactly; elsewhere (another CPU, or
``make test-latest``) within :data:`LATEST_RTOL` relative, and they print why, so that
the looser comparison is never silent.
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
LATEST_RTOL = 1e-9


def lock_pins(path: Path = LOCK) -> dict[str, str]:
    """Package name -> locked version, for the entries whose marker holds here."""
    pins: dict[str, str] = {}
    for line in path.read_text().splitlines():
        if not line or line[0] in "# \t-":
            continue
        req = Requirement(line.rstrip(" \\"))
        if req.marker is not None and not req.marker.evaluate():
            continue
        (spec,) = req.specifier
        assert spec.operator == "==", line
        pins[canonicalize_name(req.name)] = spec.version
    return pins


@cache
def drift() -> dict[str, tuple[str, str | None]]:
    """Locked packages whose installed version differs: name -> (locked, installed)."""
    out: dict[str, tuple[str, str | None]] = {}
    for name, want in lock_pins().items():
        try:
            have: str | None = metadata.version(name)
        except metadata.PackageNotFoundError:
            have = None
        if have != want:
            out[name] = (want, have)
    return out


@cache
def kernel_drift() -> dict[str, tuple[Any, Any]]:
    """Where this process's BLAS kernels, SIMD targets or Python differ from those that
    made docs/table1.json: key -> (recorded, here)."""
    from wsn_ugv.app.provenance import environment

    ref = json.loads((ROOT / "docs" / "table1.json").read_text()).get("environment", {})
    here = environment()
    return {k: (ref.get(k), here[k]) for k in ("python", "machine", "blas", "numpy_simd")
            if ref.get(k) != here[k]}


def within_lock() -> bool:
    """The locked versions on the kernels that made docs/table1.json: the same bits."""
    return not drift() and not kernel_drift()


def table_differences(got: Any, want: Any, where: str = "", rtol: float | None = None) -> list[str]:
    """Where ``got`` differs from ``want`` (nested dicts and lists of JSON values).

    ``rtol=None`` means: exactly within the lock, :data:`LATEST_RTOL` relative outside it
    (floats only; counts, flags and names are always compared exactly).
    """
    if rtol is None:
        rtol = 0.0 if within_lock() else LATEST_RTOL
    if isinstance(got, dict) and isinstance(want, dict):
        out = []
        for k in sorted(set(got) | set(want)):
            out += table_differences(got.get(k), want.get(k), f"{where}.{k}" if where else k,
                                     rtol)
        return out
    if isinstance(got, list) and isinstance(want, list) and len(got) == len(want):
        out = []
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            out += table_differences(g, w, f"{where}[{i}]", rtol)
        return out
    if (isinstance(got, float) and isinstance(want, float) and rtol > 0
            and math.isclose(got, want, rel_tol=rtol, abs_tol=0.0)):
        return []
    return [] if got == want else [f"{where}: {got!r} != {want!r}"]


def describe() -> str:
    """One line for the test log: which comparison applies, and why."""
    if within_lock():
        return ("within requirements.lock, on docs/table1.json's kernels: Table 1 compared "
                "bit for bit")
    why = [f"{n} {h or 'missing'} (lock {w})" for n, (w, h) in sorted(drift().items())]
    why += [f"{k} {h} (docs/table1.json: {r})" for k, (r, h) in sorted(kernel_drift().items())]
    return (f"not the environment of docs/table1.json ({'; '.join(why)}): Table 1 compared "
            f"within {LATEST_RTOL:g} relative")
