"""The closed sets of states and reasons are Enums whose members are the strings the files
always held (issue 24, item 1): a CSV cell, a JSON value, a log line and a dict key read
the same as before, and each core's ``refused()`` counts exactly its own set."""

from __future__ import annotations

import json

import pytest

from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.events import (
    ControlOutcome,
    SafeStop,
    SensorRefusal,
    StationRefusal,
    WatchdogKind,
    WatchdogReason,
)
from common.system import build_system
from sensor_node.node import SensorNode
from wsn_io.files import flatten
from wsn_ugv.app.faults import parse_faults
from wsn_ugv.app.sim import VirtualRunner

SPELLED = {
    ControlOutcome: {"buffered", "stale", "expired", "outdated"},
    WatchdogKind: {"stop", "resume"},
    WatchdogReason: {"open_loop", "dry", "fresh_packet"},
    SensorRefusal: {"control_implausible", "control_old_epoch", "control_expired",
                    "control_outdated", "control_stale"},
    StationRefusal: {"implausible", "old_epoch", "stale", "superseded"},
}


@pytest.mark.parametrize("enum", list(SPELLED), ids=lambda e: e.__name__)
def test_every_member_is_its_old_string(enum):
    assert {m.value for m in enum} == SPELLED[enum]
    for m in enum:
        assert isinstance(m, str) and m == m.value and f"{m}" == m.value
        assert json.dumps({m: m}) == json.dumps({m.value: m.value})
        assert enum(m.value) is m


def test_each_core_counts_its_own_closed_set_of_refusals():
    system = build_system(resolve_scenario(load_config(), "e"))
    assert set(SensorNode(system, 1).refused()) == set(SensorRefusal)
    assert set(BaseStation(system).refused()) == set(StationRefusal)


def test_a_watchdog_stop_is_told_and_summarised_in_the_old_words():
    system = build_system(resolve_scenario(load_config(), "e"))
    vr = VirtualRunner(system, 1, faults=parse_faults("kill:base@8"))
    vr.run()
    wd = vr.node.watchdog
    ev = wd.events[0]
    assert ev.kind is WatchdogKind.STOP and ev.reason is WatchdogReason.OPEN_LOOP
    row = flatten(SafeStop(ev.t_ns, ev.slot, ev.kind, ev.reason))
    assert (row["kind"], row["reason"]) == ("stop", "open_loop")
    assert wd.stopped_at == ev.slot
