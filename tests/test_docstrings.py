"""Every public class, function and method has a docstring, and module docstrings are short.

As python-control's docstrings_test.py does: every module of the project (floor, cores,
I/O kit, shells and app; see tests/layers.py) is imported and walked with :mod:`inspect`;
each public class, function, method and property *defined in it* must have a non-empty
docstring (a method that overrides a documented one may inherit it, as ``help()`` shows).
A module docstring says what the module is in at most :data:`MAX_MODULE_DOC_LINES` lines;
manuals go to README.md and docs/ (e.g. docs/transport.md). ``__main__`` modules run on
import, so they are read with :mod:`ast` instead. The public API that plug-ins and scripts
use (:data:`API`) goes further, as python-control's: each module has ``__all__``, and each
public function and method it exports has numpydoc ``Parameters`` (when it takes any) and
``Returns`` (when it returns a value) sections.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import re
import textwrap
from pathlib import Path

import pytest

from tests.layers import PACKAGES, module_name

ROOT = Path(__file__).resolve().parents[1]
MAX_MODULE_DOC_LINES = 20

# Modules exempt for now, each with its reason. An exemption that is no longer needed (the
# module is gone or passes) fails the test, so that none outlives its reason.
EXEMPT = {
    "netem.shell.proxy": "being rewritten by engineer `netem` into one netem engine with a UDP "
    "and a Zenoh port (issue 7, item 1); its 38-line module docstring and NetemProxy.configs are "
    "made to pass by the lead after that merge",
    "netem.shell.zenoh_relay": "being rewritten by engineer `netem` (issue 7, item 1), as "
    "netem.shell.proxy; 28-line module docstring, ZenohRelay.timer_backend",
}


def _files() -> dict[str, Path]:
    return {
        module_name(ROOT, p): p
        for pkg in PACKAGES
        for p in sorted((ROOT / pkg).rglob("*.py"))
        if "__pycache__" not in p.parts
    }


MODULES = _files()


def _own_class_doc(cls: type) -> str | None:
    doc = cls.__dict__.get("__doc__")
    # dataclasses and NamedTuples make up "Name(field: type, ...)" when there is none.
    if doc and (dataclasses.is_dataclass(cls) or issubclass(cls, tuple)):
        if doc.startswith(cls.__name__ + "("):
            return None
    return doc


def undocumented(module: object) -> list[str]:
    """The public classes, functions, methods and properties of ``module`` with no docstring."""
    name = module.__name__  # type: ignore[attr-defined]
    out: list[str] = []
    for attr, obj in vars(module).items():
        if attr.startswith("_") or getattr(obj, "__module__", None) != name:
            continue
        if inspect.isclass(obj):
            if not (_own_class_doc(obj) or "").strip():
                out.append(attr)
            for m, member in obj.__dict__.items():
                if m.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if not (inspect.isfunction(member) or isinstance(member, property)):
                    continue
                target = member if isinstance(member, property) else getattr(obj, m)
                if not (inspect.getdoc(target) or "").strip():
                    out.append(f"{attr}.{m}")
        elif inspect.isfunction(obj) and not (obj.__doc__ or "").strip():
            out.append(attr)
    return out


def undocumented_in_source(tree: ast.Module) -> list[str]:
    """As :func:`undocumented`, from the syntax tree (top-level defs and their methods)."""
    out: list[str] = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            if not node.name.startswith("_") and not ast.get_docstring(node):
                out.append(node.name)
    return out


def module_doc_problem(name: str, path: Path) -> str | None:
    doc = ast.get_docstring(ast.parse(path.read_text(), str(path)))
    if not doc or not doc.strip():
        return f"{name} has no module docstring"
    n = len(doc.strip().splitlines())
    if n > MAX_MODULE_DOC_LINES:
        return (f"{name}'s module docstring has {n} lines (> {MAX_MODULE_DOC_LINES}): say what "
                "the module is; the manual goes to README.md or docs/")
    return None


def problems(name: str, path: Path) -> list[str]:
    """What is wrong with the docstrings of module ``name``."""
    found = [p for p in [module_doc_problem(name, path)] if p]
    if name.split(".")[-1] == "__main__":
        missing = undocumented_in_source(ast.parse(path.read_text(), str(path)))
    else:
        missing = undocumented(importlib.import_module(name))
    found += [f"{name}.{m} has no docstring" for m in missing]
    return found


@pytest.mark.parametrize("name", sorted(set(MODULES) - set(EXEMPT)))
def test_every_public_object_has_a_docstring(name):
    found = problems(name, MODULES[name])
    assert not found, "\n".join(found)


@pytest.mark.parametrize("name", sorted(EXEMPT))
def test_each_exemption_is_still_needed(name):
    assert name in MODULES, f"{name} no longer exists: remove it from EXEMPT"
    assert problems(name, MODULES[name]), f"{name} passes now: remove it from EXEMPT"


def test_the_named_objects_are_documented_with_their_equations():
    """The issue's examples, and that the docstrings cite the paper where they apply."""
    from base_station.station import BaseStation
    from base_station.tvdrkf import TVDRKF
    from common.system import build_system
    from sensor_node.node import SensorNode

    for obj in (SensorNode, BaseStation, BaseStation.receive_datagram, build_system):
        assert (inspect.getdoc(obj) or "").strip(), obj
    assert "(13)" in inspect.getdoc(SensorNode)
    assert "(15)" in inspect.getdoc(BaseStation) and "(29)-(35)" in inspect.getdoc(BaseStation)
    assert "(17)" in inspect.getdoc(TVDRKF.correct) and "(18)" in inspect.getdoc(TVDRKF.gain)
    assert "(20)" in inspect.getdoc(TVDRKF.predict)


