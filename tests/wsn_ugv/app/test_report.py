"""wsn-ugv report: Table 1 through the table1 code, the figures, the energy, one HTML file."""

from __future__ import annotations

import json
import re

import pytest

from wsn_ugv.app import report
from wsn_ugv.app.cli import main
from wsn_ugv.app.table1 import aggregate

# Beside the shared Table 1 runs (tests/conftest.py), on their worker: the report is made
# once, and its table is checked against those runs rather than six more.
pytestmark = pytest.mark.xdist_group("table1")


@pytest.fixture(scope="module")
def rep(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(["report", "--runs", "2", "--scenarios", "b,d,e", "--out", str(out),
                 "--quiet", "--jobs", "2"]) == 0
    return out


def test_the_report_holds_table1_as_the_table1_command_computes_it(rep, table1_runs):
    # `wsn-ugv table1 --runs 2` is aggregate() of seeds 1-2, the first two of the shared
    # runs (each run is its seed's, whatever else runs: test_execution.py).
    j = json.loads((rep / "report.json").read_text())
    want = aggregate({s: table1_runs[s][:2] for s in ("b", "d", "e")}, 2)
    assert j["table1"]["scenarios"] == want["scenarios"]
    md = (rep / "report.md").read_text()
    assert "(paper 26.13)" in md and "## Relations" in md


def test_every_figure_is_drawn_and_embedded_in_one_self_contained_page(rep):
    names = {"fig_b.png", "fig_d.png", "fig11_disturbance.png", "fig12_events.png",
             "packets.png", "j4.png"}
    for n in names:
        data = (rep / n).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, n
    page = (rep / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(names)
    # Self-contained: nothing is fetched from anywhere.
    assert not re.search(r"""(src|href)=['"](?!data:)""", page)


def test_the_energy_section_counts_bytes_frames_and_battery(rep):
    j = json.loads((rep / "report.json").read_text())
    rows = {r["scenario"]: r for r in j["energy"]}
    # e sends fewer measurements than d (J4), so fewer bytes and a longer-lived battery
    # when the radio sleeps between round trips.
    assert rows["e"]["bytes_sent_sc"] < rows["d"]["bytes_sent_sc"]
    assert rows["e"]["battery_h_duty_cycled"] > rows["d"]["battery_h_duty_cycled"]
    # With packet-based control one control packet is several 127-byte frames.
    assert rows["d"]["bytes_sent_ca"] / rows["d"]["frames_sent_sc"] > 127
    for r in rows.values():
        assert 0 < r["radio_share_always_on"] < 1


def test_every_figure_of_the_summary_is_in_the_report_per_scenario(rep, table1_runs):
    """The report's "Run figures": every report figure of wsn_ugv/app/summary.py, per
    scenario, the mean over the seeds (path_error_p95, added in that one file, among them)."""
    from wsn_ugv.app.summary import figures_for

    j = json.loads((rep / "report.json").read_text())
    figs = j["run_figures"]
    assert set(figs) == {f.name for f in figures_for("report")}
    for name in ("b", "d", "e"):
        p95 = [r["path_error_p95"] for r in table1_runs[name][:2]]
        assert figs["path_error_p95"][name]["mean"] == pytest.approx(sum(p95) / 2, rel=1e-12)
        assert 0 < figs["path_error_p95"][name]["mean"] < figs["max_path_error_m"][name]["mean"]
    md = (rep / "report.md").read_text()
    assert "## Run figures" in md and "| path_error_p95 | m |" in md


def test_the_representative_seed_is_the_median_run():
    rs = [{"seed": s, "J1_true": v} for s, v in [(1, 900.0), (2, 700.0), (3, 5000.0),
                                                  (4, 800.0), (5, 850.0)]]
    assert report._representative(rs) == 5


def test_a_relation_that_fails_is_reported_as_not_holding():
    def row(j1, j1t, j2t=20.0, j4=50.0):
        iv = lambda v: {"mean": v, "lo": v, "hi": v, "n": 2}  # noqa: E731
        return {"J1": iv(j1), "J1_true": iv(j1t), "J2_true": iv(j2t), "J4": iv(j4),
                "completed": 1.0}

    t = {"scenarios": {"a": row(700, 700), "b": row(700, 800), "e": row(900, 900, j4=40.0)},
         "paper": {"e": {"J4": 26.13}}}
    rel = report.relations(t)
    assert [ok for ok, _ in rel] == [False, False, False]


def test_a_scenario_beyond_the_papers_gets_its_figures_too(tmp_path):
    """Issue 25: the report draws the trajectory, d-hat, events and packets figures for
    every scenario it ran (here e_half, the silent_kf plug-in's), not the paper's only."""
    from common.config import load_config
    from wsn_ugv.app.report import _scenario_figures, _trace_run

    _trace_run(None, "e_half", 1, tmp_path / "traces" / "e_half")
    figs = _scenario_figures(load_config(), ["e_half"], {"e_half": 1}, tmp_path)
    assert set(figs) == {"fig_e_half.png", "disturbance_e_half.png", "events_e_half.png",
                         "packets_e_half.png"}
    for p in figs.values():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", p


def test_the_report_records_and_prints_what_made_it(rep):
    """Issue 25: report.json's provenance holds every scenario it ran, and the page prints
    it (the build, each configuration's digest, each plug-in with its distribution)."""
    j = json.loads((rep / "report.json").read_text())
    assert set(j["provenance"]["scenarios"]) == {"b", "d", "e"}
    md = (rep / "report.md").read_text()
    assert "## Provenance" in md and "made by wsn-ugv" in md
    assert "estimator tvdrkf (wsn-ugv" in md

