"""The README is a five-minute tour and the manual in docs/ holds the rest (issue 25, item 6).

What is checked here, on the text: the README's length and its two commands; every heading
the README had before the manual took its sections over is a heading of some page of the
manual; every ``wsn-ugv`` command and every flag of :class:`common.link_params.LinkParams`
is named in the manual; the README's and the pages' relative links lead to files that
exist. That the manual builds, its links between pages and to headings included, is
``make docs`` (Sphinx with warnings as errors), which ``make test`` runs; it is not a test
here because it takes seconds and needs no Python of ours beyond the import.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from common.link_params import LinkParams
from wsn_ugv.app.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"
MAX_README_LINES = 150

# The headings of README.md at 4014529, before its manual moved into docs/: each must be a
# heading (of any level) of some page there, so that no section was lost on the way.
OLD_README_HEADINGS = (
    "wsn-ugv",
    "Two commands",
    "A locked environment",
    "The tests",
    "Using it",
    "Sweeps on a Dask cluster",
    "Real time on the wall clock",
    "How well this host keeps time: `wsn-ugv selftest` and `make bench`",
    "Authenticated datagrams",
    "Zenoh",
    "The live view in Rerun",
    "docker compose",
    "Configuration",
    "Plug-ins: your own trigger, estimator or link",
    "Table 1, reproduced",
    "The energy-accuracy front: `wsn-ugv tune`",
    "The limits: `soak --find-limit`",
    "Documentation",
    "Benchmarks",
)

# The two commands, exactly as the README gave them before (and .ci/run relies on).
TWO_COMMANDS = (
    "make run     # set up (.venv), then run the main job",
    "make test    # set up (.venv), then lint (ruff) and run the whole test suite",
)


def pages() -> list[Path]:
    """Every Markdown page of the manual (docs/tune/ holds a tuner's output, not pages)."""
    return sorted(p for p in DOCS.rglob("*.md") if DOCS / "tune" not in p.parents)


def headings(text: str) -> list[str]:
    """The Markdown headings of ``text``, outside code fences (a ``# comment`` in a shell
    block is not a heading)."""
    out, fence = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and (m := re.match(r"^#{1,6} (.+?)\s*$", line)):
            out.append(m.group(1))
    return out


@pytest.fixture(scope="module")
def manual() -> str:
    return "\n".join(p.read_text(encoding="utf-8") for p in pages())


def test_readme_is_short_and_keeps_the_two_commands():
    text = README.read_text(encoding="utf-8")
    n = len(text.splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines; the manual (docs/) takes the rest"
    for line in TWO_COMMANDS:
        assert line in text.splitlines(), f"README.md lost the command line {line!r}"
    assert "docs/index.md" in text, "README.md does not link the manual"


def test_every_old_readme_heading_is_a_heading_of_the_manual():
    have = {h for p in pages() for h in headings(p.read_text(encoding="utf-8"))}
    missing = [h for h in OLD_README_HEADINGS if h not in have]
    assert not missing, f"sections of the old README in no page of docs/: {missing}"


def test_headings_outside_code_fences_only():
    # The heading scanner is what the test above stands on: a shell comment is not a heading.
    text = "# Title\n\n```sh\n# a comment\n```\n\n## Section\n"
    assert headings(text) == ["Title", "Section"]


def commands() -> list[str]:
    parser = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices)


def test_every_command_is_documented(manual):
    names = commands()
    assert {"simulate", "table1", "demo", "soak", "tune", "netem", "plugins"} <= set(names)
    missing = [c for c in names if not re.search(rf"wsn-ugv {re.escape(c)}\b", manual)]
    assert not missing, f"wsn-ugv commands named in no page of docs/: {missing}"


def test_every_link_flag_is_documented(manual):
    flags = [LinkParams.flag(n) for n in LinkParams.names()]
    assert "--rate-kbit" in flags and "--loss" in flags
    missing = [f for f in flags if not re.search(rf"(?<![\w-]){re.escape(f)}(?![\w-])", manual)]
    assert not missing, f"LinkParams flags named in no page of docs/: {missing}"


LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)\s]*)?\)")


@pytest.mark.parametrize("doc", [README, *pages()], ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_lead_to_files(doc):
    text = doc.read_text(encoding="utf-8")
    broken = [
        target
        for target in LINK.findall(text)
        if "://" not in target
        and not target.startswith("mailto:")
        and not (doc.parent / target).exists()
    ]
    assert not broken, f"{doc.relative_to(ROOT)} links to files that are not there: {broken}"


def test_the_plugin_guide_lists_every_attribute_of_system():
    """docs/plugins.md, "What a plug-in may read from `system`": every field and property of
    common.system.System (its two caches excepted) with its unit, so the table cannot fall
    behind the class."""
    import dataclasses
    import inspect

    from common.system import System

    text = (ROOT / "docs" / "plugins.md").read_text()
    names = {f.name for f in dataclasses.fields(System)} | {
        n for n, v in inspect.getmembers(System) if isinstance(v, property)}
    for name in sorted(names - {"gain_cache", "design_cache"}):
        assert f"| `system.{name}` |" in text, name
