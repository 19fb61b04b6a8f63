"""``--config`` is repeatable (issue 25): several files merge in order, a later file's key
replacing an earlier one's, and every command and process takes the flag the same way."""

from __future__ import annotations

import json

import pytest

from common.config import ConfigError, load_config, overlay, read_config_text
from wsn_ugv.app.cli import build_parser, main


def _write(tmp_path, name: str, text: str):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_later_file_overrides_an_earlier_one_key_by_key(tmp_path):
    a = _write(tmp_path, "a.toml", "[trigger]\ndelta_s = 0.2\n[run]\nend_tolerance = 0.3\n")
    b = _write(tmp_path, "b.toml", "[trigger]\ndelta_s = 0.05\n")
    cfg = load_config([a, b])
    assert cfg["trigger"]["delta_s"] == 0.05  # b's
    assert cfg["run"]["end_tolerance"] == 0.3  # a's, untouched by b
    assert load_config([b, a])["trigger"]["delta_s"] == 0.2  # the order decides
    # One file is its own text, byte for byte (the digest a run records stays the same).
    assert read_config_text([a]) == a.read_text() == read_config_text(a)


def test_scenarios_merge_key_by_key_too(tmp_path):
    a = _write(tmp_path, "a.toml", '[scenarios.e]\n"trigger.delta_s" = 0.3\n')
    b = _write(tmp_path, "b.toml", "[scenarios.e]\nnoise = false\n")
    sc = load_config([a, b])["scenarios"]["e"]
    assert sc["trigger.delta_s"] == 0.3 and sc["noise"] is False
    assert sc["control"] == "dual_rate"  # the defaults' keys are kept


def test_a_plug_in_whose_kind_changes_takes_the_later_table_whole():
    base = {"sensor_trigger": {"kind": "send_on_delta", "params": {"delta": 0.1}}}
    overlay(base, {"sensor_trigger": {"kind": "petc"}})
    assert base == {"sensor_trigger": {"kind": "petc"}}
    # The same kind: its params merge key by key.
    base = {"sensor_trigger": {"kind": "send_on_delta", "params": {"delta": 0.1,
                                                                   "max_silent": 4}}}
    overlay(base, {"sensor_trigger": {"kind": "send_on_delta", "params": {"delta": 0.2}}})
    assert base["sensor_trigger"]["params"] == {"delta": 0.2, "max_silent": 4}


def test_an_error_names_the_file_that_has_it(tmp_path):
    a = _write(tmp_path, "a.toml", "[trigger]\ndelta_s = 0.2\n")
    with pytest.raises(ConfigError, match="missing.toml"):
        load_config([a, tmp_path / "missing.toml"])
    bad = _write(tmp_path, "bad.toml", "[trigger\n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_config([a, bad])


def test_every_command_takes_the_flag_more_than_once(tmp_path, capsys):
    a = _write(tmp_path, "a.toml", "[trigger]\ndelta_s = 0.2\n")
    b = _write(tmp_path, "b.toml", "[trigger]\ndelta_s = 0.05\n")
    parser = build_parser()
    required = {"simulate": ["--scenario", "e"], "soak": ["--axis", "trigger.delta_s=0.1"],
                "sensor": ["--listen", "127.0.0.1:9", "--peer", "127.0.0.1:9"],
                "base": ["--listen", "127.0.0.1:9", "--peer", "127.0.0.1:9"]}
    for cmd in ("simulate", "table1", "soak", "tune", "report", "demo", "sensor", "base",
                "config"):
        args = parser.parse_args([cmd, *required.get(cmd, []), "--config", str(a),
                                  "--config", str(b)])
        assert args.config == [str(a), str(b)], cmd
    # The merged configuration is what a command runs with: `config` prints it.
    assert main(["config", "--config", str(a), "--config", str(b)]) == 0
    assert "delta_s = 0.05" in capsys.readouterr().out
    out = tmp_path / "run.json"
    assert main(["simulate", "--scenario", "e", "--seed", "1", "--config", str(a),
                 "--config", str(b), "--json", str(out)]) == 0
    merged = tmp_path / "merged.toml"
    merged.write_text(read_config_text([a, b]))
    want = tmp_path / "want.json"
    assert main(["simulate", "--scenario", "e", "--seed", "1", "--config", str(merged),
                 "--json", str(want)]) == 0
    got, expect = json.loads(out.read_text()), json.loads(want.read_text())
    assert got["J4"] == expect["J4"] and got["J1"] == expect["J1"]
