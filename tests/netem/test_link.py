"""Sans-IO Link: seeding, streams, reordering, timers, reconfiguration, stats, traces."""

import numpy as np
import pytest
import scipy.stats

from common.events import PacketFate
from netem.delay import ShiftedExponentialDelay
from netem.link import Link
from netem.loss import BernoulliLoss
from netem.shell.trace import TRACE_HEADER, TraceWriter, write_trace_csv
from tests.links import receive, release

MS = 1_000_000


def _feed(link, n, spacing_ns=10 * MS, t0=0):
    return [receive(link, b"%d" % i, t0 + i * spacing_ns)[0] for i in range(n)]


def _link(p=0.1, seed=42, stream=0, eta=0.02, phi=0.01, cap=None):
    return Link("sc", ShiftedExponentialDelay(eta, phi, cap), BernoulliLoss(p), seed, stream)


def test_records_fields_and_seq():
    link = _link()
    recs = _feed(link, 50)
    assert [r.seq for r in recs] == list(range(50))
    assert link.records == recs
    for r in recs:
        assert isinstance(r, PacketFate) and r.direction == "sc"
        if r.dropped:
            assert r.t_out_ns is None and r.delay_ns is None
        else:
            assert r.t_out_ns == r.t_in_ns + r.delay_ns
            assert r.delay_ns >= 20 * MS


def test_deterministic_per_seed():
    a, b, c = _feed(_link(seed=1), 300), _feed(_link(seed=1), 300), _feed(_link(seed=2), 300)
    assert a == b
    assert a != c


def test_delays_match_model_sampler_and_streams():
    """The Link's k-th delay is the model's sample from the documented SeedSequence."""
    model = ShiftedExponentialDelay(0.02, 0.01)
    link = Link("sc", model, None, seed=9, stream=3)
    recs = _feed(link, 600)  # crosses the internal block boundary
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([9, 3, 1])))
    expected = [round(model.sample(rng) * 1e9) for _ in range(600)]
    assert [r.delay_ns for r in recs] == expected


def test_changing_loss_leaves_delays_unchanged():
    lo, hi = _feed(_link(p=0.0), 1000), _feed(_link(p=0.5), 1000)
    assert all(not r.dropped for r in lo)
    kept = [r for r in hi if not r.dropped]
    assert 300 < len(kept) < 700
    for r in kept:
        assert r.delay_ns == lo[r.seq].delay_ns
    # Same loss stream, larger p: a superset of the drops (common random numbers).
    mid = _feed(_link(p=0.2), 1000)
    assert {r.seq for r in mid if r.dropped} <= {r.seq for r in hi if r.dropped}


def test_streams_independent():
    a = _feed(_link(p=0.0, stream=0), 2000)
    b = _feed(_link(p=0.0, stream=1), 2000)
    da = np.array([r.delay_ns for r in a], float)
    db = np.array([r.delay_ns for r in b], float)
    assert not np.array_equal(da, db)
    assert abs(scipy.stats.pearsonr(da, db).statistic) < 0.1
    # Delay and loss streams of one link are independent too.
    c = _feed(_link(p=0.5), 2000)
    delays = np.array([a[r.seq].delay_ns for r in c], float)
    dropped = np.array([r.dropped for r in c])
    assert scipy.stats.mannwhitneyu(delays[dropped], delays[~dropped]).pvalue > 0.001


def test_loss_rate_binomial_interval():
    n, p = 5000, 0.3
    link = _link(p=p)
    _feed(link, n)
    lo, hi = scipy.stats.binom.interval(0.99, n, p)
    assert lo <= link.stats()["dropped"] <= hi


def test_zero_delay_no_loss():
    link = Link("ca", None, None, seed=0)
    recs = _feed(link, 10)
    assert all(r.delay_ns == 0 and not r.dropped for r in recs)
    assert link.get_timer() == 0
    assert [d for d, _ in link.datagrams_to_send(9 * 10 * MS)] == [b"%d" % i for i in range(10)]


def test_reordering_when_delays_exceed_spacing():
    # Spacing 1 ms << phi = 10 ms: many datagrams overtake earlier ones.
    link = _link(p=0.0)
    _feed(link, 500, spacing_ns=1 * MS)
    out = link.datagrams_to_send(10**12)
    seqs = [int(d) for d, _ in out]
    assert seqs != sorted(seqs)
    # Released before some earlier-received datagram = a smaller seq is still to come.
    inversions = sum(1 for i, s in enumerate(seqs) if s > min(seqs[i:]))
    assert link.stats()["reordered"] == inversions > 0
    # Spacing 1 s >> any plausible delay, or capped below the spacing: no reordering.
    for link in (_link(p=0.0), _link(p=0.0, cap=0.05)):
        _feed(link, 500, spacing_ns=1000 * MS if link.delay.cap is None else 40 * MS)
        seqs = [int(d) for d, _ in link.datagrams_to_send(10**13)]
        assert seqs == sorted(seqs) and link.stats()["reordered"] == 0


