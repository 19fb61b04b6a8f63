"""`wsn-ugv soak` (issue 9, item 1): axes, the grid in virtual time, its reports, the limit."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from common.config import load_config, resolve_scenario, with_overrides
from common.system import build_system
from netem.delay import ShiftedExponentialDelay
from wsn_ugv.app.cli import main
from wsn_ugv.app.sim import VirtualRunner, make_links
from wsn_ugv.app.soak.grid import NO_CAP_S, Axis, axis_overrides, parse_axis, point_overrides
from wsn_ugv.app.soak.limits import limits
from wsn_ugv.app.soak.wall import wall_points


def _resolved(over, scenario="e"):
    cfg = load_config()
    return resolve_scenario(with_overrides(cfg, scenario, over), scenario)


@pytest.mark.parametrize("mean", [0.04, 0.3, 0.6])
def test_delay_mean_is_the_mean_one_way_delay_in_both_directions(mean):
    """delay_mean=V: phi = V - eta (eta as configured), no cap, so E[tau] of (2) is V."""
    cfg = load_config()
    sc = _resolved(axis_overrides(cfg, "e", "delay_mean", mean))
    net = sc.cfg["network"]
    links = make_links(build_system(sc), 1)
    for d, link in zip(("sc", "ca"), links, strict=True):
        assert net[d]["eta"] == cfg["network"][d]["eta"]  # eta untouched
        assert net[d]["phi"] + net[d]["eta"] == pytest.approx(mean)
        assert link.delay.mean() == pytest.approx(mean, rel=1e-9)  # the cap truncates nothing
        assert link.delay.cap == NO_CAP_S
        uncapped = ShiftedExponentialDelay(net[d]["eta"], net[d]["phi"])
        assert link.delay.quantile(0.999) == pytest.approx(uncapped.quantile(0.999))


def test_loss_sets_both_directions():
    sc = _resolved(axis_overrides(load_config(), "e", "loss", 0.45))
    assert sc.cfg["network"]["sc"]["loss"] == sc.cfg["network"]["ca"]["loss"] == 0.45


def test_a_dotted_axis_beats_the_scenarios_own_override():
    """Scenario b sets timing.N = 1; an axis on timing.N applies after it."""
    sc = _resolved({"timing.N": 4}, "b")
    assert sc.cfg["timing"]["N"] == 4


@pytest.mark.parametrize(
    "axes, words",
    [
        (["network.sc.lose=0.1,0.2"], ["network.sc.lose"]),
        (["network.sc.loss=0.1,1.5"], ["network.sc.loss", "1.5"]),
        (["timing.N=2,two"], ["timing.N", "two"]),
        (["delay_mean=0.01"], ["delay_mean", "0.01", "eta"]),
        (["loss=0.2,x"], ["loss", "x"]),
        (["loss=0.1", "delay_mean=0.1", "timing.N=2"], ["two"]),
        (["loss=0.1", "network.ca.loss=0.2"], ["network.ca.loss"]),
        (["nonsense"], ["KEY=V1"]),
    ],
)
def test_a_bad_axis_is_a_clear_error_naming_it(axes, words, tmp_path, capsys):
    argv = ["soak", "--out", str(tmp_path / "o"), "--seeds", "1", "--quiet"]
    for a in axes:
        argv += ["--axis", a]
    assert main(argv) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert not (tmp_path / "o").exists()  # nothing ran


def test_parse_axis_reads_toml_values():
    assert parse_axis("network.ca.loss=0,0.3").values == (0, 0.3)
    assert parse_axis("packet.dry_policy=hold,zero").values == ("hold", "zero")
    assert parse_axis("delay_mean=1").values == (1.0,)


def _point(value, completed, j1):
    return {"values": {"x": value}, "completed": completed,
            "indexes": {"J1_true": {"mean": j1}}}


def test_the_limit_is_the_last_passing_value_before_the_first_failure():
    ax = Axis("x", (1, 2, 3, 4, 5))
    pts = [_point(1, 1.0, 100), _point(2, 0.95, 199), _point(3, 1.0, 201),
           _point(4, 1.0, 150), _point(5, 0.5, 100)]
    out = limits([ax], pts)
    # 3 fails on J1 (> 2 x 100); 4 passes again but is past a failure.
    assert out["limit"]["x"] == 2
    assert out["limit_detail"]["passing"] == [True, True, False, True, False]
    pts[1]["completed"] = 0.9  # completion below 95 %
    assert limits([ax], pts)["limit"]["x"] == 1
    pts[0]["completed"] = 0.9
    assert limits([ax], pts)["limit"]["x"] is None
    pts = [_point(v, 1.0, 100) for v in ax.values]
    assert limits([ax], pts)["limit"]["x"] == 5


def test_the_limits_of_a_grid_are_along_each_axis():
    a, b = Axis("a", (0, 1, 2)), Axis("b", (10, 20))
    j1 = {(0, 10): 100, (1, 10): 150, (2, 10): 300, (0, 20): 150, (1, 20): 250, (2, 20): 150}
    pts = [{"values": {"a": x, "b": y}, "completed": 1.0, "indexes": {"J1_true": {"mean": v}}}
           for (x, y), v in j1.items()]
    out = limits([a, b], pts)
    assert out["limit"] == {"a": 1, "b": 20}
    rows = out["limit_detail"]["a at each b"]
    assert rows == [{"b": 10, "limit": 1}, {"b": 20, "limit": 0}]


def test_wall_points_spread_across_the_range():
    assert wall_points(8, 3) == [0, 4, 7]
    assert wall_points(8, 1) == [0]
    assert wall_points(3, 5) == [0, 1, 2]
    assert wall_points(8, 0) == []


def test_soak_writes_its_four_outputs_and_each_run_is_the_virtual_run(tmp_path, capsys):
    out = tmp_path / "soak"
    js = tmp_path / "copy.json"
    rc = main(["soak", "--axis", "loss=0.1,0.6", "--axis", "delay_mean=0.04,0.3", "--seeds", "2",
               "--jobs", "2", "--out", str(out), "--json", str(js), "--quiet"])
    assert rc == 0
    for f in ("soak.csv", "soak.json", "soak.png", "soak.md"):
        assert (out / f).stat().st_size > 0, f
    assert (out / "soak.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(open(out / "soak.csv")))
    assert len(rows) == 2 * 2 * 2
    assert list(rows[0]) == [
        "loss", "delay_mean", "seed", "J1", "J2", "J3", "J4", "J1_true", "J2_true", "completed",
        "max_path_error_m", "safe_stops", "dry_slots", "sc_dropped", "sc_duplicated",
        "sc_reordered", "ca_dropped", "ca_duplicated", "ca_reordered", "late_fraction",
        # A figure added to wsn_ugv/app/summary.py comes after the columns before it.
        *list(rows[0])[20:],
    ]
    assert "path_error_p95" in list(rows[0])[20:]
    s = json.loads((out / "soak.json").read_text())
    assert json.loads(js.read_text()) == s
    assert [a["key"] for a in s["axes"]] == ["loss", "delay_mean"]
    assert len(s["points"]) == 4 and set(s["limit"]) == {"loss", "delay_mean"}
    for p in s["points"]:
        assert set(p["indexes"]) >= {"J1", "J2", "J3", "J4", "J1_true", "J2_true"}
        assert {"mean", "lo", "hi", "n"} <= set(p["indexes"]["J1_true"])
        assert 0.0 <= p["completed"] <= 1.0
    # A row is the virtual run of its point: the same numbers as running it directly.
    cfg = load_config()
    over = point_overrides(cfg, "e", [Axis("loss", (0.6,)), Axis("delay_mean", (0.3,))],
                           (0.6, 0.3))
    direct = VirtualRunner(build_system(_resolved(over)), 2).run().summary()
    row = next(r for r in rows if r["loss"] == "0.6" and r["delay_mean"] == "0.3"
               and r["seed"] == "2")
    for k in ("J1", "J2", "J4", "J1_true", "max_path_error_m"):
        assert float(row[k]) == pytest.approx(direct[k], rel=1e-12), k
    assert row["ca_dropped"] == str(direct["packets"]["ca"]["dropped"])
    # At 0.3 s one way the round trip is longer than NT = 0.2 s most of the time.
    assert float(row["late_fraction"]) > 0.5
    md = (out / "soak.md").read_text()
    assert "| loss | delay_mean | completed |" in md and "## Limit" in md


def test_the_limit_is_the_last_point_that_still_completes(tmp_path):
    """Loss in both directions, cut short: at 95 % no run completes, so the limit found is
    the first point (and the failing point shows in the completion, not the limit)."""
    out = tmp_path / "soak"
    assert main(["soak", "--axis", "loss=0.1,0.95", "--seeds", "3", "--jobs", "2",
                 "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "soak.json").read_text())
    first, last = s["points"]
    assert first["completed"] == 1.0
    assert last["completed"] < 0.95
    assert s["limit"]["loss"] == 0.1


def test_past_nt_the_loop_degrades_gracefully(tmp_path):
    """The default axis, cut short: at a mean one-way delay of 0.6 s (3 NT, most round
    trips longer than NT) every run still completes within 2x of the default network's
    J1_true (docs/design.md, "Degradation past NT"), so the limit is the last point."""
    out = tmp_path / "soak"
    assert main(["soak", "--axis", "delay_mean=0.04,0.6", "--seeds", "3", "--jobs", "2",
                 "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "soak.json").read_text())
    first, last = s["points"]
    assert first["completed"] == last["completed"] == 1.0
    assert last["indexes"]["late_fraction"]["mean"] > 0.9
    assert last["indexes"]["J1_true"]["mean"] < 2 * first["indexes"]["J1_true"]["mean"]
    assert s["limit"]["delay_mean"] == 0.6


def test_late_fraction_and_path_error_come_from_the_run():
    """late_fraction: round trips longer than NT, none on the default network (tau_max <
    NT by its caps); max_path_error_m: the true robot's largest distance from the path."""
    import numpy as np

    cfg = load_config()
    r = VirtualRunner(build_system(resolve_scenario(cfg, "e")), 1).run()
    s = r.summary()
    assert s["late_fraction"] == 0.0 and r.node.stats.round_trips > 20
    xy = np.array([x.pose for x in r.records.slots])[:, :2]
    assert s["max_path_error_m"] == pytest.approx(float(r.system.path.distance(xy).max()))
    assert s["max_path_error_m"] * 1000 >= s["J2_true"] - 1e-9  # J2 samples the same error
    slow = VirtualRunner(build_system(_resolved({"network.sc.eta": 0.12, "network.ca.eta": 0.12,
                                                 "network.sc.cap": 0.2,
                                                 "network.ca.cap": 0.2})), 1).run()
    assert slow.summary()["late_fraction"] == 1.0  # every round trip > 0.24 s > NT


