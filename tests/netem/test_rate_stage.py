"""The rate stage (tc netem's ``rate`` and ``limit``) under a fake clock: the arrival times are
the test's, nothing reads a clock.

What it guarantees: a link never sends above its rate; datagrams leave in arrival order; a
datagram is tail-dropped exactly when the stage holds ``queue_packets``; the queueing delay
and the drop are in each datagram's fate and in the CSV trace; the flags, the config and
``set`` reach it; the simulator and the proxy build the same stage. Off, nothing changes
(tests/netem/test_stages_identity.py, against the fates recorded before the stages).
"""

from __future__ import annotations

import argparse
from fractions import Fraction

import numpy as np
import pytest

from common.config import load_config, resolve_scenario
from common.events import PacketFate
from common.link_params import LinkParams
from common.system import build_system
from netem.delay import ShiftedExponentialDelay
from netem.engine import NetemEngine
from netem.link import Link, link_from_params
from netem.loss import BernoulliLoss
from netem.shell import cli
from netem.shell.flags import link_from_args
from netem.shell.trace import write_trace_csv
from tests.links import receive, release
from wsn_ugv.app.sim import make_links

MS = 1_000_000


def _rated(delay, loss, seed, stream=0, **rate) -> Link:  # noqa: ANN001
    """A link with the rate stage's fields ``rate`` (set as any field is)."""
    link = Link("ca" if stream else "sc", delay, loss, seed=seed, stream=stream)
    link.reconfigure(**rate)
    return link


def _exact_ns(size: int, rate_kbit: float) -> Fraction:
    return Fraction(size * 8 * 10**6) / Fraction(rate_kbit)


def _arrivals(n: int, seed: int, mean_gap_ns: int) -> list[tuple[int, int]]:
    """``n`` (arrival ns, size) pairs: bursty (exponential gaps, a tenth of them 0)."""
    rng = np.random.default_rng(seed)
    gaps = rng.exponential(mean_gap_ns, n).astype(np.int64)
    gaps[rng.random(n) < 0.1] = 0
    sizes = rng.integers(1, 1500, n)
    return list(zip(np.cumsum(gaps).tolist(), sizes.tolist(), strict=True))


def _run(link: Link, arrivals: list[tuple[int, int]]) -> tuple[list[PacketFate], list]:
    """Feed the arrivals in order, pulling what is due before each; the fates by arrival
    and the releases as (fate, data) in send order."""
    fates, sent = [], []
    for t, size in arrivals:
        sent += release(link, t)
        fates += receive(link, bytes(size), t)
    sent += release(link, 1 << 62)
    return fates, sent


@pytest.mark.parametrize("rate, delay", [
    (64.0, None), (1000.0, None), (333.3, ShiftedExponentialDelay(0.01, 0.02)),
    (12.5, ShiftedExponentialDelay(0.002, 0.0)),
])
def test_the_link_never_sends_above_its_rate(rate, delay):
    link = _rated(delay, None, 3, rate_kbit=rate)
    _, sent = _run(link, _arrivals(1500, 1, 5 * MS))
    t = [rec.t_out_ns for rec, _ in sent]
    bits = np.cumsum([0] + [len(d) * 8 for _, d in sent])
    # Over any run of consecutive departures j+1..i, the bits sent fit in rate * (t_i - t_j)
    # (exactly: the fractions are the rate's own, and departures are whole ns rounded up).
    r = Fraction(rate) * 1000 / 10**9  # bit per ns
    for i in range(1, len(sent)):
        for j in range(max(0, i - 40), i):
            assert Fraction(int(bits[i + 1] - bits[j + 1])) <= r * (t[i] - t[j])
    # ... and each datagram takes its serialisation time, rounded up to the ns.
    for (a, _), (b, data) in zip(sent, sent[1:], strict=False):
        assert b.t_out_ns - a.t_out_ns >= _exact_ns(len(data), rate)


