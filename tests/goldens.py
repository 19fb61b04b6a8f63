"""Float goldens: exact in the numerical environment that wrote them, close elsewhere.

A virtual-time result is bit-for-bit deterministic for one numerical environment: the
package versions (numpy's and scipy's kernels change the last bits of a sum between
releases) and the kernels that OpenBLAS and numpy pick for the CPU at run time (a SkylakeX
and a Haswell dgemm round differently; :mod:`wsn_ugv.app.environment` records them). So a
golden file that holds floats records the environment that wrote it, and a test compares
with it through a :class:`Golden`:

- in that environment (every package at its requirements.lock pin, and the recorded
  python, machine, packages, BLAS kernels and SIMD targets equal to this process's):
  exactly, and a golden of datagrams byte for byte;
- anywhere else, or when the file records no environment (it was written before the
  environments were recorded: its writer's is unknown, so never assumed to be this one):
  every float within :data:`LATEST_RTOL` relative, every count, flag, name and index
  exactly, and a datagram by its fields decoded with the project's wire codec.

:meth:`Golden.describe` says which comparison applies, and why, for the test log: the
looser comparison is never silent. A new CPU kind is not a failure; a changed result is:
a changed gain or a forgotten state field moves a value by far more than the last bits.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
#: Relative tolerance of a float outside the writer's environment. A reordered sum moves the
#: last bits, about 1e-12 relative after a whole run's feedback (Table 1 across releases, the
#: checkpoint's control datagrams from a SkylakeX to a Haswell kernel); a changed result
#: moves far more.
LATEST_RTOL = 1e-9
#: The keys of :func:`wsn_ugv.app.environment.environment` that decide the bits.
ENV_KEYS = ("python", "machine", "packages", "blas", "numpy_simd")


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
def here() -> dict[str, Any]:
    """This process's numerical environment (:func:`wsn_ugv.app.environment.environment`)."""
    from wsn_ugv.app.environment import environment

    return environment()


def environment_drift(recorded: Mapping[str, Any] | None) -> dict[str, tuple[Any, Any]]:
    """Where this process's environment differs from ``recorded``: key -> (recorded, here).
    ``None`` (a file that records none) differs in every key."""
    now = here()
    rec = recorded or {}
    return {k: (rec.get(k), now[k]) for k in ENV_KEYS if rec.get(k) != now[k]}


class Golden:
    """A golden file's values, and the environment that wrote them (None: unknown).

    ``name`` is what the log calls it (its path); ``rtol`` the relative tolerance of a float
    outside that environment.
    """

    def __init__(self, name: str, environment: Mapping[str, Any] | None,
                 rtol: float = LATEST_RTOL) -> None:
        self.name = name
        self.environment = None if environment is None else dict(environment)
        self.rtol = rtol

    @property
    def exact(self) -> bool:
        """This process is in the environment that wrote the file: the same bits."""
        return (self.environment is not None and not drift()
                and not environment_drift(self.environment))

    def describe(self) -> str:
        """One line for the test log: which comparison applies, and why."""
        if self.exact:
            return (f"within requirements.lock, in {self.name}'s numerical environment: "
                    "compared bit for bit")
        if self.environment is None:
            why = ["it records no numerical environment (written before they were recorded: "
                   "its writer's is unknown)"]
        else:
            why = [f"{n} {h or 'missing'} (lock {w})" for n, (w, h) in sorted(drift().items())]
            why += [f"{k} {_short(h)} ({self.name}: {_short(r)})"
                    for k, (r, h) in sorted(environment_drift(self.environment).items())]
        return (f"not the numerical environment of {self.name} ({'; '.join(why)}): floats "
                f"compared within {self.rtol:g} relative, everything else exactly")

    def differences(self, got: Any, want: Any, where: str = "",
                    rtol: float | None = None) -> list[str]:
        """Where ``got`` differs from ``want`` (nested dicts, lists and tuples of JSON
        values, bytes). ``rtol=None``: 0 in the writer's environment, :attr:`rtol`
        elsewhere; counts, flags, names and bytes are always compared exactly."""
        if rtol is None:
            rtol = 0.0 if self.exact else self.rtol
        return differences(got, want, where, rtol)

    def datagram_differences(self, got: list[bytes], want: list[bytes],
                             decode: Callable[[bytes], Any], where: str = "") -> list[str]:
        """Where the datagrams ``got`` differ from ``want``: byte for byte in the writer's
        environment; elsewhere the fields ``decode`` (the project's wire codec: bytes ->
        a message dataclass) reads from each, floats within :attr:`rtol`."""
        if self.exact:
            return [] if got == want else [f"{where}: {[g.hex() for g in got]} != "
                                           f"{[w.hex() for w in want]} (bytes)"]
        if len(got) != len(want):
            return [f"{where}: {len(got)} datagrams != {len(want)}"]
        out = []
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            out += self.differences(fields_of(decode(g)), fields_of(decode(w)), f"{where}[{i}]")
        return out


def fields_of(msg: Any) -> Any:
    """A decoded message as nested plain values: a dataclass becomes a dict of its fields."""
    if dataclasses.is_dataclass(msg) and not isinstance(msg, type):
        return {f.name: fields_of(getattr(msg, f.name)) for f in dataclasses.fields(msg)}
    if isinstance(msg, list | tuple):
        return [fields_of(v) for v in msg]
    return msg


def differences(got: Any, want: Any, where: str = "", rtol: float = 0.0) -> list[str]:
    """Where ``got`` differs from ``want``: floats within ``rtol`` relative (0: exactly),
    everything else exactly; a list per element, a dict per key."""
    if isinstance(got, dict) and isinstance(want, dict):
        out = []
        for k in sorted(set(got) | set(want), key=repr):
            out += differences(got.get(k), want.get(k), f"{where}.{k}" if where else str(k),
                               rtol)
        return out
    if (isinstance(got, list | tuple) and isinstance(want, list | tuple)
            and len(got) == len(want)):
        out = []
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            out += differences(g, w, f"{where}[{i}]", rtol)
        return out
    if (type(got) is float and type(want) is float and rtol > 0
            and math.isclose(got, want, rel_tol=rtol, abs_tol=0.0)):
        return []
    if type(got) is not type(want) and not (_number(got) and _number(want)):
        return [f"{where}: {_short(got)} != {_short(want)} (types)"]
    if got == want:
        return []
    rel = ""
    if _number(got) and _number(want) and want:
        rel = f" (rel {abs(got - want) / abs(want):.2e})"
    return [f"{where}: {_short(got)} != {_short(want)}{rel}"]


def _number(v: Any) -> bool:
    return type(v) in (int, float)


def _short(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 160 else s[:157] + "..."
