"""No command module imports another command module (docs/design.md, "Layers").

A command is what ``wsn-ugv`` mounts (:data:`wsn_ugv.app.cli.MOUNTS`) plus ``cli`` itself;
a command that is a package (``soak``) owns its submodules. What two commands share lives
in a module that is no command (``table1``, ``batch``, ``summary``, ``demo_run``, ...).
Every import statement counts, wherever it is, as in :mod:`tests.layers`.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.layers import PACKAGES, import_graph
from wsn_ugv.app.cli import MOUNTS

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = frozenset(
    {"wsn_ugv.app.cli"} | {m for m, *_ in MOUNTS.values() if m.startswith("wsn_ugv.app.")}
)


def command_of(module: str) -> str | None:
    """The command a module belongs to (itself, or the command package it is in), or None."""
    for c in COMMANDS:
        if module == c or module.startswith(c + "."):
            return c
    return None


def violations(root: Path) -> list[str]:
    """``importer:line imports imported`` for every import from one command into another."""
    out = []
    for importer, imports in import_graph(root).items():
        mine = command_of(importer)
        if mine is None:
            continue
        for imported, line in imports:
            theirs = command_of(imported)
            if theirs is not None and theirs != mine:
                out.append(f"{importer}:{line} imports {imported} (command {theirs})")
    return out


def test_the_commands_are_the_mounted_modules_and_cli():
    assert {"wsn_ugv.app.cli", "wsn_ugv.app.demo", "wsn_ugv.app.soak", "wsn_ugv.app.tune",
            "wsn_ugv.app.report", "wsn_ugv.app.selftest"} == COMMANDS
    assert command_of("wsn_ugv.app.soak.wall") == "wsn_ugv.app.soak"
    assert command_of("wsn_ugv.app.table1") is command_of("wsn_ugv.app.demo_run") is None


def test_no_command_imports_another():
    found = violations(ROOT)
    assert not found, "\n".join(found)


PLANTED = [
    # what main had: tune -> soak, soak -> demo, report -> cli
    ("wsn_ugv.app.tune", "from wsn_ugv.app import soak", "imports wsn_ugv.app.soak"),
    ("wsn_ugv.app.soak.wall", "def _w():\n    from wsn_ugv.app import demo",
     "imports wsn_ugv.app.demo"),
    ("wsn_ugv.app.report", "def _r():\n    from wsn_ugv.app.cli import MOUNTS",
     "imports wsn_ugv.app.cli"),
    # a submodule of another command's package
    ("wsn_ugv.app.tune", "from wsn_ugv.app.soak.grid import parse_axis",
     "imports wsn_ugv.app.soak.grid"),
]


@pytest.mark.parametrize(("module", "code", "message"), PLANTED)
def test_a_planted_command_import_is_caught(tmp_path, module, code, message):
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    path = tmp_path / (module.replace(".", "/") + ".py")
    path.write_text(path.read_text() + "\n" + code + "\n")
    found = violations(tmp_path)
    assert any(v.startswith(module + ":") and message in v for v in found), found
