"""Checkpoint fields that a mid-run checkpoint leaves at their defaults: the time reference's
second candidate (``t0_lead``), the refusal counters and the path end (``done_k``) come back
after a restore, so a restart neither refuses live traffic a second time, nor forgets what it
refused, nor drives on past the path end."""

from __future__ import annotations

from base_station.station import BaseStation
from common.wire import Measurement, encode
from tests.base_station.test_station import _system
from tests.cores import Tap
from tests.harness import Loop


def test_a_restart_between_two_measurements_of_a_new_timeline_keeps_the_first():
    # The first measurement accepted was taken 10 s late (a stalled sensor node), so the
    # time reference t0 is 10 s too tight and the next on-time one looks too far ahead:
    # refused, it is kept as the lead of a new timeline, and the second on that timeline is
    # accepted. The station restarts in between, from its checkpoint.
    system = _system("d")
    st = Tap(BaseStation(system))
    P = system.N * system.T_ns
    assert st.answer(encode(Measurement("ugv1", 0, 0, 50 * P, (0.0, 0.0))), 1)
    assert st.answer(encode(Measurement("ugv1", 1, 60, 60 * P, (0.1, 0.1))), 2) == []
    assert st.answer(b"garbage", 3) == []
    assert st.stats.implausible == 1 and st.refused()["not_map"] == 1
    snap = st.snapshot()
    back = Tap(BaseStation.restore(system, snap, epoch=2))
    assert back.snapshot() == snap
    assert back.refused() == st.refused()
    assert back.answer(encode(Measurement("ugv1", 2, 61, 61 * P, (0.1, 0.1))), 4)
    assert back.stats.implausible == 1 and back.committed.k == 61


def test_a_restart_past_the_path_end_keeps_it():
    lp = Loop(_system("e"), 1).run(40.0)
    st = lp.station
    assert st.done_k is not None
    snap = st.snapshot()
    back = Tap(BaseStation.restore(lp.system, snap, epoch=2))
    assert back.snapshot() == snap and back.done_k == st.done_k
