"""A live reconfiguration keeps what it does not change (netem/link.py ``Link.reconfigure``,
netem/engine.py ``handle_command``): a set of eta or phi keeps the delay cap, the emulated
network's guarantee tau <= tau_max (section 2.1, the paper's tau_max < NT), checked on the
parameters reported and on every delay sampled afterwards; a changed Gilbert-Elliott model
keeps the chain's state (a burst in progress goes on). In virtual time."""

from __future__ import annotations

import pytest

from netem.delay import ShiftedExponentialDelay
from netem.engine import NetemEngine
from netem.link import Link
from netem.loss import BernoulliLoss
from tests.links import receive

MS = 1_000_000
CAP = 0.05


def _link(direction: str = "sc", stream: int = 0) -> Link:
    return Link(direction, ShiftedExponentialDelay(0.01, 0.02, CAP), BernoulliLoss(0.0), 3,
                stream)


def _delays(link: Link, n: int = 2000, t0: int = 0) -> list[int]:
    return [receive(link, b"x", t0 + i * MS)[0].delay_ns for i in range(n)]


@pytest.mark.parametrize("change", [
    {"eta": 0.02}, {"phi": 0.2}, {"eta": 0.015, "phi": 0.5}, {"loss": 0.1},
    {"duplicate": 0.1},
])
def test_a_link_reconfigured_live_keeps_its_cap(change):
    link = _link()
    before = _delays(link)
    assert max(before) <= CAP * 1e9
    link.reconfigure(**change)
    assert link.delay.cap == CAP and link.config()["cap"] == CAP
    after = [d for d in _delays(link, t0=10**10) if d is not None]
    assert max(after) <= CAP * 1e9
    if "phi" in change:
        # A long tail beyond the cap would reach it often: the cap is what bounds them.
        assert sum(d > 0.045e9 for d in after) > 10


def test_the_cap_changes_only_when_set():
    link = _link()
    link.reconfigure(cap=0.08)
    assert link.delay.cap == 0.08
    link.reconfigure(eta=0.03)
    assert (link.delay.eta, link.delay.phi, link.delay.cap) == (0.03, 0.02, 0.08)
    link.reconfigure(cap=None)
    assert link.delay.cap is None and link.delay.eta == 0.03


@pytest.mark.parametrize("req", [
    {"cmd": "set", "eta": 0.02}, {"cmd": "set", "phi": 0.3},
    {"cmd": "set", "direction": "sc", "eta": 0.02, "phi": 0.3},
])
def test_a_netem_ctl_set_of_eta_or_phi_keeps_the_cap(req):
    engine = NetemEngine([_link("sc", 0), _link("ca", 1)])
    reply = engine.handle_command(req, 0)
    assert reply["ok"], reply
    for d, cfg in reply["config"].items():
        assert cfg["cap"] == CAP, (d, cfg)
        link = engine.links[d]
        assert max(_delays(link, 1000)) <= CAP * 1e9
    changed = engine.links["sc"].config()
    assert changed["eta"] == req.get("eta", 0.01) and changed["phi"] == req.get("phi", 0.02)


def test_a_netem_ctl_set_of_the_cap_reaches_the_delays():
    engine = NetemEngine([_link("sc", 0)])
    reply = engine.handle_command({"cmd": "set", "phi": 0.5, "cap": 0.03}, 0)
    assert reply["ok"] and reply["config"]["sc"]["cap"] == 0.03
    assert max(_delays(engine.links["sc"])) <= 0.03e9


def test_a_changed_gemodel_keeps_the_chains_state():
    # p = r = 1, 1-h = 1: the chain alternates, losing every datagram sent in the bad state.
    engine = NetemEngine([_link("ca", 1)])
    link = engine.links["ca"]

    def send(n):
        return [receive(link, b"x", i)[0].dropped for i in range(n)]

    assert engine.handle_command({"cmd": "set", "gemodel": [1, 1, 1, 0]}, 0)["ok"]
    assert send(3) == [False, True, False]  # now in the bad state
    assert link.gemodel.bad
    old = link.gemodel
    # A set of the gemodel (the same values here, so the next fates are known) is a new
    # chain, which starts where the old one was.
    assert engine.handle_command({"cmd": "set", "gemodel": [1, 1, 1, 0]}, 0)["ok"]
    assert link.gemodel is not old
    assert link.gemodel.bad and send(2) == [True, False]
    link.reconfigure(loss=0.0)  # not the gemodel: the chain untouched
    assert link.gemodel.bad
