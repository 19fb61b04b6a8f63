"""Every result says what made it (issue 25, item 1): the build, the resolved
configuration's digest and, per plug-in point, its kind, params and the distribution and
version that provided it; `summarize` and the report print it."""

from __future__ import annotations

import json

import pytest

from common.config import load_config, resolve_scenario
from wsn_ugv.app.cli import main
from wsn_ugv.app.execution import digest, fingerprint
from wsn_ugv.app.provenance import describe, provenance


@pytest.fixture
def mine(tmp_path):
    """A user's file choosing the example distribution's send-on-delta trigger."""
    p = tmp_path / "mine.toml"
    p.write_text('[sensor_trigger]\nkind = "send_on_delta"\n[sensor_trigger.params]\n'
                 "delta = 0.3\n")
    return p


def _check(prov: dict, scenario: str, config) -> None:  # noqa: ANN001
    cfg = resolve_scenario(load_config(config), scenario).cfg
    fp = fingerprint()
    assert prov["wsn_ugv"] == fp["wsn_ugv"]
    assert prov["wsn_ugv_source_sha256"] == fp["wsn_ugv_source_sha256"]
    sc = prov["scenarios"][scenario]
    assert sc["config_sha256"] == digest(cfg)
    st = sc["plugins"]["sensor_trigger"]
    assert st["kind"] == "send_on_delta" and st["params"]["delta"] == 0.3
    assert (st["distribution"], st["version"]) == ("wsn-ugv-plugins-example", "0.1.0")
    assert st["object"] == "wsn_ugv_plugins_example.send_on_delta:SendOnDelta"
    assert sc["plugins"]["estimator"]["distribution"] == "wsn-ugv"


def test_simulate_and_table1_record_what_made_them(tmp_path, mine):
    out = tmp_path / "run.json"
    assert main(["simulate", "--scenario", "e", "--seed", "2", "--config", str(mine),
                 "--json", str(out)]) == 0
    _check(json.loads(out.read_text())["provenance"], "e", mine)
    t1 = tmp_path / "table1.json"
    assert main(["table1", "--runs", "1", "--scenarios", "d,e", "--config", str(mine),
                 "--jobs", "1", "--json", str(t1), "--quiet"]) == 0
    prov = json.loads(t1.read_text())["provenance"]
    assert set(prov["scenarios"]) == {"d", "e"}
    _check(prov, "e", mine)


def test_a_soak_and_its_sweep_file_record_what_made_them(tmp_path, mine):
    out = tmp_path / "s"
    assert main(["soak", "--scenario", "e", "--axis", "trigger.delta_c=0.5", "--seeds", "1",
                 "--jobs", "1", "--config", str(mine), "--out", str(out), "--quiet"]) == 0
    for f in ("soak.sweep.json", "soak.json"):
        _check(json.loads((out / f).read_text())["provenance"], "e", mine)


def test_summarize_prints_it_and_a_changed_plugin_changes_it(tmp_path, mine, capsys):
    """The lines `summarize` and the report print name each plug-in with its distribution;
    another kind or another parameter value is another configuration digest."""
    cfg = resolve_scenario(load_config(mine), "e").cfg
    lines = describe(provenance({"e": cfg}))
    assert lines[0].startswith("made by wsn-ugv ")
    assert "sensor_trigger send_on_delta (wsn-ugv-plugins-example 0.1.0; delta=0.3" in lines[1]
    other = resolve_scenario(load_config(), "e").cfg
    assert provenance({"e": other})["scenarios"]["e"]["config_sha256"] != \
        provenance({"e": cfg})["scenarios"]["e"]["config_sha256"]
