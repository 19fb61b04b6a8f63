"""A third-party package plugs in with no change to the project: runs and the CLI with the
example package (examples/wsn-ugv-plugins-example, installed by make setup) and a fake
distribution made on disk."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.config import load_config, resolve_scenario
from common.system import build_system
from wsn_ugv.app.sim import VirtualRunner, simulate

ROOT = Path(__file__).resolve().parents[2]
WSN_UGV = str(Path(sys.executable).with_name("wsn-ugv"))
SEED = 3


def _config(tmp_path, text):
    p = tmp_path / "plug.toml"
    p.write_text(text)
    return load_config(p)


@functools.cache
def _default(name):
    return simulate(resolve_scenario(load_config(), name), SEED).summary()


def test_a_send_on_delta_trigger_drives_scenario_e(tmp_path):
    cfg = _config(tmp_path, '[sensor_trigger]\nkind = "send_on_delta"\n'
                            '[sensor_trigger.params]\ndelta = 0.05\nmax_silent = 3\n')
    runner = VirtualRunner(build_system(resolve_scenario(cfg, "e")), SEED)
    assert type(runner.node.trigger).__name__ == "SendOnDelta"
    s = runner.run().summary()
    assert s["completed"]
    assert s["J4"] != _default("e")["J4"]
    assert s["packets"]["sc"]["sent"] != _default("e")["packets"]["sc"]["sent"]


def test_a_time_triggered_scenario_sends_every_sample_whatever_the_trigger(tmp_path):
    """Scenario d is time-triggered: a plug-in's trigger does not make it skip samples,
    and the run is the paper's d to the last digit."""
    cfg = _config(tmp_path, '[sensor_trigger]\nkind = "send_on_delta"\n'
                            '[sensor_trigger.params]\ndelta = 100.0\n')
    s = simulate(resolve_scenario(cfg, "d"), SEED).summary()
    assert json.dumps(s, sort_keys=True) == json.dumps(_default("d"), sort_keys=True)


def test_a_steady_state_kalman_filter_replaces_the_tvdrkf(tmp_path):
    cfg = _config(tmp_path, '[estimator]\nkind = "steady_kf"\n')
    runner = VirtualRunner(build_system(resolve_scenario(cfg, "e")), SEED)
    assert type(runner.station.kf).__name__ == "SteadyStateKF"
    s = runner.run().summary()
    assert s["completed"]
    assert s["disturbance_rms_error_ratio"] != _default("e")["disturbance_rms_error_ratio"]
    assert s["disturbance_rms_error_ratio"] < 0.5  # it does estimate the disturbance


def test_a_controller_trigger_from_another_distribution(fakeplug, tmp_path):
    """A trigger that sends every packet: more control packets than the paper's (15)."""
    cfg = _config(tmp_path, '[controller_trigger]\nkind = "always"\n')
    s = simulate(resolve_scenario(cfg, "e"), SEED).summary()
    assert s["completed"]
    assert s["packets"]["ca"]["sent"] > _default("e")["packets"]["ca"]["sent"]


def test_a_time_triggered_scenario_sends_every_packet_whatever_the_trigger(fakeplug, tmp_path):
    cfg = _config(tmp_path, '[controller_trigger]\nkind = "never"\n')
    s = simulate(resolve_scenario(cfg, "d"), SEED).summary()
    assert json.dumps(s, sort_keys=True) == json.dumps(_default("d"), sort_keys=True)
    # In scenario e the same trigger is obeyed: no packet, no path.
    e = simulate(resolve_scenario(cfg, "e"), SEED).summary()
    assert e["packets"]["ca"]["sent"] < 5 and not e["completed"]


def test_a_controller_from_another_distribution_drives_the_robot(fakeplug, tmp_path):
    """A proportional law instead of the dual-rate PI (scenario c: no disturbance): the
    path is followed, but more slowly (no integral action: a steady-state speed error),
    and the station's checkpoint carries its state."""
    from base_station.station import BaseStation

    cfg = _config(tmp_path, '[controller]\nkind = "proportional"\n'
                            '[controller.params]\nKp = 8.0\n')
    runner = VirtualRunner(build_system(resolve_scenario(cfg, "c")), SEED)
    assert type(runner.station.controller).__name__ == "Proportional"
    assert runner.station.controller.Kp == 8.0
    s = runner.run().summary()
    assert s["completed"], s
    # The speed loop settles at b Kp / (1 - a + b Kp) ~ half the reference: ~2x as long.
    assert s["J3"] > 1.5 * _default("c")["J3"]
    station = runner.station
    again = BaseStation.restore(station.system, station.snapshot(), epoch=station.epoch + 1,
                                key=runner.key)
    assert again.committed.ctrl.g1.shape == (1, 2)
    assert type(again.controller).__name__ == "Proportional"
    # A checkpoint is refused by a station built with another plug-in (or parameters):
    # the state of one controller means nothing to another.
    paper = build_system(resolve_scenario(load_config(), "c"))
    with pytest.raises(ValueError, match="configuration"):
        BaseStation.restore(paper, station.snapshot(), epoch=station.epoch + 1, key=runner.key)


