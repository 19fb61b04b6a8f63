"""The actuator ledger (base_station/inputs.py) on its own: the station's rebuild of what the
actuator played, in the corner cases a run rarely reaches (a packet no longer kept, a switch
log that claims the impossible, the loop open before any packet played)."""

from __future__ import annotations

import numpy as np
import pytest

from base_station.inputs import ActuatorLedger
from common.actuation import SafetyRule, applied_action
from tests.base_station.test_station import _system


@pytest.fixture
def ledger() -> ActuatorLedger:
    system = _system("e")
    cfg = system.cfg
    rule = SafetyRule.from_config(cfg, system.T, packet_based=True)
    return ActuatorLedger(system.N, cfg["packet"]["dry_policy"], rule,
                          cfg["packet"]["arrival_quantile"])


def _plan(system_N: int, h: int, v: float) -> np.ndarray:
    return np.full((h * system_N, 2), v)


def test_a_packet_no_longer_kept_is_guessed_from_one_sent_before_the_slot(ledger):
    # The report names packet 3 from slot 3N + 2, which the station has forgotten: the
    # guess is the newest packet sent for a sample taken before each slot, never the one
    # answering the sample taken at that very slot (its answer comes later).
    N = ledger.N
    ledger.sent = {1: _plan(N, 4, 1.0), 4: _plan(N, 4, 4.0)}
    ledger.observe([(3, 3 * N + 2)], 5)
    got = ledger.applied(4 * N, 4 * N + 2, truncated=False)
    assert got.gap
    want = [applied_action(ledger.sent[q], q, s, N, ledger.dry_policy)[0]
            for q, s in ((1, 4 * N), (4, 4 * N + 1))]
    np.testing.assert_array_equal(got.inputs, want)


def test_a_switch_the_measurement_cannot_have_seen_is_ignored(ledger):
    # Sample k is taken at slot kN: its log can name switches up to that slot, not after,
    # and only to packets that answer samples up to k.
    N = ledger.N
    ledger.observe([(2, 5 * N + 1), (6, 5 * N), (1, N - 1)], 5)
    assert ledger.switches.slots == []
    ledger.observe([(2, 5 * N)], 5)
    assert ledger.switches.slots == [5 * N] and ledger.switches.kps == [2]


def test_once_a_packet_plays_the_loop_is_closed(ledger):
    # Before any packet played, the loop counts as open from the watchdog's open-loop time
    # on; once one played in the gap, only the watchdog's own rule opens it.
    N, rule = ledger.N, ledger.safety
    first = rule.open_slots + N
    ledger.sent = {0: _plan(N, 20, 1.0)}
    none_yet = ledger.applied(0, first, truncated=False)
    assert none_yet.open_loop[rule.open_slots :].all()
    assert not none_yet.open_loop[: rule.open_slots].any()
    ledger.observe([(0, first)], first // N + 1)
    played = ledger.applied(0, first + N, truncated=False)
    assert not played.open_loop[first:].any()
