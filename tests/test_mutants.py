"""The mutation audit's list (benchmarks/mutants.py, issue 23 item 6) still applies to this
tree: every mutant's old text occurs exactly once in its file, the mutated file compiles,
the ids are unique and the targeted tests exist. Cheap (text matches only, no run), so a
refactor that moves a mutated line breaks it here, in the fast tier, not silently in the
audit."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mutants():
    spec = importlib.util.spec_from_file_location("_mutants", ROOT / "benchmarks" / "mutants.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["_mutants"] = mod
    spec.loader.exec_module(mod)
    yield mod
    del sys.modules["_mutants"]


def test_every_listed_mutant_still_applies(mutants):
    assert mutants.check_all(ROOT) == []
    assert len(mutants.MUTANTS) >= 30
    # The audit's kinds (issue 23 item 6) are in the list.
    ids = {m.id[:2] for m in mutants.MUTANTS}
    assert {"a-", "b-", "c-", "d-", "e-", "f-", "g-", "h-"} <= ids
    assert all(m.tests for m in mutants.MUTANTS)


def test_a_mutant_that_does_not_match_exactly_once_is_refused(mutants, tmp_path):
    M = mutants.Mutant
    (tmp_path / "m.py").write_text("x = 1\ny = 1\n")
    twice = M("twice", "m.py", "= 1", "= 2", "two matches")
    gone = M("gone", "m.py", "z = 1", "z = 2", "no match")
    broken = M("broken", "m.py", "x = 1", "x = (", "does not compile")
    ok = M("ok", "m.py", "x = 1", "x = 2", "one match")
    with pytest.raises(mutants.MutantError, match="2 times"):
        mutants.apply(twice, "x = 1\ny = 1\n")
    problems = mutants.check_all(tmp_path, [twice, gone, broken, ok, ok])
    assert [p.split(":")[0] for p in problems] == ["twice", "gone", "broken", "ok"]
    assert "a second mutant with this id" in problems[-1]
    assert mutants.apply(ok, "x = 1\ny = 1\n") == "x = 2\ny = 1\n"


def test_the_verdict_reads_pytests_exit_status(mutants):
    v = mutants._verdict
    assert v(0, "") == ("survived", None)
    assert v(1, "FAILED tests/a.py::test_b - assert 1\n") == ("killed", "tests/a.py::test_b")
    assert v(2, "ERROR tests/a.py - ImportError") == ("killed", "tests/a.py")
    assert v(None, "") == ("killed", "time-out")
    assert v(5, "no tests ran")[0] == "error"  # nothing collected kills nothing
    assert v(4, "")[0] == "error"


def test_the_red_tests_of_a_baseline_are_read_from_the_summary(mutants):
    out = ("F.\n=== short test summary info ===\n"
           "FAILED tests/a.py::test_b[x-1] - AssertionError\n"
           "ERROR tests/c.py - ImportError: boom\nFAILED tests/a.py::test_b[x-1] - again\n")
    assert mutants.failing(out) == ["tests/a.py::test_b[x-1]", "tests/c.py"]
    assert mutants.failing("2 passed\n") == []
