"""The plug-in registry and the config's plug-in sections (common/plugins.py): the
paper's parts are the defaults, a plug-in's params are validated like the rest of the
config, and a broken plug-in is an error that names it."""

from __future__ import annotations

import pytest

from base_station.trigger import ControlSignalTrigger
from base_station.tvdrkf import TVDRKF
from common import plugins
from common.config import ConfigError, dump_toml, load_config, resolve_scenario
from common.system import build_system
from sensor_node.trigger import PeriodicOutputTrigger


def _cfg(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return load_config(p)


def _system(cfg, name="e"):
    return build_system(resolve_scenario(cfg, name))


def test_the_defaults_select_the_papers_parts():
    cfg = load_config()
    assert {s: cfg[s]["kind"] for s in plugins.GROUPS} == {
        "sensor_trigger": "petc", "controller_trigger": "petc", "estimator": "tvdrkf",
        "controller": "dual_rate_pi", "link": "shifted_exp_bernoulli",
    }
    system = _system(cfg)
    assert type(plugins.build("sensor_trigger", system)) is PeriodicOutputTrigger
    assert type(plugins.build("controller_trigger", system)) is ControlSignalTrigger
    assert type(plugins.build("estimator", system)) is TVDRKF


def test_the_papers_parts_are_registered_by_this_distribution():
    rows = {(r["group"], r["name"]): r for r in plugins.installed()}
    for group, name, obj in [
        ("wsn_ugv.sensor_triggers", "petc", "sensor_node.trigger:PeriodicOutputTrigger"),
        ("wsn_ugv.controller_triggers", "petc", "base_station.trigger:ControlSignalTrigger"),
        ("wsn_ugv.estimators", "tvdrkf", "base_station.tvdrkf:TVDRKF"),
        ("wsn_ugv.controllers", "dual_rate_pi", "base_station.controller_plugin:DualRatePI"),
        ("wsn_ugv.links", "shifted_exp_bernoulli", "netem.link_model:PaperLinkModel"),
    ]:
        r = rows[(group, name)]
        assert (r["object"], r["distribution"]) == (obj, "wsn-ugv") and r["version"]


@pytest.mark.parametrize(
    "text, message",
    [
        ('[sensor_trigger]\nkind = "send_on_delta"\n[sensor_trigger.params]\ndelt = 0.1\n',
         "unknown key 'sensor_trigger.params.delt' (known here: delta, max_silent)"),
        ('[sensor_trigger]\nkind = "send_on_delta"\n[sensor_trigger.params]\ndelta = "big"\n',
         "sensor_trigger.params.delta: expected a number"),
        ('[sensor_trigger]\nkind = "send_on_delta"\n[sensor_trigger.params]\nmax_silent = 1.5\n',
         "sensor_trigger.params.max_silent: expected an integer"),
        ('[sensor_trigger.params]\ndelta = 0.1\n',
         "sensor_trigger.params: sensor_trigger.kind = 'petc' takes no parameters"),
        ('[estimator]\nkind = "tvdrk"\n',
         "estimator.kind = 'tvdrk': no such plug-in in entry-point group 'wsn_ugv.estimators' "
         "(installed: silent_kf, steady_kf, tvdrkf"),
        ('[estimator]\nkind = 3\n', "estimator.kind: expected a string"),
        # A kind is an entry-point name, never an import path.
        ('[estimator]\nkind = "os:system"\n', "estimator.kind = 'os:system': no such plug-in"),
        ('[estimator]\nkind = "tvdrkf"\nparams = 3\n', "estimator.params: expected a table"),
        ('[estimator]\nkid = "tvdrkf"\n', "unknown key 'estimator.kid'"),
    ],
)
def test_a_plugin_section_is_validated_like_the_rest(tmp_path, text, message):
    with pytest.raises(ConfigError) as e:
        _cfg(tmp_path, text)
    assert message in str(e.value)
    assert str(tmp_path / "c.toml") in str(e.value)


def test_params_default_from_the_plugin_and_survive_the_processes_config_file(tmp_path):
    """The wall-clock processes get the config as a dump_toml file: they must build the
    same plug-in with the same parameters as the virtual runner."""
    cfg = _cfg(tmp_path, '[sensor_trigger]\nkind = "send_on_delta"\n'
                         '[sensor_trigger.params]\nmax_silent = 4\n')
    assert cfg["sensor_trigger"] == {"kind": "send_on_delta",
                                     "params": {"delta": 0.05, "max_silent": 4}}
    again = _cfg(tmp_path, dump_toml(cfg))
    assert again["sensor_trigger"] == cfg["sensor_trigger"]
    assert again["estimator"] == {"kind": "tvdrkf", "params": {}}
    trig = plugins.build("sensor_trigger", _system(again))
    assert (type(trig).__name__, trig.delta, trig.max_silent) == ("SendOnDelta", 0.05, 4)


def test_a_scenario_may_pick_another_kind_with_its_defaults(tmp_path):
    cfg = _cfg(tmp_path, '[estimator]\nkind = "steady_kf"\n[estimator.params]\nperiods = 2\n'
                         '[scenarios.e_sod]\ndescription = "e, send-on-delta"\n'
                         'control = "dual_rate"\nfilter = true\nevent_triggered = true\n'
                         'noise = true\ndisturbance = true\nnetwork = true\n'
                         '"sensor_trigger.kind" = "send_on_delta"\n')
    sc = resolve_scenario(cfg, "e_sod")
    assert sc.cfg["sensor_trigger"] == {"kind": "send_on_delta",
                                        "params": {"delta": 0.05, "max_silent": 0}}
    assert resolve_scenario(cfg, "e").cfg["sensor_trigger"]["kind"] == "petc"
    # The sections the scenario leaves alone keep the file's parameters.
    assert sc.cfg["estimator"]["params"]["periods"] == 2


def test_a_plugin_that_cannot_load_is_named_not_a_traceback(fakeplug, tmp_path):
    with pytest.raises(plugins.PluginError) as e:
        plugins.load("sensor_trigger", "missing")
    assert str(e.value).startswith(
        "sensor_trigger.kind = 'missing' (fakeplug_missing_module:Trigger): failed to load: "
        "ModuleNotFoundError"
    )
    with pytest.raises(ConfigError, match="sensor_trigger.kind = 'missing'"):
        _cfg(tmp_path, '[sensor_trigger]\nkind = "missing"\n')
    with pytest.raises(plugins.PluginError) as e:
        plugins.load("sensor_trigger", "crashes")
    assert str(e.value) == ("sensor_trigger.kind = 'crashes' (fakeplug_crash:Trigger): "
                            "failed to load: RuntimeError: no GPU here")
    with pytest.raises(plugins.PluginError, match="'noattr' .*failed to load: AttributeError"):
        plugins.load("sensor_trigger", "noattr")
    with pytest.raises(plugins.PluginError, match="'noparams' .*has no PARAMS dict"):
        plugins.load("sensor_trigger", "noparams")


@pytest.mark.parametrize(
    "kind, message",
    [
        ("nodecide", "sensor_trigger.kind = 'nodecide' (fakeplug_mod:NoDecide): NoDecide does "
                     "not satisfy common.plugins.SensorTrigger (missing: decide)"),
        ("raises", "sensor_trigger.kind = 'raises' (fakeplug_mod:Raises): from_config failed: "
                   "RuntimeError: boom"),
    ],
)
def test_a_plugin_that_breaks_its_contract_is_named(fakeplug, tmp_path, kind, message):
    cfg = _cfg(tmp_path, f'[sensor_trigger]\nkind = "{kind}"\n')
    with pytest.raises(plugins.PluginError) as e:
        plugins.build("sensor_trigger", _system(cfg))
    assert str(e.value) == message


def test_the_controller_trigger_contract_needs_u_bar_for_the_checkpoint():
    class NoUBar:
        def decide(self, u_first, actuator_age):
            return True

    assert not isinstance(NoUBar(), plugins.ControllerTrigger)
    assert isinstance(ControlSignalTrigger(0.5, 0.0), plugins.ControllerTrigger)


def test_a_soak_axis_may_be_a_plugin_parameter(tmp_path):
    """`soak --axis sensor_trigger.params.delta=...` goes through with_overrides."""
    from common.config import with_overrides

    cfg = _cfg(tmp_path, '[sensor_trigger]\nkind = "send_on_delta"\n')
    out = with_overrides(cfg, "e", {"sensor_trigger.params.delta": 0.02})
    sc = resolve_scenario(out, "e")
    assert sc.cfg["sensor_trigger"]["params"]["delta"] == 0.02
    assert plugins.build("sensor_trigger", build_system(sc)).delta == 0.02
    with pytest.raises(ConfigError, match="sensor_trigger.params.delta"):
        with_overrides(cfg, "e", {"sensor_trigger.params.delta": "x"})


def test_loading_the_config_imports_no_heavy_module_of_a_plugin():
    """Every process loads the config, which loads each selected plug-in's class for its
    schema: the paper's must not pull in scipy.stats (1.9 s) or python-control."""
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys\n"
        "from common.config import load_config\n"
        "load_config()\n"
        "print([m for m in ('scipy.stats', 'control', 'netem.delay', 'base_station.dual_rate')"
        " if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[2], check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
