"""The impairments beyond the paper, sans-IO: Gilbert-Elliott burst loss, duplication and
trace-driven delay, measured statistically on seeded Links (virtual time)."""

import numpy as np
import pytest
import scipy.stats

from netem.delay import ShiftedExponentialDelay
from netem.delay_trace import TraceDelay, parse_delay_trace
from netem.duplicate import Duplication
from netem.engine import NetemEngine
from netem.gemodel import GilbertElliottLoss
from netem.link import Link
from netem.loss import BernoulliLoss
from netem.shell.trace import write_trace_csv
from tests.links import receive, release

MS = 1_000_000


def _feed(link, n, spacing_ns=10 * MS):
    return [rec for i in range(n) for rec in receive(link, b"%d" % i, i * spacing_ns)]


def _runs(lost):
    """Lengths of the runs of True and of False in a boolean sequence, the last (truncated)
    run of each left out."""
    lost = np.asarray(lost, dtype=np.int8)
    edges = np.flatnonzero(np.diff(lost)) + 1
    starts = np.concatenate([[0], edges])
    lengths = np.diff(np.concatenate([starts, [lost.size]]))
    values = lost[starts]
    lengths, values = lengths[:-1], values[:-1]  # the last run may be cut by the end
    return lengths[values == 1], lengths[values == 0]


def _geometric_gof(lengths, q, k_max=12):
    """Chi-square p-value of run lengths against geometric(q) on 1..k_max and a tail bin."""
    obs = np.array([np.sum(lengths == k) for k in range(1, k_max + 1)]
                   + [np.sum(lengths > k_max)])
    pmf = scipy.stats.geom.pmf(np.arange(1, k_max + 1), q)
    exp = np.concatenate([pmf, [scipy.stats.geom.sf(k_max, q)]]) * lengths.size
    return scipy.stats.chisquare(obs, exp).pvalue


def _lost(link, n):
    return np.array([r.dropped for r in _feed(link, n)])


# -- Gilbert-Elliott -------------------------------------------------------------------------


def test_gemodel_bursts_are_geometric_with_mean_one_over_r():
    """1-h = 1, 1-k = 0 (Simple Gilbert): a loss burst is a sojourn in the bad state,
    geometric with mean 1/r; the gaps are geometric with mean 1/p."""
    p, r = 0.05, 0.25
    link = Link("sc", None, None, seed=11, gemodel=GilbertElliottLoss(p, r, 1.0, 0.0))
    bursts, gaps = _runs(_lost(link, 100_000))
    assert bursts.size > 3000
    assert _geometric_gof(bursts, r) > 0.001
    assert _geometric_gof(gaps, p, k_max=60) > 0.001
    # The mean burst length 1/r = 4, within its 99.9 % t-interval.
    lo, hi = scipy.stats.t.interval(0.999, bursts.size - 1, loc=bursts.mean(),
                                    scale=scipy.stats.sem(bursts))
    assert lo <= 1 / r <= hi
    assert link.gemodel.mean_burst_length() == 4.0


def test_gemodel_stationary_loss_matches_the_formula():
    """(r (1-k) + p (1-h)) / (p + r), within a batch-means 99.9 % interval."""
    ge = GilbertElliottLoss(0.1, 0.3, 0.8, 0.05)
    assert ge.stationary_loss() == pytest.approx((0.3 * 0.05 + 0.1 * 0.8) / 0.4)
    link = Link("ca", None, None, seed=5, stream=1, gemodel=ge)
    lost = _lost(link, 100_000)
    batches = lost.reshape(100, -1).mean(axis=1)
    lo, hi = scipy.stats.t.interval(0.999, batches.size - 1, loc=batches.mean(),
                                    scale=scipy.stats.sem(batches))
    assert lo <= ge.stationary_loss() <= hi
    st = link.stats()
    assert st["dropped"] == st["burst_dropped"] == lost.sum()


