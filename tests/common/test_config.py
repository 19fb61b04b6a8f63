"""Configuration: defaults, user files merged over them, scenario presets (section 5.2)."""

from __future__ import annotations

import tomllib

import pytest

from common.config import (
    ConfigError,
    dump_toml,
    load_config,
    load_defaults,
    resolve_scenario,
)

SCENARIO_FLAGS = """control = "dual_rate"
filter = true
event_triggered = true
noise = true
disturbance = true
network = true
description = "mine"
"""


def write(tmp_path, text, name="user.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_load_with_the_papers_values():
    cfg = load_config()
    assert cfg["timing"] == {"T": 0.1, "N": 2}
    assert cfg["plant"]["K"] == 0.1276 and cfg["plant"]["tau"] == 0.1235
    assert cfg["controller"]["Kp"] == 6.0 and cfg["controller"]["Ti"] == 0.12
    assert cfg["network"]["sc"]["loss"] == 0.1 and cfg["network"]["ca"]["loss"] == 0.3
    assert (cfg["trigger"]["delta_s"], cfg["trigger"]["delta_c"]) == (0.01, 0.5)
    assert cfg["disturbance"]["Ad"] == [[0.9993, 0.09994], [-0.0142, 0.9985]]
    assert {"a", "b", "c", "c_net", "d", "e"} <= set(cfg["scenarios"])
    assert cfg == load_config(None)


def test_unknown_key_names_the_key(tmp_path):
    p = write(tmp_path, "[timing]\nT = 0.1\nNN = 3\n")
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert "timing.NN" in str(ei.value)
    assert str(p) in str(ei.value)


def test_unknown_section_names_it(tmp_path):
    with pytest.raises(ConfigError, match="plantt"):
        load_config(write(tmp_path, "[plantt]\nK = 1.0\n"))


@pytest.mark.parametrize(
    "text, key",
    [
        ('[timing]\nN = "2"\n', "timing.N"),
        ("[timing]\nN = 2.5\n", "timing.N"),
        ("[timing]\nN = true\n", "timing.N"),
        ('[plant]\nK = "0.1"\n', "plant.K"),
        ("[packet]\nh = 20.0\n", "packet.h"),
        ("[pure_pursuit]\nodometry_step = 2\n", "pure_pursuit.odometry_step"),
        ("[disturbance]\nBd = [1.0]\n", "disturbance.Bd"),
        ("[timing]\nT = nan\n", "timing.T"),
        ("timing = 3\n", "timing"),
    ],
)
def test_wrong_type_is_rejected(tmp_path, text, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(write(tmp_path, text))


def test_an_integer_for_a_float_is_accepted(tmp_path):
    cfg = load_config(write(tmp_path, "[plant]\nu_max = 6\n"))
    assert cfg["plant"]["u_max"] == 6.0 and isinstance(cfg["plant"]["u_max"], float)


def test_partial_file_merges_over_defaults(tmp_path):
    d = load_defaults()
    cfg = load_config(write(tmp_path, "[plant]\nu_max = 6.5\n[network.ca]\nloss = 0.5\n"))
    assert cfg["plant"]["u_max"] == 6.5
    assert cfg["plant"]["K"] == d["plant"]["K"] and cfg["plant"]["tau"] == d["plant"]["tau"]
    assert cfg["network"]["ca"]["loss"] == 0.5
    assert cfg["network"]["ca"]["eta"] == d["network"]["ca"]["eta"]
    assert cfg["network"]["sc"] == d["network"]["sc"]
    assert cfg["timing"] == d["timing"] and cfg["scenarios"] == d["scenarios"]


@pytest.mark.parametrize("loss", ["1.0", "1.5", "-0.1"])
def test_loss_outside_0_1_is_rejected(tmp_path, loss):
    with pytest.raises(ConfigError, match=r"network\.sc\.loss"):
        load_config(write(tmp_path, f"[network.sc]\nloss = {loss}\n"))


def test_loss_just_below_one_is_accepted(tmp_path):
    assert load_config(write(tmp_path, "[network.sc]\nloss = 0.99\n"))["network"]["sc"]["loss"] \
        == 0.99


@pytest.mark.parametrize("text", ["[timing]\nN = 0\n", "[timing]\nT = -0.1\n",
                                  "[plant]\ntau = 0.0\n", "[packet]\ndry_policy = \"coast\"\n",
                                  "[trigger]\nmax_silent = 0\n", "[noise]\nstd = -1.0\n"])
def test_out_of_range_values_are_rejected(tmp_path, text):
    with pytest.raises(ConfigError):
        load_config(write(tmp_path, text))


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="TOML"):
        load_config(write(tmp_path, "[timing\nT = 1\n"))


def test_scenario_dotted_override():
    cfg = load_config()
    b = resolve_scenario(cfg, "b")
    assert b.cfg["timing"]["N"] == 1
    assert b.control == "single_rate" and not b.filter and not b.network
    assert cfg["timing"]["N"] == 2  # the base configuration is not modified
    for name in ("a", "c", "d", "e"):
        assert resolve_scenario(cfg, name).cfg["timing"]["N"] == 2
    e = resolve_scenario(cfg, "e")
    assert e.event_triggered and e.filter and e.noise and e.disturbance and e.network


def test_a_new_user_scenario(tmp_path):
    text = f'[scenarios.f]\n{SCENARIO_FLAGS}"timing.N" = 3\n"network.ca.loss" = 0.5\n'
    cfg = load_config(write(tmp_path, text))
    f = resolve_scenario(cfg, "f")
    assert f.cfg["timing"]["N"] == 3 and f.cfg["network"]["ca"]["loss"] == 0.5
    assert f.description == "mine" and f.event_triggered
    assert resolve_scenario(cfg, "e").cfg["timing"]["N"] == 2


def test_overriding_part_of_an_existing_scenario(tmp_path):
    cfg = load_config(write(tmp_path, '[scenarios.e]\n"trigger.delta_s" = 0.02\n'))
    e = resolve_scenario(cfg, "e")
    assert e.cfg["trigger"]["delta_s"] == 0.02
    assert e.event_triggered  # the rest of the preset is kept


@pytest.mark.parametrize(
    "body, what",
    [
        ('control = "dual_rate"\n', "lacks"),  # flags missing
        (SCENARIO_FLAGS + '"timing.NN" = 3\n', "timing.NN"),
        (SCENARIO_FLAGS + '"timing.N" = "3"\n', "timing.N"),
        (SCENARIO_FLAGS + "speed = 3\n", "speed"),
        (SCENARIO_FLAGS.replace('"dual_rate"', '"triple_rate"'), "control"),
        (SCENARIO_FLAGS + '"timing.N" = 0\n', "timing.N"),
    ],
)
def test_bad_user_scenarios_are_rejected(tmp_path, body, what):
    with pytest.raises(ConfigError, match=what.replace(".", r"\.")):
        cfg = load_config(write(tmp_path, f"[scenarios.g]\n{body}"))
        resolve_scenario(cfg, "g")


def test_unknown_scenario_name_gives_a_clear_error():
    with pytest.raises(ConfigError) as ei:
        resolve_scenario(load_config(), "zz")
    msg = str(ei.value)
    assert "'zz'" in msg and "known" in msg and "c_net" in msg


def test_dump_toml_round_trips(tmp_path):
    cfg = load_config()
    text = dump_toml(cfg)
    assert tomllib.loads(text) == cfg
    # And it is a valid user file that reproduces the same configuration.
    assert load_config(write(tmp_path, text, "dumped.toml")) == cfg


def test_dump_toml_round_trips_a_user_scenario_and_odd_strings(tmp_path):
    text = f'[scenarios.f]\n{SCENARIO_FLAGS}"timing.N" = 3\n'
    text = text.replace('"mine"', '"say \\"hi\\" \\\\ bye"')
    cfg = load_config(write(tmp_path, text))
    assert cfg["scenarios"]["f"]["description"] == 'say "hi" \\ bye'
    assert tomllib.loads(dump_toml(cfg)) == cfg


def test_dump_toml_round_trips_a_scenario_name_with_a_dot(tmp_path):
    cfg = load_config(write(tmp_path, f'[scenarios."d.2"]\n{SCENARIO_FLAGS}'))
    assert resolve_scenario(cfg, "d.2").event_triggered
    assert tomllib.loads(dump_toml(cfg)) == cfg