def test_handle_timer_order_and_get_timer():
    link = Link("sc", None, None, seed=0)
    # Force equal and out-of-order release times via constant delays.
    link.reconfigure(eta=0.005, phi=0.0)
    link.receive_datagram(b"a", 10 * MS)  # release 15 ms
    link.reconfigure(eta=0.001)
    link.receive_datagram(b"b", 12 * MS)  # release 13 ms
    link.receive_datagram(b"c", 14 * MS)  # release 15 ms, after "a" (seq order on ties)
    assert link.get_timer() == 13 * MS
    assert link.datagrams_to_send(13 * MS - 1) == []
    assert [(r.t_out_ns, d) for r, d in release(link, 13 * MS)] == [(13 * MS, b"b")]
    assert link.get_timer() == 15 * MS
    assert [(r.t_out_ns, d) for r, d in release(link, 20 * MS)] == [(15 * MS, b"a"),
                                                                    (15 * MS, b"c")]
    assert link.get_timer() is None
    s = link.stats()
    assert (s["received"], s["delivered"], s["pending"], s["reordered"]) == (3, 3, 0, 1)


def test_reconfigure_affects_following_datagrams_only():
    link = _link(p=0.0)
    before = _feed(link, 100)
    link.reconfigure(eta=0.2, phi=0.0, loss=0.5)
    after = _feed(link, 1000, t0=10**10)
    assert all(r.delay_ns < 200 * MS for r in before)  # P(Exp > 180 ms at phi=10 ms) ~ 1e-8
    kept = [r for r in after if not r.dropped]
    assert all(r.delay_ns == 200 * MS for r in kept)
    assert 400 < len(kept) < 600
    assert link.delay.cap is None
    link.reconfigure(cap=0.3)
    assert link.delay.cap == 0.3 and link.delay.eta == 0.2
    link.reconfigure(cap=None)
    assert link.delay.cap is None
    # A bad value changes nothing.
    with pytest.raises(ValueError):
        link.reconfigure(eta=0.5, loss=2.0)
    assert link.delay.eta == 0.2 and link.loss.p == 0.5
    with pytest.raises(ValueError):
        link.reconfigure(cap=0.1)  # below eta


def test_reconfigure_does_not_shift_streams():
    """Datagram k uses uniform k whatever reconfigurations happened before it."""
    a, b = _link(p=0.0), _link(p=0.0)
    _feed(a, 10)
    _feed(b, 10)
    b.reconfigure(eta=0.05)
    b.reconfigure(eta=0.02)
    assert _feed(a, 10, t0=10**9) == _feed(b, 10, t0=10**9)


def test_stats_and_no_records_mode():
    link = Link("sc", ShiftedExponentialDelay(0.02, 0.01), BernoulliLoss(0.1), 3,
                keep_records=False)
    _feed(link, 1000)
    assert link.records == []
    s = link.stats()
    assert s["received"] == 1000 and s["dropped"] + s["pending"] == 1000
    assert 25 < s["delay_ms"]["mean"] < 35
    assert s["delay_ms"]["p50"] < s["delay_ms"]["p99"] <= s["delay_ms"]["max"]
    assert s["config"]["loss"] == 0.1
    empty = Link("sc", None, None, 0).stats()
    assert empty["delay_ms"]["mean"] is None and empty["received"] == 0


@pytest.mark.parametrize("seed", [-1, 1.5, "1"])
def test_link_validation(seed):
    with pytest.raises(ValueError, match="seed"):
        Link("sc", None, None, seed)


def test_trace_csv_header_and_rows(tmp_path):
    link = _link(p=0.3)
    recs = _feed(link, 200)
    p = tmp_path / "t.csv"
    write_trace_csv(p, recs)
    lines = p.read_text().splitlines()
    assert lines[0] == TRACE_HEADER == ("direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate,"
                                        "queue_ns,drop_reason")
    assert len(lines) == 201
    for rec, line in zip(recs, lines[1:], strict=True):
        f = line.split(",")
        assert f[0] == "sc" and int(f[1]) == rec.seq and int(f[2]) == rec.t_in_ns
        if rec.dropped:
            assert f[3:] == ["", "", "1", "0", "", "loss"]
        else:
            assert (int(f[3]), int(f[4]), f[5:]) == (rec.t_out_ns, rec.delay_ns,
                                                     ["0", "0", "0", ""])


def test_trace_writer_streams(tmp_path):
    p = tmp_path / "s.csv"
    recs = _feed(_link(p=0.3), 20)
    w = TraceWriter(p)
    for r in recs[:5]:
        w.write(r)
    # Visible before close: a process that dies now keeps these rows.
    assert len(p.read_text().splitlines()) == 6
    for r in recs[5:]:
        w.write(r)
    w.close()
    w.close()
    ref = tmp_path / "r.csv"
    write_trace_csv(ref, recs)
    assert p.read_text() == ref.read_text()
    with pytest.raises(ValueError):
        w.write(recs[0])


def test_a_long_run_keeps_a_fixed_delay_summary_with_the_exact_mean_and_max():
    """A day-long soak must not grow the link: the delay summary is a bounded reservoir,
    exact in n, mean and max, with the percentiles of a uniform sample past 8192."""
    import numpy as np

    kept = Link("sc", ShiftedExponentialDelay(0.02, 0.01), None, 5, keep_records=True)
    _feed(kept, 20_000)
    delays = np.array([r.delay_ns for r in kept.records]) / 1e6
    s = kept.stats()["delay_ms"]
    assert s["mean"] == pytest.approx(delays.mean(), rel=1e-12)
    assert s["max"] == pytest.approx(delays.max(), rel=1e-12)
    assert s["p50"] == pytest.approx(np.median(delays), rel=0.03)
    assert s["p99"] == pytest.approx(np.percentile(delays, 99), rel=0.05)
    assert len(kept.delay_stage.delays_ns.sample()) == kept.delay_stage.delays_ns.capacity == 8192
