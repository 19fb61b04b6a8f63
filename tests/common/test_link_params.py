"""LinkParams: one definition of a link's parameters that the flags of netem and netem-ctl,
the config's [network.sc]/[network.ca], the engine's ``set`` and the demo's argv share."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import pytest

from common.config import ConfigError, load_config, load_defaults, resolve_scenario
from common.link_params import (
    OFF,
    SET_FIELDS,
    LinkParamError,
    LinkParams,
    param,
)
from common.system import build_system
from netem.engine import NetemEngine
from netem.link import Link
from netem.shell import cli as netem_cli
from netem.shell import ctl
from netem.shell.flags import link_from_args
from wsn_ugv.app.demo_options import DemoOptions
from wsn_ugv.app.demo_supervisor import process_argvs, transport_plan
from wsn_ugv.app.sim import make_links

NAMES = LinkParams.names()

#: A value of each field that is not its default: (flag text, the field's value).
GOOD = {
    "eta": ("0.01", 0.01),
    "phi": ("0.02", 0.02),
    "cap": ("0.5", 0.5),
    "loss": ("0.25", 0.25),
    "gemodel": ("0.1,0.4,0.9,0.02", (0.1, 0.4, 0.9, 0.02)),
    "duplicate": ("0.3", 0.3),
    "delay_trace": (None, None),  # a file: written by the tests that need one
    "delay_trace_mode": ("sample", "sample"),
    "rate_kbit": ("250", 250.0),
    "queue_packets": ("12", 12),
}

#: A bad value of each field in the three spellings: flags, TOML, the JSON of ``set``.
BAD = {
    "eta": (["--eta", "-0.1"], {"eta": -0.1}, {"eta": -0.1}),
    "phi": (["--phi", "4000"], {"phi": 4000.0}, {"phi": 4000}),
    "cap": (["--eta", "0.2", "--cap", "0.1"], {"eta": 0.2, "cap": 0.1},
            {"eta": 0.2, "cap": 0.1}),
    "loss": (["--loss", "1.5"], {"loss": 1.5}, {"loss": 1.5}),
    "gemodel": (["--gemodel", "1.5"], {"ge_p": 1.5}, {"gemodel": [1.5]}),
    "duplicate": (["--duplicate", "1.5"], {"duplicate": 1.5}, {"duplicate": 1.5}),
    "delay_trace_mode": (["--delay-trace-mode", "shuffle"], {"delay_trace_mode": "shuffle"},
                         {"delay_trace_mode": "shuffle"}),
    "rate_kbit": (["--rate-kbit", "-5"], {"rate_kbit": -5.0}, {"rate_kbit": -5}),
    "queue_packets": (["--queue-packets", "-3"], {"queue_packets": -3},
                      {"queue_packets": -3}),
}
#: A delay trace's errors are the file's (missing, malformed), found where each door reads
#: it: they are not the definition's (see test_a_missing_trace_is_refused_at_every_door).
NOT_COMPARED = {"delay_trace"}


def _netem_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="netem")
    netem_cli.add_arguments(p)
    return p


def _ctl_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="netem-ctl")
    ctl.add_arguments(p)
    return p


def _flags(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings}


def _trace(tmp_path) -> str:
    path = tmp_path / "trace.csv"
    path.write_text("delay_ms\n30\n50\n")
    return str(path)


def test_the_tables_of_this_test_cover_every_field():
    """A field added to LinkParams must come with its samples here, or the checks below
    would skip it."""
    assert set(GOOD) == set(NAMES)
    assert set(BAD) | NOT_COMPARED == set(NAMES)
    assert SET_FIELDS == NAMES


# -- every field at every door --------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_every_field_has_its_flags_in_netem_and_netem_ctl(name):
    flag = LinkParams.flag(name)
    assert {flag, LinkParams.flag(name, "sc"), LinkParams.flag(name, "ca")} <= _flags(
        _netem_parser())
    assert flag in _flags(_ctl_parser())


@pytest.mark.parametrize("name", NAMES)
def test_every_field_has_its_keys_in_both_directions_of_the_config(name):
    net = load_defaults()["network"]
    for d in ("sc", "ca"):
        assert set(LinkParams.toml_keys(name)) <= set(net[d]), (d, name)
    # ... and the defaults say what the definition's defaults say, where the paper has no
    # value of its own (the impairments are off by default).
    if not LinkParams.params()[name].paper:
        toml = LinkParams().to_toml()
        assert {k: net["sc"][k] for k in LinkParams.toml_keys(name)} == {
            k: toml[k] for k in LinkParams.toml_keys(name)}


@pytest.mark.parametrize("name", NAMES)
def test_every_field_is_a_set_field_of_the_engine_and_a_key_of_a_link_s_config(name, tmp_path):
    text, value = GOOD[name]
    req = {"cmd": "set", "direction": "sc", name: value}
    if name == "delay_trace":
        req[name] = _trace(tmp_path)
    if name == "delay_trace_mode":
        req["delay_trace"] = _trace(tmp_path)
    if name == "cap":
        req["eta"] = 0.01
    engine = NetemEngine([Link("sc", None, None, 1), Link("ca", None, None, 1, 1)])
    rep = engine.handle_command(req, 0)
    assert rep["ok"], rep
    got = rep["config"]["sc"][name]
    assert (list(value) if isinstance(value, tuple) else req[name]) == got
    assert rep["config"]["ca"] == engine.links["ca"].config()  # the other link untouched
    assert LinkParams.from_json(rep["config"]["sc"]) == LinkParams(
        **{k: v for k, v in req.items() if k in NAMES})


@pytest.mark.parametrize("name", NAMES)
def test_every_field_reaches_netem_ctl_s_request(name, tmp_path, monkeypatch):
    """The flag of netem-ctl becomes the field of the ``set`` request under its name."""
    text, value = GOOD[name]
    if name == "delay_trace":
        text = value = _trace(tmp_path)
    sent = []

    def fake_request(control, req, timeout_s=2.0, token=None):
        sent.append(req)
        return {"ok": True}

    monkeypatch.setattr(ctl, "request", fake_request)
    assert ctl.main(["--control", ":9100", LinkParams.flag(name), text]) == 0
    assert sent[0] == {"cmd": "set", "direction": "both",
                       name: list(value) if isinstance(value, tuple) else value}


def _config_with(tmp_path, body: str) -> dict:
    path = tmp_path / "c.toml"
    path.write_text(body)
    return load_config(path)


IMPAIRED = """
[network.sc]
ge_p = 0.1
ge_r = 0.4
ge_1h = 0.9
ge_1k = 0.02
duplicate = 0.25
delay_trace = "{trace}"
delay_trace_mode = "sample"