def test_gemodel_with_p_only_is_memoryless_as_in_tc():
    """tc's defaults (r = 1-p, 1-h = 1, 1-k = 0): 'gemodel p' is a Bernoulli loss of p."""
    ge = GilbertElliottLoss.from_params([0.2])
    assert ge.params == [0.2, 0.8, 1.0, 0.0]
    lost = _lost(Link("sc", None, None, seed=2, gemodel=ge), 50_000)
    table = [[np.sum(~lost[:-1] & ~lost[1:]), np.sum(~lost[:-1] & lost[1:])],
             [np.sum(lost[:-1] & ~lost[1:]), np.sum(lost[:-1] & lost[1:])]]
    assert scipy.stats.chi2_contingency(table).pvalue > 0.001
    lo, hi = scipy.stats.binom.interval(0.999, lost.size, 0.2)
    assert lo <= lost.sum() <= hi


def test_gemodel_adds_to_the_paper_loss_and_leaves_its_streams_alone():
    def link(ge):
        return Link("sc", ShiftedExponentialDelay(0.02, 0.01), BernoulliLoss(0.1), seed=3,
                    gemodel=ge)

    plain = _feed(link(None), 3000)
    burst = _feed(link(GilbertElliottLoss(0.05, 0.3)), 3000)
    assert {r.seq for r in plain if r.dropped} < {r.seq for r in burst if r.dropped}
    for a, b in zip(plain, burst, strict=True):
        if not b.dropped:
            assert a.delay_ns == b.delay_ns


@pytest.mark.parametrize(
    "args, message",
    [((1.5,), "p must be"), ((0.1, -0.1), "r must be"), ((0.1, 0.0), "r = 0"),
     ((0.0, 0.5, 1.0, 1.0), "never deliver"), ((float("nan"),), "p must be")],
)
def test_gemodel_validation(args, message):
    with pytest.raises(ValueError, match=message):
        GilbertElliottLoss(*args)
    with pytest.raises(ValueError, match="1 to 4"):
        GilbertElliottLoss.from_params([0.1] * 5)


# -- duplication -----------------------------------------------------------------------------


def test_duplication_rate_and_the_copy_has_its_own_delay():
    model = ShiftedExponentialDelay(0.02, 0.01)
    link = Link("sc", model, BernoulliLoss(0.1), seed=8, duplicate=Duplication(0.3))
    recs = _feed(link, 20_000)
    orig = {r.seq: r for r in recs if not r.duplicate}
    copies = [r for r in recs if r.duplicate]
    kept = [r for r in orig.values() if not r.dropped]
    lo, hi = scipy.stats.binom.interval(0.999, len(kept), 0.3)
    assert lo <= len(copies) <= hi
    # Only datagrams that got through are copied; a copy is the same datagram.
    assert all(not orig[c.seq].dropped and c.t_in_ns == orig[c.seq].t_in_ns for c in copies)
    d_orig = np.array([orig[c.seq].delay_ns for c in copies]) / 1e9
    d_copy = np.array([c.delay_ns for c in copies]) / 1e9
    assert np.mean(d_orig == d_copy) < 0.01
    assert abs(scipy.stats.pearsonr(d_orig, d_copy).statistic) < 0.06
    assert scipy.stats.kstest(d_copy, model.dist.cdf).pvalue > 0.001
    # Both copies are released, with the same bytes; the counters add up.
    out = link.datagrams_to_send(10**15)
    assert len(out) == len(kept) + len(copies)
    st = link.stats()
    assert (st["duplicated"], st["delivered"]) == (len(copies), len(kept) + len(copies))
    assert st["received"] - st["dropped"] + st["duplicated"] == st["delivered"]


def test_duplicate_bytes_and_release_order():
    link = Link("sc", ShiftedExponentialDelay(0.01, 0.02), None, seed=1,
                duplicate=Duplication(1.0))
    for i in range(50):
        receive(link, b"x%d" % i, i * MS)
    got = {}
    for rec, data in release(link, 10**12):
        got.setdefault(rec.seq, []).append((rec.duplicate, data))
    assert all(sorted(v) == [(False, b"x%d" % s), (True, b"x%d" % s)] for s, v in got.items())
    assert len(got) == 50


