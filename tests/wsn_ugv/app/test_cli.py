"""The `wsn-ugv` command line: simulate, table1, design and the error paths."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from wsn_ugv.app.cli import main

REPO = Path(__file__).resolve().parents[3]
SUMMARY_KEYS = {"J1", "J2", "J3", "J4", "J1_true", "J2_true", "completed", "packets",
                "disturbance_rms_error_ratio", "energy", "safe_stops", "safe_stop_s", "refused"}
# Also in the summary (wsn_ugv/app/sim.py RunResult.summary): run identification and details.
EXTRA_KEYS = {"scenario", "seed", "reached_end", "t_done", "t_start", "l", "NoT", "NoT_TTC",
              "units", "max_path_error_m", "dry_slots", "late_fraction", "path_error_p95",
              "provenance"}


def _check_summary(s, scenario):
    assert set(s) == SUMMARY_KEYS | EXTRA_KEYS
    for k in ("J1", "J2", "J3", "J4", "J1_true", "J2_true"):
        assert isinstance(s[k], float) and s[k] >= 0.0, k
    assert isinstance(s["completed"], bool)
    # The actuator's safety watchdog never acts in a normal run.
    assert s["safe_stops"] == 0 and s["safe_stop_s"] == 0.0
    # Nor is anything refused (every reason, the station's own included, is listed).
    assert set(s["refused"]) == {"sensor", "base"}
    assert {"implausible", "old_epoch", "stale", "superseded"} <= set(s["refused"]["base"])
    assert not any(s["refused"]["base"].values()) and not any(s["refused"]["sensor"].values())
    assert set(s["packets"]) == {"sc", "ca"}
    for d in ("sc", "ca"):
        p = s["packets"][d]
        assert {"sent", "dropped", "delivered"} <= set(p)
        assert all(isinstance(p[k], int) for k in ("sent", "dropped", "delivered"))
        assert p["dropped"] + p["delivered"] <= p["sent"]
    assert s["scenario"] == scenario


def test_simulate_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "sub" / "e3.json"
    assert main(["simulate", "--scenario", "e", "--seed", "3", "--json", str(out)]) == 0
    s = json.loads(out.read_text())
    _check_summary(s, "e")
    assert s["seed"] == 3 and s["completed"] is True
    assert isinstance(s["disturbance_rms_error_ratio"], float)
    assert 0.0 < s["disturbance_rms_error_ratio"] < 1.0
    assert s["J4"] < 50.0  # event-triggered: fewer sends than time-triggered dual rate
    text = capsys.readouterr().out
    assert "J1 =" in text and "J4 =" in text


def test_simulate_b_has_no_disturbance_ratio(tmp_path):
    out = tmp_path / "b.json"
    assert main(["simulate", "--scenario", "b", "--seed", "1", "--json", str(out)]) == 0
    s = json.loads(out.read_text())
    _check_summary(s, "b")
    assert s["disturbance_rms_error_ratio"] is None
    assert s["J4"] == 100.0
    assert s["packets"]["sc"]["dropped"] == 0


@pytest.mark.live
def test_simulate_as_a_subprocess(tmp_path):
    out = tmp_path / "e.json"
    cp = subprocess.run(
        [sys.executable, "-m", "wsn_ugv.app.cli", "simulate", "--scenario", "e", "--seed", "3",
         "--json", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )
    assert cp.returncode == 0, cp.stderr
    s = json.loads(out.read_text())
    _check_summary(s, "e")
    # The same run in-process gives the same numbers (determinism across processes).
    out2 = tmp_path / "e2.json"
    main(["simulate", "--scenario", "e", "--seed", "3", "--json", str(out2)])
    assert json.loads(out2.read_text()) == s


def test_table1(tmp_path, capsys):
    js, md = tmp_path / "t.json", tmp_path / "t.md"
    rc = main(["table1", "--runs", "2", "--scenarios", "b,e", "--json", str(js),
               "--markdown", str(md), "--quiet"])
    assert rc == 0
    t = json.loads(js.read_text())
    assert set(t["scenarios"]) == {"b", "e"}
    for name in ("b", "e"):
        row = t["scenarios"][name]
        for k in ("J1", "J2", "J3", "J4"):
            iv = row[k]
            assert {"mean", "lo", "hi"} <= set(iv)
            assert iv["lo"] <= iv["mean"] <= iv["hi"]
        assert row["completed"] == 1.0
    # b is deterministic: a zero-width interval at exactly 100 %.
    b4 = t["scenarios"]["b"]["J4"]
    assert b4["mean"] == b4["lo"] == b4["hi"] == 100.0
    assert t["scenarios"]["e"]["J4"]["mean"] < 50.0
    assert t["paper"]["e"]["J4"] == 26.13 and t["paper"]["b"]["J1"] == 1043.4
    text = md.read_text()
    lines = text.splitlines()
    assert lines[0].startswith("| index | b | e |")
    assert lines[1].startswith("|---|")
    assert any(line.startswith("| J4 |") and "(paper 100)" in line for line in lines)
    assert any(line.startswith("| completed | 100% | 100% |") for line in lines)
    assert "J4" in capsys.readouterr().out


def test_design_json(capsys):
    assert main(["design", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    for k in ("G1", "G2", "Gr_NT", "Gr_T"):
        assert set(r[k]) == {"num", "den"}
        assert r[k]["den"][0] == 1.0
    # (46)-(47) are exact integers in the paper.
    assert r["Gr_NT"]["num"] == pytest.approx([6.0, 4.0]) and r["Gr_NT"]["den"] == [1.0, -1.0]
    assert r["Gr_T"]["num"] == pytest.approx([6.0, -1.0])
    assert r["g2_design"] == "eq39" and r["G2"] == r["G2_eq39"]
    gains = r["gains"]
    assert set(gains) == {str(2 * m) for m in range(1, 21)}
    for K in gains.values():
        assert len(K) == 4 and all(len(row) == 2 for row in K)


def test_unknown_config_key_exits_2_naming_it(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[trigger]\ndelta_z = 0.1\n")
    rc = main(["simulate", "--scenario", "e", "--config", str(cfg)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "trigger.delta_z" in err and "configuration error" in err


@pytest.mark.parametrize("text, key", [
    ('[controller]\ng2_design = "eq40"\n', "controller.g2_design"),
    ('[pure_pursuit]\nodometry_step = "X"\n', "pure_pursuit.odometry_step"),
    ('[path]\nkind = "circle"\n', "path.kind"),
    ("[pure_pursuit]\nlad = 0.0\n", "pure_pursuit.lad"),
])
def test_bad_config_values_exit_2_naming_the_key(tmp_path, capsys, text, key):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    rc = main(["simulate", "--scenario", "d", "--config", str(cfg)])
    assert rc == 2
    assert key in capsys.readouterr().err


def test_unknown_scenario_exits_nonzero(capsys):
    rc = main(["simulate", "--scenario", "zz"])
    assert rc != 0
    err = capsys.readouterr().err
    assert "unknown scenario 'zz'" in err and "known:" in err


def test_table1_unknown_scenario_fails_early(capsys):
    assert main(["table1", "--runs", "1", "--scenarios", "b,zz", "--quiet"]) != 0
    assert "zz" in capsys.readouterr().err


def test_config_prints_the_merged_toml(tmp_path, capsys):
    import tomllib

    cfg = tmp_path / "c.toml"
    cfg.write_text("[plant]\nu_max = 9.0\n")
    assert main(["config", "--config", str(cfg)]) == 0
    merged = tomllib.loads(capsys.readouterr().out)
    assert merged["plant"]["u_max"] == 9.0 and merged["plant"]["K"] == 0.1276


def test_missing_subcommand_is_a_usage_error():
    with pytest.raises(SystemExit) as ei:
        main([])
    assert ei.value.code == 2


# -- commands mounted from other modules -------------------------------------------------
def _break_the_sensor_module(monkeypatch):
    """sensor_node.shell fails to import, as with a missing dependency: its import of
    sensor_node.node raises ImportError."""
    monkeypatch.delitem(sys.modules, "sensor_node.shell", raising=False)
    monkeypatch.setitem(sys.modules, "sensor_node.node", None)


@pytest.mark.parametrize("argv", [["sensor"], ["sensor", "--help"], ["sensor", "--scenario", "e"]])
def test_a_command_whose_module_fails_to_import_is_an_error_with_its_traceback(
    monkeypatch, capsys, argv
):
    """A broken module (a missing dependency, a bad import after a refactor) must not make
    its command vanish: using it fails with the traceback, naming the module."""
    _break_the_sensor_module(monkeypatch)
    with pytest.raises(SystemExit) as ei:
        main(argv)
    assert ei.value.code == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err
    assert "ModuleNotFoundError" in err and "sensor_node.node" in err  # the cause
    assert "wsn-ugv sensor: error:" in err and "sensor_node.shell" in err  # the command


def test_a_broken_command_leaves_the_help_and_the_others_working(monkeypatch, capsys):
    _break_the_sensor_module(monkeypatch)
    with pytest.raises(SystemExit) as ei:
        main(["--help"])
    assert ei.value.code == 0
    out = capsys.readouterr().out
    for name in ("simulate", "table1", "summarize", "netem", "netem-ctl", "sensor", "base",
                 "demo"):
        assert f"    {name} " in out, name  # listed, the broken one included
    assert "cannot load" in out  # and the help says where to look
    assert main(["config"]) == 0


@pytest.mark.parametrize("name", ["summarize", "netem", "netem-ctl", "sensor", "base", "demo"])
def test_every_mounted_command_loads_and_has_its_flags(name, capsys):
    with pytest.raises(SystemExit) as ei:
        main([name, "--help"])
    assert ei.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: wsn-ugv {name}") and "--" in out


_IMPORTS_AFTER = """
import sys
from wsn_ugv.app.cli import main
try:
    main({argv!r})