[network.ca]
eta = 0.01
phi = 0.03
cap = 0.5
loss = 0.2
duplicate = 0.5
"""


def test_the_demo_gives_the_proxy_every_field_of_the_config(tmp_path):
    """The demo's re-emitted flags, parsed by the proxy, build the links the simulator
    builds from the same configuration: every field, both directions."""
    cfg = _config_with(tmp_path, IMPAIRED.format(trace=_trace(tmp_path)))
    system = build_system(resolve_scenario(cfg, "d"))
    addr, flags = transport_plan("udp", 47000)
    argvs = process_argvs(DemoOptions(), cfg, system, 5, tmp_path, addr, flags,
                          {"netem": [], "base": [], "sensor": []})
    args = _netem_parser().parse_args(argvs["netem"][3:])
    for sim_link in make_links(system, seed=5):
        d = sim_link.direction
        configured = LinkParams.from_toml(system.cfg["network"][d])
        assert configured != LinkParams()
        assert LinkParams.from_json(sim_link.config()) == configured  # the simulator's link
        assert LinkParams.from_args(args, d) == configured
        assert link_from_args(args, d, d).config() == sim_link.config()  # the proxy's


def test_a_default_run_s_argv_carries_the_paper_s_flags_only():
    """So a run without impairments starts the proxy as it did before they existed."""
    net = load_defaults()["network"]
    argv = LinkParams.from_toml(net["sc"]).to_argv("sc")
    assert argv == ["--sc-eta", "0.015", "--sc-phi", "0.025", "--sc-cap", "0.095",
                    "--sc-loss", "0.1"]


# The trace and its mode (a file, emitted together): the demo's test above.
@pytest.mark.parametrize("name", [n for n in NAMES if not n.startswith("delay_trace")])
def test_to_argv_and_from_args_are_inverse_for_every_field(name):
    params = LinkParams(**{name: GOOD[name][1]})
    args = _netem_parser().parse_args(params.to_argv("ca"))
    assert LinkParams.from_args(args, "ca") == params


@pytest.mark.parametrize("name, value, ok", [
    ("eta", 0.0, True), ("eta", 3600.0, True), ("eta", 3600.5, False), ("eta", -1e-9, False),
    ("phi", 0.0, True), ("phi", math.inf, False), ("phi", math.nan, False),
    ("cap", None, True), ("cap", 1e-6, True), ("cap", 0.0, False), ("cap", 3601.0, False),
    ("loss", 0.0, True), ("loss", 0.999, True), ("loss", 1.0, False), ("loss", -0.1, False),
    ("duplicate", 1.0, True), ("duplicate", 1.01, False),
    ("gemodel", None, True), ("gemodel", [0.0], True), ("gemodel", [1.0], False),
    ("gemodel", [], False), ("gemodel", [0.1] * 5, False), ("gemodel", [0.5, 0.0], False),
    ("gemodel", [0.5, 0.0, 0.5], True), ("gemodel", [0.0, 1.0, 1.0, 1.0], False),
    ("gemodel", [0.1, 0.5, 0.5, 1.0], True), ("gemodel", [True], False),
    ("delay_trace", None, True), ("delay_trace", "", False), ("delay_trace", 5, False),
    ("delay_trace_mode", "replay", True), ("delay_trace_mode", None, False),
    ("rate_kbit", None, True), ("rate_kbit", 1e-3, True), ("rate_kbit", 1e8, True),
    ("rate_kbit", 0.0, False), ("rate_kbit", 1.1e8, False), ("rate_kbit", math.inf, False),
    ("rate_kbit", True, False), ("queue_packets", None, True), ("queue_packets", 1, True),
    ("queue_packets", 10.0, True), ("queue_packets", 1_000_000, True),
    ("queue_packets", 0, False), ("queue_packets", 1_000_001, False),
    ("queue_packets", 2.5, False), ("queue_packets", True, False),
])
def test_the_ranges_at_their_bounds(name, value, ok):
    """The units and ranges the definition documents, at their edges (all doors use it)."""
    if ok:
        LinkParams.check(name, value)
    else:
        with pytest.raises(LinkParamError) as e:
            LinkParams.check(name, value)
        assert e.value.name == name


# -- one error text at every door -----------------------------------------------------------


def _cli_error(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as e:
        netem_cli.main(["--listen", ":9000", "--forward", ":9001", *argv])
    assert e.value.code == 2
    return capsys.readouterr().err


def _ctl_flag_error(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as e:
        ctl.main(["--control", ":9100", *argv])
    assert e.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(BAD))
def test_a_bad_value_gives_the_same_error_text_at_every_door(name, tmp_path, capsys):
    argv, toml, req = BAD[name]
    # The definition's own text, for the JSON spelling.
    with pytest.raises(LinkParamError) as e:
        LinkParams(**LinkParams.changes_from_json(req))
    text = str(e.value)
    assert text and e.value.name == name
    # netem's flags (argparse's 'argument --x: ' or, between fields, the usage error).
    assert text in _cli_error(argv, capsys)
    # netem-ctl's flags, refused before anything is sent (exit status 2) ...
    if name != "cap":  # between fields, netem-ctl cannot know the proxy's other values
        assert text in _ctl_flag_error(argv, capsys)
    # ... and the proxy's reply to the same request in JSON (what netem-ctl prints).
    engine = NetemEngine([Link("sc", None, None, 1), Link("ca", None, None, 1, 1)])
    rep = engine.handle_command({"cmd": "set", "direction": "sc", **req}, 0)
    assert rep["ok"] is False and text in rep["error"]
    # The config file, at the key that holds the value.
    body = "[network.sc]\n" + "".join(
        f"{k} = {v!r}\n".replace("'", '"') for k, v in toml.items())
    with pytest.raises(ConfigError) as ce:
        _config_with(tmp_path, body)
    key = e.value.key if name != "cap" else "cap"
    assert f"network.sc.{key}: {text}" in str(ce.value)


@pytest.mark.parametrize("flag", ["--sc-loss", "--ca-loss", "--loss"])
def test_the_per_direction_flags_give_the_same_text_as_the_plain_ones(flag, capsys):
    with pytest.raises(SystemExit):
        _netem_parser().parse_args([flag, "1"])
    err = capsys.readouterr().err
    assert f"argument {flag}: loss probability must be in [0, 1) (eqs. (3)-(4)), got 1.0" in err


@pytest.mark.parametrize("spelling", [1, 1.0])
def test_an_integer_and_a_float_give_the_same_text(spelling):
    """JSON's 1 and TOML's 1.0 and the flag's "1" are the same bad value."""
    with pytest.raises(LinkParamError, match=r"got 1\.0$"):
        LinkParams(loss=spelling)