def test_wall_runs_the_demo_with_the_points_configuration(tmp_path, monkeypatch):
    """--wall: each chosen point's configuration goes to the demo as a file the processes
    read, with the seed and ports; the wall-clock J1, J2, J4 are checked against the
    virtual range there (the demo itself is replaced: this is the wiring, not the clock)."""
    import wsn_ugv.app.demo_run as demo_run
    from wsn_ugv.app.demo_options import DemoOptions
    from wsn_ugv.app.soak.limits import aggregate_sweep as aggregate
    from wsn_ugv.app.soak.wall import run_wall

    calls = []

    def fake_run(args):
        assert isinstance(args, DemoOptions)  # called directly, no argv round-trip
        cfg = load_config(args.config)
        sc = resolve_scenario(cfg, args.scenario)
        calls.append((args.seed, args.port_base, args.rerun, sc.cfg["network"]["sc"]["phi"]))
        s = {"J1": 620.0, "J2": 26.0, "J4": 99.0, "completed": True, "J1_true": 900.0,
             # What the demo's summary.json says of the host (wsn_io.hostprobe).
             "netem_added_error_us": {"p99": 120.0}, "lateness_ms": {"p99": 0.09},
             "host": {"netem": {"timer_wake_us": {"p99": 80.0}, "steal_percent": 0.5,
                                "stalls": {"count": 1}},
                      "sensor": {"timer_wake_us": {"p99": 60.0}, "stalls": {"count": 2}}},
             "netem_added_error_over_host_p99": 1.5, "lateness_over_host_p99": 1.5,
             "host_limited": args.seed == 2, "host_noise_share": 0.08 if args.seed == 2
             else 0.01}
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(s))
        return 0

    monkeypatch.setattr(demo_run, "run_demo", fake_run)
    axes = [Axis("delay_mean", (0.04, 0.2, 0.3))]
    rows = [
        {"delay_mean": v, "seed": s, "J1": 600.0 + 10 * s, "J2": 25.0 + s, "J3": 22.0,
         "J4": 27.0 + s, "J1_true": 900.0, "J2_true": 30.0, "completed": True,
         "max_path_error_m": 0.03, "late_fraction": 0.0, "dry_slots": 0, "safe_stops": 0}
        for v in axes[0].values for s in (1, 2, 3)
    ]
    result = aggregate(axes, rows, "e", 3)
    wall = run_wall(None, "e", axes, result, 2, 3, tmp_path / "o", 48390)
    assert [p["values"]["delay_mean"] for p in wall["points"]] == [0.04, 0.3]
    # Two seeds per point, the point's phi = V - eta in the file the processes read.
    assert [c[0] for c in calls] == [1, 2, 1, 2]
    assert {c[1] for c in calls} == {48390} and all(c[2] == ["off"] for c in calls)
    assert [round(c[3], 9) for c in calls] == [0.025, 0.025, 0.285, 0.285]
    run = wall["points"][0]["runs"][0]
    assert run["inside"] == {"J1": True, "J2": True, "J4": False}  # J4 99 % vs [28, 30]
    assert run["outside_by_percent"]["J4"] == pytest.approx(100 * (99 - 30) / 30)
    assert wall["all_inside"] is False
    # The host beside the emulator's error in every row, host-limited runs marked.
    assert run["netem_added_error_p99_us"] == 120.0 and run["lateness_p99_us"] == 90.0
    assert run["host_netem_timer_p99_us"] == 80.0 and run["host_sensor_timer_p99_us"] == 60.0
    assert run["host_stalls"] == 3 and run["host_steal_percent"] == 0.5
    assert run["netem_added_error_over_host_p99"] == 1.5
    assert [r["host_limited"] for w in wall["points"] for r in w["runs"]] == [False, True] * 2
    assert wall["host_limited_runs"] == 2
    # Seed 1 is outside (J4) and not host-limited: that stays the emulator's.
    assert wall["all_inside_or_host_limited"] is False
    from wsn_ugv.app.soak.reports import plot, render_md

    result["wall"] = wall
    md = render_md(result)
    assert "| host_limited |" in md and "yes (8.0% of the mean delay)" in md
    assert "Host-limited runs (host timer p99 above its share of the mean delay): 2" in md
    plot(result, rows, tmp_path / "soak.png")
    assert (tmp_path / "soak.png").stat().st_size > 0


