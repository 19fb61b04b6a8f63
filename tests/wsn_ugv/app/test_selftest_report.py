"""The timing report's frame (wsn_ugv/app/selftest/report.py) on hand-made figures: the
figure's summary and its ratio to the baseline, the table that ``wsn-ugv selftest``
prints, report.md and report.json, a section that could not be measured."""

from __future__ import annotations

import json

import pytest

from wsn_ugv.app.selftest.report import (
    REPORT_VERSION,
    Figure,
    Report,
    Section,
    host_figures,
    load,
    percentiles,
)

HOST = {"timer_wake_us": {"n": 500, "p50": 20.0, "p99": 50.0, "p99_9": 80.0, "max": 90.0},
        "steal_percent": 0.5, "stalls": {"count": 2, "windows_ns": [[1, 2], [5, 9]]}}
MACHINE = {"cpu": "Test CPU", "cpus": 2, "kernel": "6.1", "python": "3.11", "loadavg": [1.0]}


def _report() -> Report:
    fig = Figure.of("added_error", "us", [float(v) for v in range(1, 101)], base_p50=20.0,
                    base_p99=50.0, context={"rate_per_s": 200}, note="actual - scheduled")
    share = Figure("released_from_spin", "share", 10, 0.9, None, None, baseline="-")
    ok = Section("proxy", "The proxy", [fig, share], host=HOST, seconds=1.5,
                 facts={"model": "eta 20 ms"})
    bad = Section("relay", "The relay", error="zenoh not available: no module")
    return Report("short", [ok, bad], started=0.0, machine=dict(MACHINE))


def test_a_figure_summarizes_its_sample_and_its_ratio_to_the_baseline():
    p = percentiles([1.0, 2.0, 3.0, 4.0])
    assert p == {"n": 4, "p50": 2.5, "p99": pytest.approx(3.97), "max": 4.0}
    assert percentiles([]) == {"n": 0, "p50": None, "p99": None, "max": None}
    f = _report().sections[0].figures[0]
    assert (f.n, f.p50, f.max) == (100, 50.5, 100.0)
    assert f.p99 == pytest.approx(99.01)
    assert f.p99_over_base == pytest.approx(99.01 / 50.0)
    # No baseline, or a zero one, gives no ratio rather than a division's nonsense.
    assert Figure("x", "us", 1, 1.0, 2.0).p99_over_base is None
    assert Figure("x", "us", 1, 1.0, 2.0, base_p99=0.0).p99_over_base is None
    assert Figure("x", "us", 0, None, None, base_p99=5.0).p99_over_base is None
    j = f.to_json()
    assert j["p99_over_base"] == pytest.approx(f.p99 / 50.0)
    assert j["context"] == {"rate_per_s": 200} and j["baseline"] == "host timer wake-up"
    assert host_figures(HOST) == (20.0, 50.0)
    assert host_figures(None) == (None, None) and host_figures({"error": "x"}) == (None, None)


def test_the_table_has_one_row_per_figure_and_says_what_was_not_measured():
    table = _report().table().splitlines()
    assert table[0].split() == ["section", "figure", "conditions", "n", "p50", "p99",
                                "baseline", "p50", "baseline", "p99", "p99", "/", "baseline",
                                "p99"]
    assert set(table[1]) == {"-", " "}
    assert table[2].split() == ["proxy", "added_error", "(us)", "rate_per_s=200", "100",
                                "50.5", "99", "20", "50", "2"]
    assert table[3].split() == ["proxy", "released_from_spin", "(share)", "10", "0.9", "-",
                                "-", "-", "-"]
    assert table[4].split()[:3] == ["relay", "not", "measured"]
    assert "zenoh not available" in table[4]
    assert len(table) == 5
    # The columns line up: every row's n starts where the header's does.
    col = table[0].index(" n ") + 1
    assert table[2][col:].startswith("100")


def test_report_md_gives_the_host_the_facts_and_each_figure_with_its_note(tmp_path):
    md = _report().markdown()
    assert md.startswith("# Timing report (short)")
    assert "Host: Test CPU, 2 CPUs, kernel 6.1, Python 3.11" in md
    assert "## The proxy" in md and "## The relay" in md
    assert ("Host in this run: timer wake-up p50 20 us, p99 50 us, steal 0.5 %, stalls "
            "over the threshold 2. Took 1.5 s.") in md
    assert "- model: eta 20 ms" in md
    assert ("| added_error (us) | rate_per_s 200 | 100 | 50.5 | 99 | 100 | host timer "
            "wake-up | 20 | 50 | 2 |") in md
    assert "- added_error: actual - scheduled" in md
    assert "Not measured: zenoh not available: no module" in md


def test_report_json_holds_every_section_and_is_checked_for_its_layout(tmp_path):
    r = _report()
    j, md = r.write(tmp_path / "out")
    assert md.read_text() == r.markdown() + "\n"
    d = load(j)
    assert d["version"] == REPORT_VERSION and d["budget"] == "short"
    assert d["started"] == "1970-01-01T00:00:00Z" and d["machine"] == MACHINE
    assert "python" in d["environment"]
    proxy, relay = d["sections"]
    assert (proxy["name"], proxy["error"], proxy["seconds"]) == ("proxy", None, 1.5)
    assert [f["name"] for f in proxy["figures"]] == ["added_error", "released_from_spin"]
    assert proxy["figures"][0]["n"] == 100 and proxy["facts"] == {"model": "eta 20 ms"}
    # The stall windows stay out of the report (and the section's own host is untouched).
    assert proxy["host"]["stalls"] == {"count": 2}
    assert r.sections[0].host["stalls"]["windows_ns"] == [[1, 2], [5, 9]]
    assert relay == {"name": "relay", "title": "The relay", "seconds": 0.0,
                     "error": "zenoh not available: no module", "facts": {}, "host": {},
                     "figures": []}
    j.write_text(json.dumps({**d, "version": REPORT_VERSION + 1}))
    with pytest.raises(ValueError, match="re-run `make bench`"):
        load(j)


def test_a_figure_measured_at_several_rates_has_its_note_once():
    figs = [Figure.of("added_error", "us", [1.0, 2.0], context={"rate_per_s": r},
                      note="actual send - scheduled release") for r in (200, 2000)]
    md = Report("short", [Section("proxy", "The proxy", figs)]).markdown()
    assert md.count("- added_error: actual send - scheduled release") == 1
    assert md.count("| added_error (us) |") == 2