def test_the_gemodel_s_errors_name_the_toml_key_that_holds_the_value(tmp_path):
    for body, where in (("ge_p = 0.1\nge_r = 0.0\n", "network.sc.ge_r: gemodel r = 0"),
                        ("ge_1k = 1.0\n", "network.sc.ge_1k: gemodel 1-k = 1"),
                        ("ge_1h = 1.5\n", "network.sc.ge_1h: gemodel 1-h must be")):
        with pytest.raises(ConfigError, match=where):
            _config_with(tmp_path, "[network.sc]\n" + body)


def test_a_missing_trace_is_refused_at_every_door(tmp_path, capsys):
    """Not the same text (each door reads the file itself), but refused everywhere."""
    missing = str(tmp_path / "no.csv")
    assert "no such file" in _cli_error(["--delay-trace", missing], capsys)
    assert "no such file" in _ctl_flag_error(["--delay-trace", missing], capsys)
    engine = NetemEngine([Link("sc", None, None, 1)])
    assert "No such file" in engine.handle_command(
        {"cmd": "set", "delay_trace": missing}, 0)["error"]
    cfg = _config_with(tmp_path, f'[network.ca]\ndelay_trace = "{missing}"\n')
    with pytest.raises(ConfigError, match="network.ca: delay trace"):
        make_links(build_system(resolve_scenario(cfg, "d")), 1)