def test_duplication_off_leaves_every_fate_as_before():
    def link(dup):
        return Link("ca", ShiftedExponentialDelay(0.015, 0.025, 0.095), BernoulliLoss(0.3),
                    seed=4, stream=1, duplicate=dup)

    assert _feed(link(None), 2000) == _feed(link(Duplication(0.0)), 2000)
    # With duplication on, the originals' fates are unchanged too.
    base = _feed(link(None), 2000)
    dup = [r for r in _feed(link(Duplication(0.5)), 2000) if not r.duplicate]
    assert dup == base


# -- trace-driven delay ------------------------------------------------------------------------


def test_trace_replay_in_order_wrapping_and_skipping_drops(tmp_path):
    f = tmp_path / "d.csv"
    f.write_text("# one-way delays\ndelay_ms\n5\n7\n3\n9\n")
    trace = TraceDelay.from_file(f)
    assert trace.delays_ns.tolist() == [5 * MS, 7 * MS, 3 * MS, 9 * MS]
    link = Link("sc", ShiftedExponentialDelay(0.5, 0.0), BernoulliLoss(0.3), seed=6,
                delay_trace=trace)
    recs = _feed(link, 200)
    kept = [r.delay_ns for r in recs if not r.dropped]
    assert 0 < len(kept) < 200
    assert kept == [[5, 7, 3, 9][i % 4] * MS for i in range(len(kept))]
    # A copy takes the next delay of the trace.
    link = Link("sc", None, None, seed=6, duplicate=Duplication(1.0),
                delay_trace=TraceDelay([1, 2, 3]))
    recs = _feed(link, 3)
    assert [(r.delay_ns, r.duplicate) for r in recs] == [
        (1, False), (2, True), (3, False), (1, True), (2, False), (3, True)]


def test_trace_sampling_is_uniform_and_seeded():
    values = [1 * MS, 2 * MS, 4 * MS, 8 * MS, 16 * MS]

    def delays(seed):
        link = Link("sc", None, None, seed=seed, delay_trace=TraceDelay(values, "sample"))
        return np.array([r.delay_ns for r in _feed(link, 10_000)])

    d = delays(1)
    counts = [np.sum(d == v) for v in values]
    assert sum(counts) == d.size
    assert scipy.stats.chisquare(counts).pvalue > 0.001
    assert np.array_equal(d, delays(1)) and not np.array_equal(d, delays(2))
    # Not the replay order in disguise: the trace's successor of a delay follows it only
    # about 1 time in 5, as chance has it (always, when replaying).
    assert np.mean(d[1:] == np.roll(values, -1)[np.searchsorted(values, d[:-1])]) < 0.3


def test_a_netem_csv_replays_its_delivered_delays_in_arrival_order(tmp_path):
    """The trace of a run (rows in fate order, drops, copies, two directions) replayed."""
    sc = Link("sc", ShiftedExponentialDelay(0.01, 0.03), BernoulliLoss(0.2), seed=9,
              duplicate=Duplication(0.2))
    ca = Link("ca", ShiftedExponentialDelay(0.02, 0.01), BernoulliLoss(0.3), seed=9, stream=1)
    recs = _feed(sc, 300, spacing_ns=2 * MS) + _feed(ca, 300)
    # Written as the proxy does: drops at arrival, the rest when released.
    rows = [r for r in recs if r.dropped] + sorted(
        (r for r in recs if not r.dropped), key=lambda r: r.t_out_ns)
    f = tmp_path / "netem.csv"
    write_trace_csv(f, rows)
    for link in (sc, ca):
        expect = [r.delay_ns for r in link.records if not r.dropped and not r.duplicate]
        got = parse_delay_trace(f.read_text(), link.direction)
        assert got.tolist() == expect
        replay = Link(link.direction, None, None, seed=0, delay_trace=TraceDelay(got))
        assert [r.delay_ns for r in _feed(replay, len(expect))] == expect
    with pytest.raises(ValueError, match="several directions"):
        parse_delay_trace(f.read_text())
    # Whatever a dropped row or a copy says its delay is, it is not used.
    text = "seq,delay_ns,dropped,duplicate\n2,9,0,0\n0,7,1,0\n1,5,0,0\n1,6,0,1\n3,,0,0\n"
    assert parse_delay_trace(text).tolist() == [5, 9]


