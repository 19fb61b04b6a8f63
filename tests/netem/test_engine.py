"""The sans-IO netem engine in virtual time: releases, oversize datagrams, live control."""

import pytest

from common.limits import MAX_DATAGRAM
from netem.delay import ShiftedExponentialDelay
from netem.engine import NetemEngine
from netem.link import Link
from netem.loss import BernoulliLoss
from tests.links import receive, release

MS = 1_000_000


def _links(seed=7, sc=(0.005, 0.002, None, 0.2), ca=(0.012, 0.004, None, 0.3)):
    return [
        Link(d, ShiftedExponentialDelay(*m[:3]), BernoulliLoss(m[3]), seed, stream)
        for stream, (d, m) in enumerate((("sc", sc), ("ca", ca)))
    ]


def _run(engine, arrivals, step_ns=MS // 4):
    """Feed (t_ns, direction, data) arrivals; tick the timer at step_ns; return releases
    as (direction, data, release time, tick time) in the order the engine gave them."""
    out = []
    arrivals = sorted(arrivals)
    t, i = 0, 0
    while i < len(arrivals) or engine.get_timer() is not None:
        while i < len(arrivals) and arrivals[i][0] <= t:
            engine.receive_datagram(arrivals[i][2], arrivals[i][0], arrivals[i][1])
            i += 1
        timer = engine.get_timer()
        if timer is not None and timer <= t:
            out += [(rec.direction, data, rec.t_out_ns, t) for rec, data in release(engine, t)]
        t += step_ns
    return out


def test_engine_releases_what_its_links_schedule_in_time_order():
    """The engine adds no randomness and no delay: each direction's fates are those of a
    Link with the same seed and stream, and releases come out merged by release time."""
    arrivals = [
        (i * 3 * MS, d, b"%s%d" % (d.encode(), i)) for i in range(200) for d in ("sc", "ca")
    ]
    engine = NetemEngine(_links())
    released = _run(engine, arrivals)
    ref = {link.direction: link for link in _links()}
    expected = {}
    for t, d, data in arrivals:
        (rec,) = receive(ref[d], data, t)
        if not rec.dropped:
            expected[(d, data)] = rec.t_out_ns
    assert {(d, data): rel for d, data, rel, _ in released} == expected
    # Never released early, never later than the tick after the release, in time order.
    assert all(rel <= tick < rel + MS // 4 for *_, rel, tick in released)
    rels = [rel for *_, rel, _ in released]
    assert rels == sorted(rels)
    st = engine.stats()["links"]
    for d in ("sc", "ca"):
        assert st[d]["received"] == 200 and st[d]["pending"] == 0
        assert st[d]["delivered"] == sum(1 for x in released if x[0] == d)
        assert st[d]["oversize"] == 0


def test_oversize_datagrams_are_dropped_counted_and_take_no_seq():
    engine = NetemEngine(_links(sc=(0.001, 0.0, None, 0.0)))
    assert receive(engine, b"a" * MAX_DATAGRAM, 0, "sc")[0].seq == 0
    assert receive(engine, b"b" * (MAX_DATAGRAM + 1), 1, "sc") == []
    assert receive(engine, b"c", 2, "sc")[0].seq == 1
    out = engine.datagrams_to_send(10 * MS)
    assert [data[:1] for data, _ in out] == [b"a", b"c"]
    st = engine.stats()["links"]
    assert (st["sc"]["oversize"], st["sc"]["received"], st["ca"]["oversize"]) == (1, 2, 0)
    with pytest.raises(KeyError):
        engine.receive_datagram(b"", 0, "xx")
    with pytest.raises(ValueError, match="needs the datagram's direction"):
        engine.receive_datagram(b"", 0)


def test_set_applies_from_the_next_datagram_and_reports_it():
    engine = NetemEngine(_links(sc=(0.005, 0.0, None, 0.0)))
    recs = [receive(engine, b"%d" % i, i * MS, "sc")[0] for i in range(3)]
    reply = engine.handle_command(
        {"cmd": "set", "direction": "sc", "eta": 0.04, "loss": 0.0}, 3 * MS
    )
    assert reply["ok"] and reply["from_seq"] == {"sc": 3} and reply["t_ns"] == 3 * MS
    assert reply["config"]["sc"]["eta"] == 0.04 and reply["config"]["ca"]["eta"] == 0.012
    recs += [receive(engine, b"%d" % i, i * MS, "sc")[0] for i in range(3, 6)]
    assert [r.delay_ns for r in recs] == [5 * MS] * 3 + [40 * MS] * 3
    # Those already received keep their fate.
    assert [r.t_out_ns for r, _ in engine.links["sc"].pending()][:3] == [5 * MS, 6 * MS, 7 * MS]
    # No direction: every link; "cap": null removes the cap.
    reply = engine.handle_command({"cmd": "set", "cap": 0.5}, 0)
    assert reply["from_seq"] == {"sc": 6, "ca": 0}
    assert engine.handle_command({"cmd": "set", "cap": None}, 0)["config"]["ca"]["cap"] is None
    assert engine.handle_command({"cmd": "config"}, 0)["config"] == engine.configs()
    assert engine.handle_command({"cmd": "stats"}, 0)["stats"]["links"]["sc"]["received"] == 6


@pytest.mark.parametrize(
    "req, message",
    [
        ([1, 2], "JSON object"),
        ({"cmd": "nope"}, "unknown cmd"),
        ({"cmd": "set", "direction": "xx", "loss": 0.1}, "unknown direction"),
        ({"cmd": "set", "bogus": 1}, "unknown fields"),
        ({"cmd": "set", "eta": "0.1"}, "must be a number"),
        ({"cmd": "set", "eta": True}, "must be a number"),
        ({"cmd": "set", "eta": -1}, "must be in [0, 3600]"),
        ({"cmd": "set", "loss": 1.0}, "[0, 1)"),
        ({"cmd": "set", "cap": "x"}, "number or null"),
        # Valid for sc (eta 5 ms) but not for ca (eta 12 ms): all or nothing.
        ({"cmd": "set", "cap": 0.01}, "ca: cap must be greater than eta"),
    ],
)
def test_a_bad_request_is_refused_and_changes_nothing(req, message):
    engine = NetemEngine(_links())
    before = engine.configs()
    reply = engine.handle_command(req, 0)
    assert reply["ok"] is False and message in reply["error"]
    assert engine.configs() == before


def test_pending_at_shutdown_and_construction_errors():
    engine = NetemEngine(_links(sc=(1.0, 0.0, None, 0.0), ca=(2.0, 0.0, None, 0.0)))
    engine.receive_datagram(b"x", 0, "ca")
    engine.receive_datagram(b"y", 0, "sc")
    assert engine.get_timer() == 1000 * MS
    assert [(r.direction, r.t_out_ns) for r in engine.pending()] == [
        ("sc", 1000 * MS), ("ca", 2000 * MS)]
    assert engine.datagrams_to_send(999 * MS) == []
    with pytest.raises(ValueError, match="two links"):
        NetemEngine(_links()[:1] * 2)
    with pytest.raises(ValueError, match="at least one"):
        NetemEngine([])


def test_a_lead_releases_each_direction_early_by_its_own_lead():
    """A shell whose sends cost more in one direction asks for that direction earlier (the
    lead is the engine's state, so the pull keeps one shape)."""
    engine = NetemEngine(
        [Link(d, ShiftedExponentialDelay(0.01, 0.0), BernoulliLoss(0.0), 1, s,
              keep_records=False) for d, s in (("sc", 0), ("ca", 1))]
    )
    engine.receive_datagram(b"s", 0, "sc")
    engine.receive_datagram(b"c", 0, "ca")
    engine.set_lead("sc", 10_000)
    engine.set_lead("ca", 100_000)
    # Both due at 10 ms: the timer asks for ca's, 100 us early.
    assert engine.get_timer() == 10 * MS - 100_000
    # At 9.95 ms only ca (lead 100 us) is due, sc (lead 10 us) is not.
    assert [d for _, d in engine.datagrams_to_send(10 * MS - 50_000)] == ["ca"]
    assert engine.get_timer() == 10 * MS - 10_000
    assert [d for _, d in engine.datagrams_to_send(10 * MS - 10_000)] == ["sc"]
    assert engine.datagrams_to_send(1 << 60) == []
    with pytest.raises(ValueError, match="non-negative"):
        engine.set_lead("sc", -1)
