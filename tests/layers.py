"""The layer contract of docs/design.md ("Layers"), checked on the source text.

Every ``import`` and ``from ... import`` statement counts, wherever it is: at the top,
inside a function, under ``if TYPE_CHECKING``. A module's layer comes from its name:

* floor: ``common`` and everything in it;
* core: the sans-IO modules of ``sensor_node``, ``base_station`` and ``netem``;
* shell: the I/O modules of those packages (:data:`SHELL_MODULES`), which drive a core;
* kit: ``wsn_io``, the I/O kit the shells share;
* app: ``wsn_ugv`` itself and ``wsn_ugv.app``, the orchestration and the CLI.

The contract: the floor imports nothing of the project but itself; a core imports the
floor and its own package's cores; the kit imports the floor and itself; a shell imports
the floor, the kit and its own package; the app imports anything. The floor and the
cores are sans-IO: they import no clock, socket, event loop or thread module. And the
project's module graph has no cycle.
"""

from __future__ import annotations

import ast
import graphlib
from dataclasses import dataclass
from functools import cache
from pathlib import Path

PACKAGES = ("common", "sensor_node", "base_station", "netem", "wsn_io", "wsn_ugv")
CORE_PACKAGES = ("sensor_node", "base_station", "netem")
# What "never reads a clock, sleeps or touches a socket" forbids in the floor and cores.
IO_MODULES = frozenset(
    {"asyncio", "socket", "selectors", "select", "time", "threading", "subprocess", "signal"}
)


@dataclass(frozen=True)
class Violation:
    """One import that breaks the contract (or a cycle, with ``imported`` the path)."""

    importer: str
    imported: str
    line: int
    rule: str

    def __str__(self) -> str:
        return f"{self.importer}:{self.line} imports {self.imported}: {self.rule}"


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer(mod: str) -> str:
    """The layer of a module, from its path alone (no hand list to drift)."""
    parts = mod.split(".")
    top = parts[0]
    if top == "common":
        return "floor"
    if top in CORE_PACKAGES:
        return "shell" if len(parts) > 1 and parts[1] in ("shell", "__main__") else "core"
    if top == "wsn_io":
        return "kit"
    return "app"


@cache
def _import_nodes(text: str) -> tuple[tuple[str, str, int, tuple[str, ...], int], ...]:
    """The import statements of a module's source, parsed once per distinct source text
    (the planted-violation tests copy the tree many times): (kind, name, level, names,
    line) with kind ``import``, ``from`` or ``dynamic``."""
    out: list[tuple[str, str, int, tuple[str, ...], int]] = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            out.extend(("import", a.name, 0, (), node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            out.append(("from", node.module or "", node.level,
                        tuple(a.name for a in node.names), node.lineno))
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and (
                (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                or (isinstance(node.func, ast.Name) and node.func.id in ("__import__",
                                                                         "import_module"))
            )
        ):
            out.append(("dynamic", node.args[0].value, 0, (), node.lineno))
    return tuple(out)


def _imports(text: str, known: set[str], module: str, is_pkg: bool) -> list[tuple[str, int]]:
    """(module, line) of every import in the source, resolved to the longest known module:
    ``import``, ``from ... import`` (relative ones resolved against ``module``), and the
    dynamic ``importlib.import_module("...")`` / ``__import__("...")`` with a literal name."""

    def resolve(name: str) -> str:
        while name and name not in known and "." in name:
            name = name.rsplit(".", 1)[0]
        return name

    package = module if is_pkg else module.rpartition(".")[0]
    out: list[tuple[str, int]] = []
    for kind, name, level, names, line in _import_nodes(text):
        if kind != "from":
            out.append((resolve(name), line))
            continue
        base = name
        if level:
            parts = package.split(".")
            up = parts[: len(parts) - (level - 1)] if level > 1 else parts
            base = ".".join(up + ([base] if base else []))
        for a in names:
            sub = f"{base}.{a}"
            out.append((sub if sub in known else resolve(base), line))
    return out


def import_graph(root: Path) -> dict[str, list[tuple[str, int]]]:
    """Every project module under ``root`` and what it imports (stdlib and third party too)."""
    files = {
        module_name(root, p): p
        for pkg in PACKAGES
        if (root / pkg).is_dir()
        for p in sorted((root / pkg).rglob("*.py"))
    }
    known = set(files)
    return {
        m: _imports(p.read_text(), known, m, p.name == "__init__.py")
        for m, p in files.items()
    }


def allowed(importer: str, imported: str) -> str | None:
    """None if ``importer`` may import ``imported``, else the rule it breaks."""
    top = imported.split(".")[0]
    li = layer(importer)
    if top not in PACKAGES:
        if li in ("floor", "core") and top in IO_MODULES:
            return f"the {li} is sans-IO and may not import {top}"
        return None
    lj = layer(imported)
    own = importer.split(".")[0] == top
    if li == "app":
        return None
    if li == "floor":
        return None if lj == "floor" else "the floor imports only the floor"
    if li == "core":
        if lj == "floor" or (lj == "core" and own):
            return None
        if lj == "core":
            return "cores are independent of each other"
        return f"a core may not import the {lj} layer"
    if li == "kit":
        return None if lj in ("floor", "kit") else "the I/O kit imports only the floor and itself"
    # shell
    if lj == "app":
        return "a shell may not import the app"
    if lj in ("floor", "kit") or own:
        return None
    return "a shell drives its own package's core only"


def check(root: Path) -> list[Violation]:
    """Every violation of the contract in the tree at ``root``, cycles included."""
    graph = import_graph(root)
    out: list[Violation] = []
    for mod, imports in graph.items():
        for imp, line in imports:
            if imp == mod:
                continue
            rule = allowed(mod, imp)
            if rule is not None:
                out.append(Violation(mod, imp, line, rule))
    deps = {m: {i for i, _ in imps if i in graph and i != m} for m, imps in graph.items()}
    try:
        graphlib.TopologicalSorter(deps).prepare()
    except graphlib.CycleError as e:
        cycle = list(e.args[1])
        out.append(Violation(cycle[0], " -> ".join(cycle), 0, "import cycle"))
    return out
