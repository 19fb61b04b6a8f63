"""The checkpoint's validator and the actuator ledger keep the switch log a set of distinct,
increasing slots (base_station/checkpoint.py, base_station/inputs.py; docs/design.md
"Failure semantics"): two switches at one slot would make the rebuild of the inputs over a
gap (``Switches.in_force`` by bisection) depend on which of the two bisect happens to land
on, so a checkpoint that carries them is corrupt, and a later report of a switch at a known
slot replaces it rather than adding a second one."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from base_station import checkpoint
from base_station.inputs import Switches
from base_station.station import BaseStation
from tests.base_station.test_station import _system
from tests.cores import Tap
from tests.harness import Loop


@pytest.fixture(scope="module")
def snap() -> tuple[object, dict]:
    """A mid-run checkpoint of scenario e that holds at least two switches."""
    lp = Loop(_system("e"), 1).run(3.0)
    st = msgpack.unpackb(lp.station.snapshot(), raw=False)["state"]
    assert len(st["switches"][0]) >= 2, st["switches"]
    return lp.system, st


def _restore(system: object, st: dict) -> BaseStation:
    """A station from a checkpoint (this version's file) holding the state ``st``."""
    ck = {"kind": checkpoint.KIND, "v": checkpoint.VERSION, "t_ns": None, "state": st}
    return Tap(BaseStation.restore(system, msgpack.packb(ck, use_bin_type=True)))


def test_the_checkpoint_as_taken_restores_with_its_switches(snap):
    system, st = snap
    back = _restore(system, st)
    assert back.switches.slots == st["switches"][0]
    assert back.switches.kps == st["switches"][1]


@pytest.mark.parametrize("how", ["repeated", "decreasing", "repeated_last"])
def test_a_switch_log_that_is_not_strictly_increasing_is_refused(snap, how):
    system, st = snap
    slots, kps = (list(x) for x in st["switches"])
    if how == "repeated":
        slots[1] = slots[0]
    elif how == "decreasing":
        slots[0], slots[1] = slots[1], slots[0]
    else:
        slots.append(slots[-1])
        kps.append(kps[-1])
    bad = dict(st, switches=[slots, kps])
    with pytest.raises(ValueError, match="switches: slots not strictly increasing"):
        _restore(system, bad)


def test_switch_slots_and_packets_of_different_lengths_are_refused(snap):
    system, st = snap
    slots, kps = (list(x) for x in st["switches"])
    with pytest.raises(ValueError, match="kps"):
        _restore(system, dict(st, switches=[slots, kps[:-1]]))


def test_a_switch_reported_again_at_a_known_slot_replaces_it():
    sw = Switches()
    sw.add(3, 40)
    sw.add(5, 60)
    sw.add(1, 20)
    assert sw.slots == [20, 40, 60] and sw.kps == [1, 3, 5]
    sw.add(4, 40)  # a later report of slot 40 wins, no second entry
    assert sw.slots == [20, 40, 60] and sw.kps == [1, 4, 5]
    assert sw.in_force(39) == 1 and sw.in_force(40) == 4 and sw.in_force(59) == 4
    assert sw.in_force(19) is None and sw.in_force_since(61) == (5, 60)


def test_pruning_keeps_the_switch_in_force():
    sw = Switches([10, 20, 30], [1, 2, 3])
    sw.prune(25)  # the switch at 20 is in force at 25: kept, the one at 10 goes
    assert sw.slots == [20, 30] and sw.kps == [2, 3]
    sw.prune(20)
    assert sw.slots == [20, 30]
    sw.prune(5)  # before the first switch: nothing to drop
    assert sw.slots == [20, 30]


@pytest.mark.parametrize("v", [1.5, 1.0 + 1e-6, float("nan")])
def test_a_checkpoint_packet_beyond_the_supply_is_refused(snap, v):
    # The station never sends beyond u_max (the sensor refuses such a packet): one in a
    # checkpoint's `sent` is corruption, and a rebuild over a gap would use it.
    system, st = snap
    u_max = system.cfg["plant"]["u_max"]
    sent = [list(item) for item in st["sent"]]
    assert sent
    k, (shape, raw) = sent[0]
    a = np.frombuffer(raw, dtype="<f8").reshape(shape).copy()
    a[0, 1] = v * u_max
    sent[0] = [k, [shape, a.astype("<f8").tobytes()]]
    with pytest.raises(ValueError, match=r"sent\[0\]: values not finite or out of range"):
        _restore(system, dict(st, sent=sent))
    a[0, 1] = -u_max  # at the supply: a packet the station could have sent
    sent[0] = [k, [shape, a.astype("<f8").tobytes()]]
    _restore(system, dict(st, sent=sent))