def test_soak_png_draws_j4_beside_j1_true(tmp_path):
    """J4, the figure a trigger changes, is on soak.png: one axis, its mean per point (on
    the percent scale with the completion); two axes, in every cell with J1_true."""
    from wsn_ugv.app.soak.reports import plot

    one = tmp_path / "one"
    assert main(["soak", "--scenario", "e", "--axis", "trigger.delta_s=0.01,0.2",
                 "--seeds", "1", "--jobs", "1", "--out", str(one), "--quiet"]) == 0
    result = json.loads((one / "soak.json").read_text())
    with (one / "soak.csv").open() as f:
        rows = list(csv.DictReader(f))
    drawn = plot(result, [{**r, "J1_true": float(r["J1_true"]),
                           "completed": r["completed"] == "True",
                           "trigger.delta_s": float(r["trigger.delta_s"])} for r in rows],
                 tmp_path / "a.png")
    want = [p["indexes"]["J4"]["mean"] for p in result["points"]]
    assert drawn["J4 mean (%)"] == pytest.approx(want, rel=0, abs=0)
    assert want[0] != want[1]  # the trigger's threshold moved it: a real line
    two = tmp_path / "two"
    assert main(["soak", "--scenario", "e", "--axis", "trigger.delta_s=0.01,0.2",
                 "--axis", "trigger.delta_c=0.5,1.0", "--seeds", "1", "--jobs", "1",
                 "--out", str(two), "--quiet"]) == 0
    result = json.loads((two / "soak.json").read_text())
    cells = plot(result, [], tmp_path / "b.png")
    for p in result["points"]:
        key = (p["values"]["trigger.delta_s"], p["values"]["trigger.delta_c"])
        assert f"J4 {p['indexes']['J4']['mean']:.1f} %" in cells[key]