# -- a new impairment is one field -----------------------------------------------------------


def _check_jitter(v):
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise LinkParamError("jitter", f"jitter must be a number, got {v!r}")
    if not (math.isfinite(v) and 0.0 <= v <= 0.5):
        raise LinkParamError("jitter", f"jitter must be in [0, 0.5] s, got {float(v)!r}")
    return float(v)


@dataclass(frozen=True)
class ToyParams(LinkParams):
    """LinkParams with one more impairment, declared in one place."""

    jitter: float = param(0.0, unit="s", range="[0, 0.5]", check=_check_jitter,
                          parse=float, metavar="S", meaning="a toy jitter, seconds")


def test_a_toy_impairment_declared_once_has_flags_keys_and_json_with_one_error_text(capsys):
    assert ToyParams.names() == (*NAMES, "jitter")
    p = argparse.ArgumentParser(prog="toy")
    ToyParams.add_arguments(p, prefixes=("sc", "ca"))
    assert {"--jitter", "--sc-jitter", "--ca-jitter"} <= _flags(p)
    # The flags, the TOML table and the JSON of set: the same value, the same refusal.
    assert ToyParams.from_args(p.parse_args(["--sc-jitter", "0.1"]), "sc").jitter == 0.1
    assert ToyParams.from_toml({"jitter": 0.1}).jitter == 0.1
    assert ToyParams.changes_from_json({"jitter": 0.1}) == {"jitter": 0.1}
    text = "jitter must be in [0, 0.5] s, got 0.9"
    with pytest.raises(SystemExit):
        p.parse_args(["--ca-jitter", "0.9"])
    assert f"argument --ca-jitter: {text}" in capsys.readouterr().err
    for build in (lambda: ToyParams.from_toml({"jitter": 0.9}),
                  lambda: ToyParams.changes_from_json({"jitter": 0.9})):
        with pytest.raises(LinkParamError, match=text.replace("[", r"\[")):
            build()
    # The demo's argv carries it when on, and the flags read it back.
    argv = ToyParams(jitter=0.2).to_argv("sc")
    assert argv[-2:] == ["--sc-jitter", "0.2"]
    assert ToyParams.from_args(p.parse_args(argv), "sc") == ToyParams(jitter=0.2)


def test_off_is_none_in_every_spelling():
    args = _netem_parser().parse_args(["--cap", OFF, "--gemodel", "off", "--delay-trace",
                                       "none"])
    assert LinkParams.from_args(args) == LinkParams()
    assert LinkParams.changes_from_json({"cap": None, "gemodel": None, "delay_trace": None}
                                        ) == {"cap": None, "gemodel": None, "delay_trace": None}
    assert LinkParams.from_toml(LinkParams().to_toml()) == LinkParams()