def test_datagrams_leave_in_arrival_order_whatever_their_delays():
    # Delays of 10 + Exp(20) ms against 1 ms spacing reorder without a rate ...
    arrivals = [(i * MS, 200) for i in range(800)]
    free = Link("sc", ShiftedExponentialDelay(0.01, 0.02), None, seed=4)
    _, sent = _run(free, arrivals)
    assert [rec.seq for rec, _ in sent] != sorted(rec.seq for rec, _ in sent)
    # ... and not with one: FIFO, as tc netem's rate.
    link = _rated(ShiftedExponentialDelay(0.01, 0.02), None, 4, rate_kbit=10_000.0)
    fates, sent = _run(link, arrivals)
    assert [rec.seq for rec, _ in sent] == list(range(800))
    assert link.stats()["reordered"] == 0
    # Each leaves after its delay, at the later of that and the previous departure, plus
    # its own serialisation; queue_ns is that wait and serialisation.
    prev = None
    for f in fates:
        ready = f.t_in_ns + f.delay_ns
        start = ready if prev is None else max(ready, prev)
        assert f.t_out_ns == start + -(-200 * 8 * 10**6 // 10_000)
        assert f.queue_ns == f.t_out_ns - ready >= 0
        prev = f.t_out_ns


def test_a_hand_worked_queue():
    """8 kbit/s: a byte a millisecond, so a 100-byte datagram takes 100 ms; a queue of 2."""
    link = _rated(None, None, 0, rate_kbit=8.0, queue_packets=2)
    got = [receive(link, bytes(100), t * MS)[0] for t in (0, 1, 2, 3, 100, 150, 200, 200)]
    assert [(f.t_out_ns // MS if f.t_out_ns else None, f.drop_reason) for f in got] == [
        (100, None), (200, None),        # the second waits for the first: 99 ms + 100 ms
        (None, "queue"), (None, "queue"),  # two held: tail-dropped
        (300, None),                     # at 100 ms the first has gone: one held
        (None, "queue"),                 # 150 ms: the second and the third held
        (400, None),                     # 200 ms: the second has gone
        (None, "queue"),                 # ... and now two again
    ]
    assert [f.queue_ns // MS for f in got if not f.dropped] == [100, 199, 200, 200]
    st = link.stats()
    assert (st["dropped"], st["queue_dropped"], st["held_max"]) == (4, 4, 2)
    assert st["queue_ms"]["max"] == 200.0


@pytest.mark.parametrize("limit", [1, 3, 17])
def test_tail_drops_exactly_when_the_queue_is_full(limit):
    """Against a reference written from the definition: a datagram is dropped iff, at its
    arrival, `limit` accepted datagrams have not yet departed."""
    rate = 500.0
    link = _rated(ShiftedExponentialDelay(0.005, 0.01), BernoulliLoss(0.1), 9, 1,
                  rate_kbit=rate, queue_packets=limit)
    fates, sent = _run(link, _arrivals(3000, limit, 3 * MS))
    departures: list[int] = []
    queue_drops = 0
    for f in fates:
        held = sum(1 for d in departures if d > f.t_in_ns)
        if f.drop_reason == "loss":
            continue  # the Bernoulli loss came first: it never reached the queue
        assert (f.drop_reason == "queue") == (held >= limit), (f, held)
        if f.dropped:
            queue_drops += 1
        else:
            departures.append(f.t_out_ns)
    assert 0 < queue_drops == link.stats()["queue_dropped"]
    assert len(sent) == len(departures)
    assert link.stats()["held_max"] == limit


def test_a_copy_queues_behind_its_original_and_can_be_dropped():
    link = link_from_params(LinkParams(duplicate=1.0, rate_kbit=8.0, queue_packets=3),
                            "sc", seed=1)
    got = [f for t in (0, 0) for f in receive(link, bytes(10), t)]
    assert [(f.seq, f.duplicate, f.t_out_ns, f.drop_reason) for f in got] == [
        (0, False, 10 * MS, None), (0, True, 20 * MS, None),
        (1, False, 30 * MS, None), (1, True, None, "queue")]


def test_the_queue_delay_and_the_drop_are_in_the_trace(tmp_path):
    link = _rated(None, None, 0, rate_kbit=8.0, queue_packets=1)
    recs = [f for t in (0, 5) for f in receive(link, bytes(50), t * MS)]
    write_trace_csv(tmp_path / "t.csv", recs)
    rows = (tmp_path / "t.csv").read_text().splitlines()
    assert rows[0].endswith(",duplicate,queue_ns,drop_reason")
    assert rows[1:] == ["sc,0,0,50000000,0,0,0,50000000,", "sc,1,5000000,,,1,0,,queue"]


def test_set_reaches_the_stage_live_and_null_turns_it_off():
    engine = NetemEngine([Link("sc", None, None, 1), Link("ca", None, None, 1, 1)])
    assert receive(engine, bytes(100), 0, "sc")[0].t_out_ns == 0
    rep = engine.handle_command({"cmd": "set", "direction": "sc", "rate_kbit": 80,
                                 "queue_packets": 1}, MS)
    assert rep["ok"] and rep["from_seq"] == {"sc": 1}
    assert (rep["config"]["sc"]["rate_kbit"], rep["config"]["sc"]["queue_packets"]) == (80.0, 1)
    assert rep["config"]["ca"]["rate_kbit"] is None
    a, b = (receive(engine, bytes(100), MS, "sc")[0] for _ in range(2))
    assert (a.t_out_ns, a.queue_ns, b.drop_reason) == (11 * MS, 10 * MS, "queue")
    rep = engine.handle_command({"cmd": "set", "rate_kbit": None, "queue_packets": None}, MS)
    assert rep["ok"]
    c = receive(engine, bytes(100), 2 * MS, "sc")[0]
    assert (c.t_out_ns, c.queue_ns, c.dropped) == (2 * MS, 0, False)
    bad = engine.handle_command({"cmd": "set", "rate_kbit": 0}, MS)
    assert not bad["ok"] and "rate_kbit must be in (0" in bad["error"]


def test_the_simulator_and_the_proxy_build_the_same_rate_stage(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[network.sc]\nrate_kbit = 40\nqueue_packets = 4\n"
                 "[network.ca]\nrate_kbit = 120.5\n")
    system = build_system(resolve_scenario(load_config(f), "e"))
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args([
        "--seed", "7", "--eta", "0.015", "--phi", "0.025", "--cap", "0.095",
        "--sc-loss", "0.1", "--ca-loss", "0.3", "--sc-rate-kbit", "40",
        "--sc-queue-packets", "4", "--ca-rate-kbit", "120.5",
    ])
    arrivals = _arrivals(2000, 5, 4 * MS)
    for sim_link in make_links(system, seed=7):
        d = sim_link.direction
        proxy_link = link_from_args(args, d, d)
        assert sim_link.config() == proxy_link.config()
        a, _ = _run(sim_link, arrivals)
        b, _ = _run(proxy_link, arrivals)
        assert a == b
        assert any(f.queue_ns > 0 for f in a)
        assert any(f.drop_reason == "queue" for f in a) == (d == "sc")