def test_the_checker_catches_a_missing_docstring_and_a_manual(tmp_path, monkeypatch):
    """Planted: a public function without a docstring, a method without one, a manual."""
    pkg = tmp_path / "planted_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('"""A package."""\n')
    manual = "\n".join(f"line {i}" for i in range(MAX_MODULE_DOC_LINES + 1))
    (pkg / "mod.py").write_text(
        f'"""{manual}"""\n\n'
        "from dataclasses import dataclass\n\n\n"
        "def documented():\n    '''Yes.'''\n\n\n"
        "def bare():\n    pass\n\n\n"
        "@dataclass\nclass Rec:\n    x: int\n\n\n"
        "class Thing:\n    '''A thing.'''\n\n    def act(self):\n        pass\n\n"
        "    @property\n    def size(self):\n        return 1\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    found = problems("planted_pkg.mod", pkg / "mod.py")
    assert any("module docstring has 21 lines" in f for f in found), found
    assert {f.split(" ")[0] for f in found[1:]} == {
        "planted_pkg.mod.bare", "planted_pkg.mod.Rec", "planted_pkg.mod.Thing.act",
        "planted_pkg.mod.Thing.size",
    }


# -- the public API: numpydoc sections and __all__ ---------------------------------------------

#: The modules plug-ins and scripts program against: the contracts, the floor's declarations,
#: the cores' classes, the run summary and Table 1.
API = (
    "common.blas", "common.config", "common.core", "common.errors", "common.events",
    "common.link_params", "common.plugins", "sensor_node.node", "base_station.station",
    "netem.engine", "netem.link", "netem.stages", "wsn_ugv.app.summary", "wsn_ugv.app.table1",
)

#: Methods left for now, each with its reason (an exemption no longer needed fails).
API_EXEMPT: dict[str, str] = {}


def numpydoc_sections(doc: str) -> set[str]:
    """The numpydoc section titles of ``doc`` (a title line underlined with dashes)."""
    lines = doc.splitlines()
    return {a.strip() for a, b in zip(lines, lines[1:], strict=False)
            if a.strip() and re.fullmatch(r"-{3,}", b.strip())
            and len(b.strip()) >= len(a.strip())}


def _returns_value(fn: object) -> bool:
    ann = getattr(fn, "__annotations__", {}).get("return", inspect.Signature.empty)
    if ann is not inspect.Signature.empty:
        return ann not in ("None", None, "NoReturn")
    # No annotation: a ``return <value>`` in its body says it returns one.
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))  # type: ignore[arg-type]
    return any(isinstance(n, ast.Return) and n.value is not None
               and not (isinstance(n.value, ast.Constant) and n.value.value is None)
               for n in ast.walk(tree.body[0]))


def missing_sections(qual: str, fn: object) -> list[str]:
    """``qual: no Parameters section`` / ``... Returns ...`` for each section ``fn`` lacks."""
    have = numpydoc_sections(inspect.getdoc(fn) or "")
    takes = [p for p in inspect.signature(fn).parameters if p not in ("self", "cls")]  # type: ignore[arg-type]
    out = []
    if takes and "Parameters" not in have:
        out.append(f"{qual}: no Parameters section")
    if _returns_value(fn) and not have & {"Returns", "Yields"}:
        out.append(f"{qual}: no Returns section")
    return out


def api_problems(module: object) -> list[str]:
    """What a module of the public API lacks: ``__all__``, or numpydoc sections on the
    functions and on the methods of the classes it exports (defined in it)."""
    name = module.__name__  # type: ignore[attr-defined]
    if not hasattr(module, "__all__"):
        return [f"{name} has no __all__"]
    out: list[str] = []
    for attr in module.__all__:  # type: ignore[attr-defined]
        obj = getattr(module, attr)
        if getattr(obj, "__module__", None) != name:
            continue  # re-exported: checked where it is defined
        if inspect.isfunction(obj):
            out += missing_sections(f"{name}.{attr}", obj)
        elif inspect.isclass(obj):
            for m, member in obj.__dict__.items():
                if m.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if inspect.isfunction(member):
                    out += missing_sections(f"{name}.{attr}.{m}", getattr(obj, m))
    return out


@pytest.mark.parametrize("name", API)
def test_the_public_api_has_all_and_numpydoc_sections(name):
    found = [p for p in api_problems(importlib.import_module(name))
             if p.split(":")[0] not in API_EXEMPT]
    assert not found, "\n".join(found)


def test_each_api_exemption_is_still_needed():
    found = {p.split(":")[0] for name in API for p in api_problems(importlib.import_module(name))}
    assert set(API_EXEMPT) <= found, set(API_EXEMPT) - found


PLANTED_API = '''"""A module."""


def bare(x: int) -> int:
    """Twice x."""
    return 2 * x


def done(x: int) -> int:
    """Twice x.

    Parameters
    ----------
    x : int
        A number.

    Returns
    -------
    int
        Twice it.
    """
    return 2 * x


def tick() -> None:
    """Nothing in, nothing out."""


class Thing:
    """A thing."""

    def size(self, unit: str):
        """Its size.

        Parameters
        ----------
        unit : str
            The unit.
        """
        return 1
'''


def test_the_api_checker_catches_missing_sections_and_all(tmp_path, monkeypatch):
    """Planted: no __all__; a function with an argument and a value but no sections; a
    method without Returns (no annotation: its ``return 1`` says it); a documented function
    and a procedure of no arguments pass."""
    pkg = tmp_path / "planted_api"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('"""A package."""\n')
    (pkg / "noall.py").write_text(PLANTED_API)
    (pkg / "mod.py").write_text(PLANTED_API + '\n\n__all__ = ["Thing", "bare", "done", "tick"]\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    assert api_problems(importlib.import_module("planted_api.noall")) == [
        "planted_api.noall has no __all__"]
    assert api_problems(importlib.import_module("planted_api.mod")) == [
        "planted_api.mod.Thing.size: no Returns section",
        "planted_api.mod.bare: no Parameters section",
        "planted_api.mod.bare: no Returns section",
    ]
