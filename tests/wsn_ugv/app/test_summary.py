"""One run summary (issue 24, item 3): every figure is defined once in
wsn_ugv/app/summary.py, and the outputs take it from there. The proof is the figure added
in that one file, ``path_error_p95``: it is in simulate's JSON and lines, the demo's
summary.json (the same number from the same run's data), soak.csv and soak.json, tune's
objectives, and (tests/wsn_ugv/app/test_report.py) the report; Table 1's own figures stay
what they were (tests/wsn_ugv/app/test_table1.py)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from common.config import ConfigError
from wsn_ugv.app import summary, tune
from wsn_ugv.app.cli import main
from wsn_ugv.app.demo_summary import build_summary
from wsn_ugv.app.sim import VirtualRunner
from wsn_ugv.app.soak import grid
from wsn_ugv.app.soak.limits import aggregate_sweep
from wsn_ugv.app.table1 import aggregate

# soak.csv's columns before the summary module; a new figure may only come after them.
SOAK_COLUMNS_BEFORE = (
    "seed", "J1", "J2", "J3", "J4", "J1_true", "J2_true", "completed", "max_path_error_m",
    "safe_stops", "dry_slots", "sc_dropped", "sc_duplicated", "sc_reordered", "ca_dropped",
    "ca_duplicated", "ca_reordered", "late_fraction",
)


@pytest.fixture(scope="module")
def run_e():
    """Scenario e, seed 3, every record kept: the runner and its result."""
    from common.config import load_config, resolve_scenario
    from common.system import build_system

    system = build_system(resolve_scenario(load_config(), "e"))
    runner = VirtualRunner(system, 3, keep_records=True)
    return runner, runner.run()


def _p95_from_slots(res) -> float:
    """The 95th percentile of the true robot's distance from the path, from the node's
    slots directly (not through the summary module)."""
    xy = np.array([s.pose[:2] for s in res.records.slots])
    return float(np.percentile(res.system.path.distance(xy), 95))


def test_the_registry_has_one_name_per_figure_and_table1_is_the_papers():
    names = [f.name for f in summary.FIGURES]
    assert len(names) == len(set(names))
    assert summary.TABLE1_FIGURES == ("J1", "J2", "J3", "J4", "J1_true", "J2_true")
    assert {f.source for f in summary.FIGURES} == {"run", "counts"}
    p95 = summary.by_name("path_error_p95")
    assert (p95.unit, p95.source, p95.kind) == ("m", "run", "float")
    assert p95.outputs == summary.DEFAULT_OUTPUTS and "table1" not in p95.outputs
    assert p95.format(0.0214) == "0.021 m" and p95.format(None) == "n/a"
    with pytest.raises(KeyError, match="not a summary figure"):
        summary.by_name("path_error_p99")


def test_soak_keeps_its_columns_and_adds_a_new_figure_after_them():
    assert grid.ROW_FIELDS[: len(SOAK_COLUMNS_BEFORE)] == SOAK_COLUMNS_BEFORE
    assert "path_error_p95" in grid.ROW_FIELDS[len(SOAK_COLUMNS_BEFORE):]
    assert "path_error_p95" in grid.FLOAT_FIELDS


def test_path_error_p95_is_in_simulates_json_and_lines(run_e, tmp_path, capsys):
    _, res = run_e
    s = res.summary()
    assert s["path_error_p95"] == _p95_from_slots(res)
    assert 0.0 < s["path_error_p95"] < s["max_path_error_m"]
    assert s["units"]["path_error_p95"] == "m"
    out = tmp_path / "e3.json"
    assert main(["simulate", "--scenario", "e", "--seed", "3", "--json", str(out)]) == 0
    js = json.loads(out.read_text())
    assert js["path_error_p95"] == s["path_error_p95"]
    assert f"path_error_p95 = {s['path_error_p95']:.3f} m" in capsys.readouterr().out


def _run_folder(runner, res, folder):
    """sensor_summary.json and base_summary.json as the processes write them, filled from
    a virtual run (the keys build_summary reads)."""
    node, station = res.node, res.station
    slots = res.records.slots
    sensor = {
        "start_ns": 0,
        "truth": {"slot": [s.slot for s in slots], "pose": [list(s.pose) for s in slots],
                  "d": [s.d for s in slots], "final_xy": list(node.truth()[:2])},
        "t_start": node.t_start_ns / 1e9,
        "sends": [t / 1e9 for t in runner.sc_sends],
        "slots": len(slots),
        "rejected": {}, "lateness_ms": {}, "rtt_ms": {},
        "dry_slots": res.dry_slots, "round_trips": res.round_trips,
        "late_round_trips": res.late_round_trips, "safe_stops": 0, "safe_stop_s": 0.0,
    }
    base = {
        "odometry": {str(k): list(v) for k, v in station.odometry.items()},
        "done_k": station.done_k,
        "d_hat": {str(k): v for k, v in station.d_hat.items()},
        "sends_ns": list(runner.ca_sends),
        "rejected": {},
    }
    folder.mkdir()
    (folder / "sensor_summary.json").write_text(json.dumps(sensor))
    (folder / "base_summary.json").write_text(json.dumps(base))


def test_the_demo_summary_has_the_same_figures_from_the_same_data(run_e, tmp_path):
    runner, res = run_e
    folder = tmp_path / "run"
    _run_folder(runner, res, folder)
    s = build_summary(res.system, folder, 3, {}, {}, [], None, 0.0)
    virtual = res.summary()
    for f in summary.figures_for("summary"):
        assert f.name in s, f.name
    # The figures of the true trajectory and of the counters: the very numbers.
    for k in ("path_error_p95", "max_path_error_m", "J1_true", "completed", "dry_slots",
              "late_fraction"):
        assert s[k] == virtual[k], k
    assert s["units"] == virtual["units"]
    # What made it (issue 25): the run's configuration and its plug-ins, as `summarize` and
    # the demo print them.
    from wsn_ugv.app.execution import digest

    prov = s["provenance"]["scenarios"][res.system.scenario.name]
    assert prov["config_sha256"] == digest(res.system.cfg)
    assert prov["plugins"]["estimator"]["kind"] == res.system.cfg["estimator"]["kind"]


def test_path_error_p95_is_in_soak_csv_and_json(tmp_path):
    out = tmp_path / "soak"
    assert main(["soak", "--axis", "loss=0.0,0.2", "--seeds", "2", "--jobs", "1",
                 "--out", str(out), "--quiet"]) == 0
    rows = list(csv.DictReader(open(out / "soak.csv", newline="")))
    assert len(rows) == 4 and all(float(r["path_error_p95"]) > 0 for r in rows)
    assert all(float(r["path_error_p95"]) < float(r["max_path_error_m"]) for r in rows)
    js = json.loads((out / "soak.json").read_text())
    assert js["units"]["path_error_p95"] == "m"
    first = js["points"][0]["indexes"]["path_error_p95"]
    want = np.mean([float(r["path_error_p95"]) for r in rows if r["loss"] == "0.0"])
    assert first["n"] == 2 and first["mean"] == pytest.approx(want, rel=1e-12)


def test_soak_aggregates_every_number_it_shows():
    axes = [grid.Axis("loss", (0.1,))]
    rows = [{"loss": 0.1, "seed": s, **{k: float(s) for k in grid.FLOAT_FIELDS},
             "completed": True} for s in (1, 2)]
    res = aggregate_sweep(axes, rows, "e", 2)
    assert res["points"][0]["indexes"]["path_error_p95"]["mean"] == 1.5


def test_tune_takes_any_number_of_the_summary_as_an_objective():
    objs = tune.parse_objectives("J4,path_error_p95")
    assert [o.key for o in objs] == ["J4", "path_error_p95"]
    assert tune.parse_bounds("path_error_p95<=0.05") == [("path_error_p95", "<=", 0.05)]
    with pytest.raises(ConfigError, match="path_error_p95"):  # the message lists it
        tune.parse_objectives("J4,path_error_p99")
    with pytest.raises(ConfigError, match="not a number"):
        tune.parse_objectives("J4,completed")
    runs = [{"path_error_p95": 0.02, "completed": True}, {"path_error_p95": 0.04,
                                                          "completed": True}]
    assert tune.figures(runs, ["path_error_p95"])["path_error_p95"] == pytest.approx(0.03)


def test_table1_shows_its_own_figures_only():
    rs = [{**{k: 1.0 for k in summary.TABLE1_FIGURES}, "completed": True,
           "disturbance_rms_error_ratio": None, "path_error_p95": 0.02}] * 2
    t = aggregate({"e": rs}, 2)
    assert set(t["scenarios"]["e"]) == {*summary.TABLE1_FIGURES, "completed",
                                        "disturbance_rms_error_ratio"}


def test_the_live_view_gets_every_figure_of_the_summary(run_e, tmp_path):
    """The Rerun view: the demo logs the summary's figures (names, values, units from
    wsn_ugv/app/summary.py) as one table in its own recording, demo.rrd beside the
    processes' (here a virtual run's summary, written and read back with rerun)."""
    from wsn_io import viz
    from wsn_ugv.app.demo_summary import summary_rows
    from wsn_ugv.app.demo_supervisor import rerun_plan, summary_sink

    _, res = run_e
    s = res.summary()
    rows = summary_rows(s)
    assert [n for n, _ in rows] == [f.name for f in summary.figures_for("summary")]
    assert ("path_error_p95", f"{s['path_error_p95']:.3f} m") in rows
    _, host, files, _, own = rerun_plan(["save"], "127.0.0.1", tmp_path, "rid")
    assert host is None and files[-1] == tmp_path / "demo.rrd"
    sink = summary_sink(host, own, "rid")
    sink.log_summary(rows, "run summary: scenario e")
    sink.close()
    assert sink.stats["errors"] == 0, sink.stats
    doc = viz.read_rrd(tmp_path / "demo.rrd")[viz.SUMMARY_PATH]
    text = doc["static"]["TextDocument:text"]
    assert doc["static_rows"] >= 1 and text.startswith("# run summary: scenario e")
    for name, value in rows:
        assert f"| {name} | {value} |" in text
    # With the view off there is nowhere to log; with a URL the demo connects there.
    assert rerun_plan(["off"], "127.0.0.1", tmp_path, "rid")[4] is None
    url = "rerun+http://127.0.0.1:9/proxy"
    assert rerun_plan(["connect", url], "127.0.0.1", tmp_path, "rid")[4].mode == "connect"