def _cli(*args, env=None):
    return subprocess.run([WSN_UGV, *args], cwd=ROOT, capture_output=True, text=True,
                          env=env, timeout=120)


@pytest.mark.live
def test_wsn_ugv_plugins_lists_what_is_installed():
    out = _cli("plugins", "--json")
    assert out.returncode == 0, out.stderr
    rows = {(r["group"], r["name"]): r for r in json.loads(out.stdout)}
    sod = rows[("wsn_ugv.sensor_triggers", "send_on_delta")]
    assert sod["object"] == "wsn_ugv_plugins_example.send_on_delta:SendOnDelta"
    assert (sod["distribution"], sod["version"]) == ("wsn-ugv-plugins-example", "0.1.0")
    assert sod["params"] == ["delta", "max_silent"] and sod["ok"]
    assert rows[("wsn_ugv.estimators", "tvdrkf")]["distribution"] == "wsn-ugv"
    text = _cli("plugins")
    assert "wsn_ugv.estimators" in text.stdout and "steady_kf" in text.stdout


@pytest.mark.live
def test_a_broken_plugin_is_a_clear_error_in_the_cli(fakeplug, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(fakeplug))
    listing = _cli("plugins", env=env)
    assert listing.returncode == 1
    assert "BROKEN: sensor_trigger.kind = 'missing' (fakeplug_missing_module:Trigger): " \
           "failed to load" in listing.stdout
    assert "fakeplug 0.1" in listing.stdout and "Traceback" not in listing.stderr
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[sensor_trigger]\nkind = "nodecide"\n')
    run = _cli("simulate", "--scenario", "e", "--config", str(cfg), env=env)
    assert run.returncode == 2
    assert "does not satisfy common.plugins.SensorTrigger (missing: decide)" in run.stderr
    assert "Traceback" not in run.stderr


@pytest.mark.live
@pytest.mark.parametrize("kind", ["nope"])
def test_simulate_with_an_unknown_kind_says_what_is_installed(tmp_path, kind):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f'[sensor_trigger]\nkind = "{kind}"\n')
    run = _cli("simulate", "--scenario", "e", "--config", str(cfg))
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert "installed: petc, send_on_delta" in run.stderr


@pytest.mark.live
def test_a_process_whose_plugin_fails_to_build_exits_2_naming_it(fakeplug, tmp_path):
    """`python -m sensor_node` (as the demo and compose start it) builds its node after
    its socket: a plug-in that raises there is a usage error, not a traceback."""
    from tests.ports import free_ports

    cfg = tmp_path / "bad.toml"
    cfg.write_text('[sensor_trigger]\nkind = "raises"\n')
    a, b = free_ports(2)
    env = dict(os.environ, PYTHONPATH=f"{fakeplug}{os.pathsep}{ROOT}")
    out = subprocess.run(
        [sys.executable, "-m", "sensor_node", "--listen", f"127.0.0.1:{a}", "--peer",
         f"127.0.0.1:{b}", "--scenario", "e", "--config", str(cfg), "--insecure"],
        cwd=ROOT, capture_output=True, text=True, env=env, timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert ("sensor: error: sensor_trigger.kind = 'raises' (fakeplug_mod:Raises): "
            "from_config failed: RuntimeError: boom") in out.stderr
    assert "Traceback" not in out.stderr


def test_a_soak_whose_plugin_cannot_be_built_leaves_nothing_behind(fakeplug, tmp_path, capsys):
    """The plug-in fails in its from_config, which only a run calls: soak says so in one
    line of its own, exits 2 and leaves no soak.csv or soak.sweep.json behind, so the
    corrected command runs instead of being refused as a sweep to --resume."""
    from wsn_ugv.app.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[sensor_trigger]\nkind = "raises"\n')
    out = tmp_path / "sweep"
    argv = ["soak", "--scenario", "e", "--axis", "trigger.delta_c=0.5", "--seeds", "1",
            "--jobs", "1", "--out", str(out), "--quiet"]
    assert main([*argv, "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "soak: configuration error: sensor_trigger.kind = 'raises'" in err
    assert err.splitlines()[-1].startswith("soak: configuration error")
    assert not out.exists()
    assert main(argv) == 0  # the corrected command: no "exists: --resume"
    assert (out / "soak.csv").exists()


@pytest.mark.parametrize("kind", ["raises", "nodecide"])
def test_the_demo_checks_every_plugin_before_it_starts_a_process(fakeplug, tmp_path, capsys,
                                                                  kind):
    """A plug-in that cannot be built, or lacks a contract method: the demo refuses in its own
    process with simulate's message and exit 2, before it starts any process or writes a
    run folder (it used to say only "base did not start (see base.log)" 10 s later)."""
    from wsn_ugv.app.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(f'[sensor_trigger]\nkind = "{kind}"\n')
    assert main(["simulate", "--scenario", "e", "--config", str(bad)]) == 2
    want = capsys.readouterr().err.strip()
    out = tmp_path / "run"
    assert main(["demo", "--scenario", "e", "--config", str(bad), "--out", str(out),
                 "--rerun", "off"]) == 2
    assert capsys.readouterr().err.strip() == want
    assert f"sensor_trigger.kind = '{kind}'" in want
    assert not out.exists()