except SystemExit:
    pass
print(sorted({{m.split('.')[0] for m in sys.modules}} & {{'numpy', 'scipy', 'control',
      'matplotlib', 'sensor_node', 'base_station', 'netem'}}))
"""


@pytest.mark.parametrize("argv", [["--help"], ["simulate", "--help"], ["table1", "--help"],
                                  ["config", "--help"]])
def test_the_help_loads_no_numerics(argv):
    """Start-up: `wsn-ugv --help` (<= 0.3 s, benchmarks/bench_startup.py) imports neither
    NumPy, SciPy nor python-control, nor any core or process module."""
    cp = subprocess.run([sys.executable, "-c", _IMPORTS_AFTER.format(argv=argv)], cwd=REPO,
                        capture_output=True, text=True, timeout=60)
    assert cp.returncode == 0, cp.stderr
    assert cp.stdout.strip().splitlines()[-1] == "[]", cp.stdout


@pytest.mark.live
def test_bad_flags_give_a_clear_error():
    p = subprocess.run([sys.executable, "-m", "wsn_ugv.app.cli", "demo", "--port-base", "80"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "port-base" in p.stderr
    p = subprocess.run([sys.executable, "-m", "sensor_node", "--listen", "nowhere:1"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "invalid address" in p.stderr


@pytest.mark.live
@pytest.mark.parametrize("argv", [["config"], ["plugins", "--json"]])
def test_a_reader_that_stops_reading_ends_the_command_quietly(argv):
    """`wsn-ugv ... | head`: the pipe's reader has gone before the command writes; it ends
    with SIGPIPE's status (141, as `yes | head` does) and no traceback."""
    p = subprocess.Popen([sys.executable, "-m", "wsn_ugv", *argv], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(60) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err


@pytest.mark.live
def test_a_broken_pipe_that_is_not_stdout_is_still_an_error(tmp_path):
    """Only a closed standard output is quiet: the same error from elsewhere is reported."""
    code = ("import sys\nfrom wsn_ugv.app import cli\n"
            "def boom(argv=None):\n    raise BrokenPipeError('a socket')\n"
            "cli.main = boom\ncli.entry()\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 1 and "BrokenPipeError: a socket" in p.stderr
