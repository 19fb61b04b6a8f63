"""The netem engine's typed events (common/events.py), driven with no process.

The proxy's live view and its per-datagram trace come from these events alone: every
datagram's fate once at arrival, a release for each one sent (never one dropped), and an
oversize datagram told apart from a loss.
"""

from __future__ import annotations

from collections import Counter

from common.events import Oversize, PacketFate, PacketReleased
from common.limits import MAX_DATAGRAM
from netem.delay import ShiftedExponentialDelay
from netem.duplicate import Duplication
from netem.engine import NetemEngine
from netem.link import Link
from netem.loss import BernoulliLoss

MS = 1_000_000


def _engine(seed: int = 3, dup: float = 0.0) -> NetemEngine:
    return NetemEngine(
        Link(d, ShiftedExponentialDelay(0.004, 0.003, None), BernoulliLoss(0.25), seed, i,
             duplicate=Duplication(dup) if dup else None)
        for i, d in enumerate(("sc", "ca"))
    )


def _drain(engine: NetemEngine) -> list:
    return list(iter(engine.next_event, None))


def test_each_datagram_has_one_fate_and_each_one_not_dropped_one_release():
    eng = _engine(dup=0.2)
    fates, releases, sent = [], [], []
    names: dict[tuple[str, int], bytes] = {}
    t = 0
    for i in range(400):
        d = ("sc", "ca")[i % 2]
        data = f"{d}{i}".encode()
        eng.receive_datagram(data, t, d)
        evs = _drain(eng)
        names[(d, evs[0].seq)] = data
        # The arrival's events are its fates (its copy's after its own), nothing else.
        assert evs and all(isinstance(e, PacketFate) and e.seq == evs[0].seq for e in evs)
        assert [e.duplicate for e in evs] == [False, True][:len(evs)]
        fates += evs
        t += MS // 2
        out = eng.datagrams_to_send(t)
        evs = _drain(eng)
        # One release event per datagram sent, in the same order.
        assert [names[(e.fate.direction, e.fate.seq)] for e in evs] == [x for x, _ in out]
        assert all(isinstance(e, PacketReleased) and e.t_ns == t for e in evs)
        releases += evs
        sent += [data for data, _ in out]
    while eng.get_timer() is not None:
        t = eng.get_timer()
        out = eng.datagrams_to_send(t)
        releases += _drain(eng)
        sent += [data for data, _ in out]
    dropped = [f for f in fates if f.dropped]
    kept = [f for f in fates if not f.dropped]
    assert dropped and any(f.duplicate for f in kept)
    # A release for every datagram not dropped (copies included), none for a dropped one.
    assert Counter(r.fate for r in releases) == Counter(kept)
    assert len(sent) == len(releases)
    # ... each released at (or after) its scheduled time, and the counters agree.
    assert all(r.t_ns >= r.fate.t_out_ns for r in releases)
    for d in ("sc", "ca"):
        st = eng.links[d].stats()
        assert st["dropped"] == sum(f.direction == d for f in dropped)
        assert st["delivered"] == sum(r.fate.direction == d for r in releases)
    assert eng.events_dropped == 0


def test_an_oversize_datagram_is_an_event_not_a_loss():
    eng = _engine()
    eng.receive_datagram(b"x" * (MAX_DATAGRAM + 1), 5 * MS, "sc")
    assert _drain(eng) == [Oversize("sc", 5 * MS, MAX_DATAGRAM + 1)]
    # It took no sequence number: the next datagram is seq 0.
    eng.receive_datagram(b"ok", 6 * MS, "sc")
    (rec,) = _drain(eng)
    assert rec.seq == 0


def test_a_clock_that_steps_back_releases_nothing_early():
    eng = _engine(seed=11)
    for i in range(20):
        eng.receive_datagram(bytes([i]), 100 * MS, "ca")
    recs = _drain(eng)
    first = min(r.t_out_ns for r in recs if not r.dropped)
    # The shell's clock jumped back before the arrivals: nothing is due, nothing told.
    assert eng.datagrams_to_send(50 * MS) == [] and _drain(eng) == []
    out = eng.datagrams_to_send(first)
    assert out and [e.fate.seq for e in _drain(eng)] == [data[0] for data, _ in out]
