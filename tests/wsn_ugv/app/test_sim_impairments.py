"""The impairments beyond the paper in the virtual-time simulator: configured under
network.sc / network.ca, built from the same classes as the proxy's, counted per direction."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import scipy.stats

from common.config import ConfigError, load_config, resolve_scenario
from common.system import build_system
from netem.shell import cli
from netem.shell.flags import link_from_args
from tests.links import receive
from wsn_ugv.app.sim import VirtualRunner, make_links, simulate

MS = 1_000_000


def _config(tmp_path, body):
    f = tmp_path / "c.toml"
    f.write_text(body)
    return load_config(f)


def test_the_simulator_and_the_proxy_build_the_same_links(tmp_path):
    """One implementation: make_links from the config and the proxy from the equivalent flags
    give every datagram the same fate (burst loss, copies, sampled trace delays)."""
    trace = tmp_path / "d.csv"
    trace.write_text("direction,delay_ms\nsc,10\nsc,30\nsc,50\nca,20\n")
    cfg = _config(tmp_path, f"""
[network.sc]
ge_p = 0.1
ge_r = 0.4
ge_1h = 0.9
ge_1k = 0.02
duplicate = 0.25
delay_trace = "{trace}"
delay_trace_mode = "sample"
[network.ca]
duplicate = 0.5
""")
    system = build_system(resolve_scenario(cfg, "e"))
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args([
        "--seed", "7", "--sc-eta", "0.015", "--sc-phi", "0.025", "--sc-cap", "0.095",
        "--sc-loss", "0.1", "--sc-gemodel", "0.1,0.4,0.9,0.02", "--sc-duplicate", "0.25",
        "--sc-delay-trace", str(trace), "--sc-delay-trace-mode", "sample",
        "--ca-eta", "0.015", "--ca-phi", "0.025", "--ca-cap", "0.095", "--ca-loss", "0.3",
        "--ca-duplicate", "0.5",
    ])
    for sim_link in make_links(system, seed=7):
        d = sim_link.direction
        proxy_link = link_from_args(args, d, d)
        assert proxy_link.config() == {**sim_link.config(), "delay_trace": str(trace)
                                       if d == "sc" else None}
        a = [r for i in range(3000) for r in receive(sim_link, b"%d" % i, i * 5 * MS)]
        b = [r for i in range(3000) for r in receive(proxy_link, b"%d" % i, i * 5 * MS)]
        assert a == b
        assert any(r.duplicate for r in a)
    assert sim_link.stats()["burst_dropped"] == 0  # ca: no burst loss


def test_the_default_links_have_no_impairment():
    system = build_system(resolve_scenario(load_config(), "e"))
    for link in make_links(system, seed=1):
        c = link.config()
        assert (c["gemodel"], c["duplicate"], c["delay_trace"]) == (None, 0.0, None)


def test_duplicates_are_counted_per_direction(tmp_path):
    cfg = _config(tmp_path, "[network.sc]\nduplicate = 0.3\n[network.ca]\nduplicate = 0.2\n")
    r = VirtualRunner(build_system(resolve_scenario(cfg, "e")), 3).run()
    for d, p in (("sc", 0.3), ("ca", 0.2)):
        pk = r.packets[d]
        assert set(pk) == {"sent", "dropped", "delivered", "reordered", "duplicated"}
        link = r.links[0 if d == "sc" else 1]
        assert pk["duplicated"] == sum(x.duplicate for x in link.records)
        lo, hi = scipy.stats.binom.interval(0.999, pk["sent"] - pk["dropped"], p)
        assert lo <= pk["duplicated"] <= hi
        assert pk["delivered"] + link.stats()["pending"] == pk["sent"] - pk["dropped"] + pk[
            "duplicated"]
    plain = simulate(resolve_scenario(load_config(), "e"), 3).packets
    assert plain["sc"]["duplicated"] == plain["ca"]["duplicated"] == 0


def test_burst_loss_and_a_delay_trace_in_the_simulator(tmp_path):
    trace = tmp_path / "d.csv"
    trace.write_text("delay_s\n0.03\n0.05\n")
    cfg = _config(tmp_path, f"""
[network.ca]
ge_p = 0.05
ge_r = 0.2
[network.sc]
delay_trace = "{trace}"
""")
    r = VirtualRunner(build_system(resolve_scenario(cfg, "e")), 2).run()
    sc, ca = r.links
    delays = [x.delay_ns for x in sc.records if not x.dropped]
    assert delays == [(30 * MS, 50 * MS)[i % 2] for i in range(len(delays))]
    # On top of the Bernoulli 0.3: 0.3 + 0.7 * p / (p + r) = 0.44 in the long run.
    assert ca.stats()["burst_dropped"] > 0
    assert r.packets["ca"]["dropped"] / r.packets["ca"]["sent"] > 0.36
    lost = np.array([x.dropped for x in ca.records])
    # Bursts: a loss is followed by a loss more often than the average.
    assert lost[1:][lost[:-1]].mean() > lost.mean() + 0.05


@pytest.mark.parametrize(
    "body, message",
    [("[network.sc]\nge_p = 1.5\n", "network.sc.ge_p: gemodel p must be a probability in [0, 1]"),
     ("[network.ca]\nge_p = 0.1\nge_r = 0.0\n", "network.ca.ge_r: gemodel r = 0 with 1-h = 1"),
     ("[network.sc]\nduplicate = -0.1\n",
      "network.sc.duplicate: duplication probability must be in [0, 1]"),
     ("[network.sc]\ndelay_trace_mode = \"shuffle\"\n",
      "network.sc.delay_trace_mode: delay_trace_mode must be one of replay, sample")],
)
def test_bad_impairment_config(tmp_path, body, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("|", r"\|")):
        _config(tmp_path, body)


def test_a_missing_delay_trace_is_a_config_error(tmp_path):
    cfg = _config(tmp_path, f'[network.ca]\ndelay_trace = "{tmp_path / "none.csv"}"\n')
    with pytest.raises(ConfigError, match="network.ca: delay trace"):
        make_links(build_system(resolve_scenario(cfg, "d")), 1)
