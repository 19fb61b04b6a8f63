"""Every sans-IO core follows the one contract of common/core.py (issue 24, item 1).

The signatures are read off :class:`common.core.Core` with :mod:`inspect`, so a method
that drifts from the protocol (a renamed or missing argument, another default, a return
value where the protocol says None) fails here, and so does a new protocol method a core
lacks. Then each core is driven through the contract alone: a datagram in, the pull of
what it has to send and of its events, the timer.
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.core import Core, Event
from common.events import ControlReceived, MeasurementSent, Refused, SampleTaken, SlotPlayed
from common.outbox import Outbox
from common.system import build_system
from common.wire import ControlPacket, Measurement, encode
from sensor_node.node import SensorNode

ROOT = Path(__file__).resolve().parents[2]

#: The protocol's methods, as common/core.py declares them.
METHODS = sorted(
    name for name, member in vars(Core).items()
    if inspect.isfunction(member) and not name.startswith("_")
)
#: A core may narrow what get_timer returns (the node always has a next slot, the station
#: never asks to be called); every other return annotation is the protocol's.
TIMER_RETURNS = {"int | None", "int", "None"}


@pytest.fixture(scope="module")
def system():
    return build_system(resolve_scenario(load_config(), "e"))


def _node(system) -> SensorNode:
    return SensorNode(system, 1)


def _station(system) -> BaseStation:
    return BaseStation(system, robot="ugv7")


#: (name, factory) of every core this test knows; the netem engine and Link join them.
CORES = [("sensor_node", _node), ("base_station", _station)]


def test_the_protocol_has_the_five_calls():
    assert METHODS == ["datagrams_to_send", "get_timer", "handle_timer", "next_event",
                       "receive_datagram"]


@pytest.mark.parametrize("name, make", CORES, ids=[n for n, _ in CORES])
@pytest.mark.parametrize("method", METHODS)
def test_every_method_has_the_protocol_signature(system, name, make, method):
    core = make(system)
    assert isinstance(core, Core)
    want = inspect.signature(getattr(Core, method))
    got = inspect.signature(getattr(type(core), method))
    # Same parameters: names, kinds, defaults and annotations (strings: postponed).
    assert [(p.name, p.kind, p.default, p.annotation) for p in got.parameters.values()] == [
        (p.name, p.kind, p.default, p.annotation) for p in want.parameters.values()
    ], f"{name}.{method}{got} is not Core.{method}{want}"
    if method == "get_timer":
        assert got.return_annotation in TIMER_RETURNS, got
    elif method == "next_event":
        # The protocol's event type variable, bound per core to its own event union.
        assert re.fullmatch(r"\w+ \| None", got.return_annotation), got
    else:
        assert got.return_annotation == want.return_annotation, (method, got)


@pytest.mark.parametrize("name, make", CORES, ids=[n for n, _ in CORES])
def test_a_core_driven_through_the_contract_alone(system, name, make):
    """Garbage in: nothing returned, nothing to send, a Refused event; the timer is an
    instant or None, and handling it returns None; events are Events until None."""
    core = make(system)
    assert core.receive_datagram(b"\x00junk", 5) is None
    assert core.datagrams_to_send(5) == []
    evs = list(iter(core.next_event, None))
    assert [type(e) for e in evs] == [Refused] and evs[0].t_ns == 5
    timer = core.get_timer()
    assert timer is None or isinstance(timer, int)
    if timer is not None:
        assert core.handle_timer(timer) is None
    for ev in iter(core.next_event, None):
        assert isinstance(ev, Event)
    assert core.next_event() is None


def test_the_node_sends_to_the_base_and_the_station_to_its_robot(system):
    node, st = _node(system), BaseStation(system, robot="ugv7")
    t = node.get_timer()
    node.handle_timer(t)  # slot 0: the bootstrap sample is sent
    assert node.get_timer() == t + system.T_ns
    assert node.datagrams_to_send(t - 1) == []  # not due before it was made
    ((meas, dest),) = node.datagrams_to_send(t)
    assert dest == "base" and node.datagrams_to_send(t) == []  # pulled once
    kinds = [type(e) for e in iter(node.next_event, None)]
    assert kinds == [SampleTaken, MeasurementSent, SlotPlayed]
    m = Measurement("ugv7", 0, 0, 0, (0.0, 0.0))
    assert st.receive_datagram(encode(m), 40) is None
    ((ctrl, dest),) = st.datagrams_to_send(40)
    assert dest == "ugv7" and st.datagrams_to_send(10**12) == []
    assert st.get_timer() is None and st.handle_timer(50) is None
    # What became of a control packet is an event, not a return value.
    pkt = ControlPacket.from_array("ugv1", 0, 0, 0, [[1.0, 1.0]] * node.L, node.N)
    assert node.receive_datagram(encode(pkt), t + 1) is None
    (got,) = [e for e in iter(node.next_event, None) if isinstance(e, ControlReceived)]
    assert got.played and got.outcome == "buffered"


def test_the_split_slot_goes_through_the_same_pull(system):
    """The wall-clock shell acts first, then samples: the measurement still comes out of
    datagrams_to_send, and act/sample/advance return nothing."""
    node = _node(system)
    assert node.act(0) is None
    assert node.sample(0) is None
    assert node.advance() is None
    assert [d for _, d in node.datagrams_to_send(0)] == ["base"]
    assert node.actuate(system.T_ns) is None and node.datagrams_to_send(10**12) == []


def test_the_station_answers_a_backlog_once_through_the_pull(system):
    st = BaseStation(system)
    batch = [(encode(Measurement("ugv1", k, k, k * system.N * system.T_ns, (0.0, 0.0))), 7 + k)
             for k in range(3)]
    assert st.receive_batch(batch) is None
    assert st.datagrams_to_send(8) == []  # due at the newest one's arrival, 9
    (out,) = st.datagrams_to_send(9)
    assert out[1] == "ugv1" and st.stats.superseded == 2


def test_an_outbox_nobody_pulls_stays_bounded_and_counts_its_losses():
    box = Outbox(maxlen=3)
    for i in range(5):
        box.push(bytes([i]), "base", i)
    assert len(box) == 3 and box.dropped == 2
    assert box.pop_due(2) == [(b"\x02", "base")]  # the oldest two went first
    assert box.pop_due(10) == [(b"\x03", "base"), (b"\x04", "base")] and len(box) == 0
    with pytest.raises(ValueError):
        Outbox(maxlen=0)


def test_a_node_whose_driver_never_pulls_keeps_a_bounded_outbox(system):
    node = _node(system)
    for _ in range(2000):
        node.handle_timer(node.get_timer())
    assert 0 < node.datagrams_dropped and len(node._outbox) == node._outbox.maxlen


#: The modules that drive or read the cores: none reads a core's per-slot, per-sample or
#: per-step lists (or the station's result dicts); they read the events.
DRIVERS = ["wsn_ugv/app", "sensor_node/shell.py", "base_station/shell.py", "wsn_io",
           "netem/shell", "benchmarks"]
LIST_READ = re.compile(
    r"\b(node|station|st|nd|base|self\.node|self\.station|(res|result|virtual|r)\."
    r"(node|station))\.(slots|samples|steps|odometry|d_hat)\b(?!\s*\()"
)


def test_no_driver_reads_a_core_list():
    hits = []
    for where in DRIVERS:
        p = ROOT / where
        for f in [p] if p.is_file() else sorted(p.rglob("*.py")):
            for i, line in enumerate(f.read_text().splitlines(), 1):
                if LIST_READ.search(line):
                    hits.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not hits, "\n".join(hits)