@pytest.mark.parametrize(
    "text, message",
    [("", "empty"), ("seq,x\n1,2\n", "no delay_ns"), ("delay_s\nabc\n", "not a number"),
     ("delay_s\n-1\n", "must be in"), ("delay_ns,dropped\n,1\n", "no delays"),
     ("direction,delay_ns\nca,5\n", "no delays for direction 'sc' (the file has ca)"),
     ("delay_ns,seq\n5\n", "fields")],
)
def test_trace_format_errors(text, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_delay_trace(text, "sc", "t.csv")


# -- live changes through the engine ---------------------------------------------------------


def test_each_impairment_changes_live_through_the_engine(tmp_path):
    f = tmp_path / "d.csv"
    f.write_text("direction,delay_ns\nsc,1000\nsc,2000\nca,7000\n")
    engine = NetemEngine([Link("sc", ShiftedExponentialDelay(0.001, 0.0), None, 1),
                          Link("ca", ShiftedExponentialDelay(0.001, 0.0), None, 1, 1)])

    def send(n, d="sc"):
        return [r for i in range(n) for r in receive(engine, b"%d" % i, 0, d)]

    assert [r.delay_ns for r in send(2)] == [MS, MS]
    rep = engine.handle_command({"cmd": "set", "delay_trace": str(f)}, 0)
    assert rep["ok"] and rep["from_seq"] == {"sc": 2, "ca": 0}
    assert rep["config"]["sc"]["delay_trace"] == str(f)
    assert [r.delay_ns for r in send(3)] == [1000, 2000, 1000]
    assert [r.delay_ns for r in send(2, "ca")] == [7000, 7000]  # its own rows
    rep = engine.handle_command({"cmd": "set", "direction": "sc", "delay_trace_mode": "sample"}, 0)
    assert rep["config"]["sc"]["delay_trace_mode"] == "sample"
    assert {r.delay_ns for r in send(200)} == {1000, 2000}
    assert engine.handle_command({"cmd": "set", "delay_trace": None}, 0)["ok"]
    assert {r.delay_ns for r in send(5)} == {MS}
    # Duplication: every datagram twice from now on, then off again.
    assert engine.handle_command({"cmd": "set", "direction": "sc", "duplicate": 1}, 0)["ok"]
    assert [r.duplicate for r in send(2)] == [False, True, False, True]
    assert engine.handle_command({"cmd": "set", "duplicate": 0}, 0)["ok"]
    assert len(send(3)) == 3
    # Gilbert-Elliott p = r = 1, 1-h = 1: from the good state, every other datagram is lost.
    rep = engine.handle_command({"cmd": "set", "direction": "ca", "gemodel": [1, 1, 1, 0]}, 0)
    assert rep["config"]["ca"]["gemodel"] == [1.0, 1.0, 1.0, 0.0]
    assert [r.dropped for r in send(6, "ca")] == [False, True] * 3
    assert engine.handle_command({"cmd": "set", "gemodel": None}, 0)["config"]["ca"][
        "gemodel"] is None
    assert not any(r.dropped for r in send(6, "ca"))
    st = engine.stats()["links"]
    assert (st["sc"]["duplicated"], st["ca"]["burst_dropped"]) == (2, 3)


@pytest.mark.parametrize(
    "req, message",
    [({"gemodel": [2]}, "p must be"), ({"gemodel": "0.1"}, "list of 1 to 4"),
     ({"gemodel": [0.1, 0.2, 0.3, 0.4, 0.5]}, "1 to 4"), ({"duplicate": 1.5}, "[0, 1]"),
     ({"duplicate": None}, "must be a number"), ({"delay_trace": "/no/such.csv"}, "No such"),
     ({"delay_trace": 5}, "file name"), ({"delay_trace_mode": "shuffle"}, "replay, sample"),
     ({"delay_trace_mode": "sample"}, "no delay trace"),
     ({"duplicate": 0.5, "gemodel": [1.5]}, "p must be")],
)
def test_a_bad_impairment_request_changes_nothing(req, message):
    engine = NetemEngine([Link("sc", None, None, 1), Link("ca", None, None, 1, 1)])
    before = engine.configs()
    rep = engine.handle_command({"cmd": "set", **req}, 0)
    assert rep["ok"] is False and message in rep["error"]
    assert engine.configs() == before
