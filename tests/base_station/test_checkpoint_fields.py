"""Checkpoint fields that a mid-run checkpoint leaves at their defaults: the time reference's
second candidate (``t0_lead``), the refusal counters and the path end (``done_k``) come back
after a restore, so a restart neither refuses live traffic a second time, nor forgets what it
refused, nor drives on past the path end. And what a state is: a copy, of the one field
list, taken and given through the station's public state()/load_state()."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from base_station import checkpoint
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


def test_a_state_is_a_copy_and_loads_into_several_stations():
    # state() is what the station was then, whatever it does next; load_state() takes a
    # copy, so one state restores two stations that then go their own ways.
    lp = Loop(_system("e"), 3).run(6.0)
    st = lp.station
    state = st.state()
    then = checkpoint.write(state)
    lp.run(9.0)
    assert checkpoint.write(state) == then != st.snapshot()
    a, b = BaseStation(lp.system, epoch=2), BaseStation(lp.system, epoch=3)
    a.load_state(state)
    b.load_state(state)
    k = a.committed.k
    a.receive_datagram(encode(Measurement("ugv1", a.seq + 500, k + 1, (k + 1) * a.N * a.system.T_ns,
                                          (0.1, 0.1))), (k + 1) * 10**9)
    assert a.snapshot() != then and checkpoint.write(state) == then
    assert checkpoint.write(b.state()) == then


def test_the_field_list_is_the_state_and_the_checkpoint_reads_no_private_attribute():
    st = BaseStation(_system("e")).state()
    assert tuple(checkpoint.to_plain(st)) == checkpoint.FIELDS == tuple(vars(st))
    # What it checks a state against is the station's public build (no name with _).
    tree = ast.parse(Path(checkpoint.__file__).read_text())
    private = {n.attr for n in ast.walk(tree)
               if isinstance(n, ast.Attribute) and n.attr.startswith("_")}
    assert private == set()
    assert not [n for n in checkpoint.Restorable.__annotations__ if n.startswith("_")]


def test_load_state_refuses_a_state_of_another_robot_or_configuration():
    st = BaseStation(_system("e")).state()
    with pytest.raises(ValueError, match="robot 'ugv1'"):
        BaseStation(_system("e"), robot="ugv2").load_state(st)
    with pytest.raises(ValueError, match="another configuration"):
        BaseStation(_system("d")).load_state(st)
    with pytest.raises(ValueError, match="replay window, but this station has no key"):
        BaseStation(_system("e")).load_state(
            BaseStation(_system("e"), key=bytes(range(1, 33))).state())


def test_a_bad_replay_window_is_refused_when_the_state_is_read():
    # from_plain hands load_state a state whose every field was checked, the window too.
    key = bytes(range(1, 33))
    plain = checkpoint.to_plain(BaseStation(_system("e"), key=key).state())
    plain["window"] = {"epoch": 1, "top": 5, "bits": -1}
    with pytest.raises(ValueError, match="bits"):
        checkpoint.from_plain(plain, BaseStation(_system("e"), key=key))
