"""The link plug-in point: the simulator (from [link]) and the proxy (from --link) build
the same link from the same plug-in, and the paper's stays the default."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from common.config import ConfigError, load_config, resolve_scenario
from common.system import build_system
from netem.engine import NetemEngine
from netem.link_model import PaperLinkModel
from netem.shell import cli
from netem.shell.flags import UsageError, link_from_args
from tests.links import receive
from wsn_ugv.app.sim import make_links, simulate

MS = 1_000_000
LOGNORMAL = '[link]\nkind = "lognormal"\n[link.params]\nmedian = 0.02\nsigma = 0.6\n'


def _config(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return load_config(p)


def _proxy_args(*extra):
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return parser.parse_args([
        "--seed", "7", "--sc-eta", "0.015", "--sc-phi", "0.025", "--sc-cap", "0.095",
        "--sc-loss", "0.1", "--ca-eta", "0.015", "--ca-phi", "0.025", "--ca-cap", "0.095",
        "--ca-loss", "0.3", *extra,
    ])


def test_the_default_link_is_the_papers_model():
    system = build_system(resolve_scenario(load_config(), "e"))
    for link in make_links(system, seed=7):
        assert type(link.delay).__name__ == "ShiftedExponentialDelay"
        assert type(link.loss).__name__ == "BernoulliLoss"
    assert isinstance(PaperLinkModel.from_config({}, "sc", {"eta": 0.0, "phi": 0.01,
                                                            "cap": None, "loss": 0.1}),
                      PaperLinkModel)


def test_the_simulator_and_the_proxy_build_the_same_plugin_link(tmp_path):
    system = build_system(resolve_scenario(_config(tmp_path, LOGNORMAL), "e"))
    args = _proxy_args("--link", "lognormal", "--link-params", '{"median": 0.02, "sigma": 0.6}')
    default = make_links(build_system(resolve_scenario(load_config(), "e")), seed=7)
    for sim_link, paper in zip(make_links(system, seed=7), default, strict=True):
        d = sim_link.direction
        proxy_link = link_from_args(args, d, d)
        assert proxy_link.config() == sim_link.config()
        assert "LogNormalLink(median=0.02, sigma=0.6, cap=0.095" in sim_link.config()["model"]
        a = [r for i in range(2000) for r in receive(sim_link, b"%d" % i, i * 5 * MS)]
        b = [r for i in range(2000) for r in receive(proxy_link, b"%d" % i, i * 5 * MS)]
        c = [r for i in range(2000) for r in receive(paper, b"%d" % i, i * 5 * MS)]
        assert a == b
        delays = np.array([r.delay_ns for r in a if not r.dropped]) / 1e9
        assert delays.max() <= 0.095 and abs(np.median(delays) - 0.02) < 0.003
        # Same loss uniforms and the same p: the same datagrams are lost as with the paper's.
        assert [r.dropped for r in a] == [r.dropped for r in c]
        assert [r.delay_ns for r in a] != [r.delay_ns for r in c]


def test_a_run_on_a_plugin_link_completes_and_differs(tmp_path):
    sc = resolve_scenario(_config(tmp_path, LOGNORMAL), "e")
    s = simulate(sc, 3).summary()
    paper = simulate(resolve_scenario(load_config(), "e"), 3).summary()
    assert s["completed"] and s["J1"] != paper["J1"]


@pytest.mark.parametrize(
    "flags, message",
    [
        (("--link", "nope"), "--link nope: link.kind = 'nope': no such plug-in"),
        (("--link", "lognormal", "--link-params", '{"median": "x"}'),
         "--link lognormal: link.params.median: expected a number"),
        (("--link", "lognormal", "--link-params", '{"medain": 0.1}'),
         "unknown key 'link.params.medain'"),
        (("--link", "lognormal", "--link-params", "[1"), "--link-params: not a JSON object"),
        (("--link", "lognormal", "--link-params", '{"sigma": -1.0}'),
         "from_config failed: ValueError: median and sigma must be > 0"),
    ],
)
def test_the_proxys_link_flags_are_checked(flags, message):
    with pytest.raises(UsageError) as e:
        link_from_args(_proxy_args(*flags), "sc", "sc")
    assert message in str(e.value)


def test_a_plugin_links_params_in_the_config_are_checked(tmp_path):
    with pytest.raises(ConfigError, match="link.params.sigma: expected a number"):
        _config(tmp_path, '[link]\nkind = "lognormal"\n[link.params]\nsigma = "wide"\n')


def test_netem_ctl_cannot_set_the_papers_parameters_on_a_plugin_link():
    args = _proxy_args("--link", "lognormal")
    engine = NetemEngine([link_from_args(args, d, d) for d in ("sc", "ca")])
    r = engine.handle_command({"cmd": "set", "direction": "sc", "loss": 0.5}, 0)
    assert not r["ok"] and "eta, phi, cap and loss cannot be set" in r["error"]
    assert engine.links["sc"].config()["model"].endswith("loss=0.1)")
    # What the link does own still changes live.
    r = engine.handle_command({"cmd": "set", "direction": "sc", "duplicate": 0.2}, 0)
    assert r["ok"] and engine.links["sc"].config()["duplicate"] == 0.2
    with pytest.raises(ValueError, match="eta, phi, cap and loss cannot be set"):
        engine.links["ca"].reconfigure(eta=0.01)
