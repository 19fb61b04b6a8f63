"""The actuator's packet buffer (packet-based control, section 2.2 (vii))."""

from __future__ import annotations

import numpy as np
import pytest

from common.actuation import applied_action
from sensor_node.actuator_buffer import ActuatorBuffer

N = 2


def pkt(kp, L=6, base=0.0):
    """Actions whose value encodes (kp, entry): row i = (base + 10 kp + i, -(base + 10 kp + i))."""
    v = base + 10.0 * kp + np.arange(L, dtype=float)
    return np.stack([v, -v], axis=1) / 10.0


def test_plays_entry_slot_minus_kp_N_under_zoh():
    buf = ActuatorBuffer(N, u_max=12.0)
    a = pkt(3)
    assert buf.offer(3, a)
    for slot in range(6, 12):
        ap = buf.act(slot)
        np.testing.assert_array_equal(ap.u, a[slot - 3 * N])
        assert ap.kp == 3 and ap.entry == slot - 6 and not ap.dry


def test_a_late_packet_starts_at_the_entry_for_the_current_slot():
    buf = ActuatorBuffer(N, u_max=12.0)
    a = pkt(3)
    buf.offer(3, a)
    ap = buf.act(7)  # arrived after slot 6: entry 1, never entry 0
    np.testing.assert_array_equal(ap.u, a[1])
    assert ap.entry == 1


def test_before_any_packet_zero_volts():
    buf = ActuatorBuffer(N, u_max=12.0)
    for s in range(3):
        ap = buf.act(s)
        np.testing.assert_array_equal(ap.u, [0.0, 0.0])
        assert ap.kp is None and ap.entry is None and not ap.dry
    assert buf.dry_slots == 0


def test_newer_replaces_older_and_equal_are_stale():
    buf = ActuatorBuffer(N, u_max=12.0)
    buf.offer(2, pkt(2))
    buf.act(4)
    b = pkt(5)
    assert buf.offer(5, b)
    np.testing.assert_array_equal(buf.act(10).u, b[0])
    assert buf.offer(4, pkt(4)) is False  # older: a reordered packet
    assert buf.offer(5, pkt(5, base=3.0)) is False  # equal: a duplicate
    assert buf.stale == 2
    ap = buf.act(11)
    np.testing.assert_array_equal(ap.u, b[1])  # never rolled back
    assert ap.kp == 5
    assert buf.accepted == 2


def test_two_packets_between_slots_newer_wins_older_superseded():
    buf = ActuatorBuffer(N, u_max=12.0)
    buf.offer(3, pkt(3))
    buf.offer(4, pkt(4))
    assert buf.superseded == 1 and buf.stale == 0
    ap = buf.act(8)
    assert ap.kp == 4
    np.testing.assert_array_equal(ap.u, pkt(4)[0])
    assert list(buf.log) == [(4, 8)]  # packet 3 never played


def test_an_older_packet_is_stale_against_a_pending_newer_one():
    buf = ActuatorBuffer(N, u_max=12.0)
    buf.offer(4, pkt(4))
    assert buf.offer(3, pkt(3)) is False
    assert buf.stale == 1 and buf.superseded == 0
    assert buf.act(8).kp == 4


def test_dry_hold_keeps_the_last_entry_and_counts():
    buf = ActuatorBuffer(N, u_max=12.0, dry_policy="hold")
    a = pkt(0, L=4)
    buf.offer(0, a)
    for s in range(4):
        assert not buf.act(s).dry
    for s in range(4, 7):
        ap = buf.act(s)
        assert ap.dry and ap.entry == 3
        np.testing.assert_array_equal(ap.u, a[3])
    assert buf.dry_slots == 3


def test_dry_zero_applies_zero_volts():
    buf = ActuatorBuffer(N, u_max=12.0, dry_policy="zero")
    a = pkt(1, L=4)
    buf.offer(1, a)
    np.testing.assert_array_equal(buf.act(5).u, a[3])
    ap = buf.act(6)
    assert ap.dry
    np.testing.assert_array_equal(ap.u, [0.0, 0.0])
    assert buf.dry_slots == 1


def test_actions_are_clipped_to_u_max():
    buf = ActuatorBuffer(N, u_max=12.0)
    buf.offer(0, np.array([[20.0, -15.0], [11.0, -11.5], [-100.0, 12.0]]))
    np.testing.assert_array_equal(buf.act(0).u, [12.0, -12.0])
    np.testing.assert_array_equal(buf.act(1).u, [11.0, -11.5])
    np.testing.assert_array_equal(buf.act(2).u, [-12.0, 12.0])


def test_report_log_includes_the_switch_in_force():
    buf = ActuatorBuffer(N, u_max=12.0)
    buf.offer(0, pkt(0, L=20))
    for s in range(5):  # packet 0 from slot 0
        buf.act(s)
    buf.offer(2, pkt(2, L=20))  # arrives after slot 4: first played at slot 5
    for s in range(5, 9):
        buf.act(s)
    buf.offer(4, pkt(4, L=20))
    buf.act(9)
    assert list(buf.log) == [(0, 0), (2, 5), (4, 9)]
    assert buf.report_log(10) == ((4, 9),)
    assert buf.report_log(9) == ((4, 9),)
    assert buf.report_log(6) == ((2, 5), (4, 9))  # packet 2 was in force at slot 6
    assert buf.report_log(5) == ((2, 5), (4, 9))
    assert buf.report_log(4) == ((0, 0), (2, 5), (4, 9))
    assert buf.report_log(0) == ((0, 0), (2, 5), (4, 9))


def test_report_log_is_bounded():
    buf = ActuatorBuffer(N, u_max=12.0, log_len=4)
    for kp in range(10):
        buf.offer(kp, pkt(kp))
        buf.act(kp * N)
    assert buf.report_log(0) == tuple((kp, kp * N) for kp in range(6, 10))


def test_report_log_is_empty_before_any_switch():
    buf = ActuatorBuffer(N, u_max=12.0)
    buf.act(0)
    assert buf.report_log(0) == ()


# A hand-written run (N = 2, packets of L = 4 entries, pkt() values encode (kp, entry)):
# packets offered just before a slot, and what the motors must get at every slot.
OFFERS = {2: [1], 5: [2], 10: [5, 3], 14: [6, 7]}  # slot -> packets arriving before it
# slot: (kp, entry, dry, value of pkt(kp)[entry] or None for 0 V); value 2.3 = kp 2, entry 3
SCHEDULE = {
    0: (None, None, False, None),  # nothing yet: 0 V
    1: (None, None, False, None),
    2: (1, 0, False, 1.0),  # packet 1 covers slots 2..5
    3: (1, 1, False, 1.1),
    4: (1, 2, False, 1.2),
    5: (2, 1, False, 2.1),  # packet 2 (slots 4..7) arrived late: its entry for slot 5
    6: (2, 2, False, 2.2),
    7: (2, 3, False, 2.3),
    8: (2, 3, True, 2.3),  # dry: past packet 2's last entry
    9: (2, 3, True, 2.3),
    10: (5, 0, False, 5.0),  # 3 arrived after 5 (reordered): stale, never plays
    11: (5, 1, False, 5.1),
    12: (5, 2, False, 5.2),
    13: (5, 3, False, 5.3),
    14: (7, 0, False, 7.0),  # 6 and 7 arrived together: 7 wins, 6 never plays
    15: (7, 1, False, 7.1),
    16: (7, 2, False, 7.2),
    17: (7, 3, False, 7.3),
    18: (7, 3, True, 7.3),
    19: (7, 3, True, 7.3),
}


@pytest.mark.parametrize("policy", ["hold", "zero"])
def test_applied_action_is_what_the_actuator_plays(policy):
    """The actuator plays the hand-written schedule, and the base station's rebuild with
    applied_action from (kp, actions) alone gives the same schedule."""
    buf = ActuatorBuffer(N, u_max=12.0, dry_policy=policy)
    for slot, (kp, entry, dry, value) in SCHEDULE.items():
        for p in OFFERS.get(slot, []):
            buf.offer(p, pkt(p, L=4))
        if value is None or (dry and policy == "zero"):
            want = [0.0, 0.0]
        else:
            want = [value, -value]
        ap = buf.act(slot)
        np.testing.assert_allclose(ap.u, want, rtol=0, atol=1e-12, err_msg=f"slot {slot}")
        assert (ap.kp, ap.entry, ap.dry) == (kp, entry, dry), slot
        # The station holds the packets it sent; it knows kp from the report log.
        acts = pkt(kp, L=4) if kp is not None else None
        u, e, d = applied_action(acts, kp, slot, N, policy)
        np.testing.assert_allclose(u, want, rtol=0, atol=1e-12, err_msg=f"slot {slot}")
        assert (e, d) == (entry, dry), slot
    assert buf.dry_slots == 4
    assert (buf.stale, buf.superseded) == (1, 1)
    assert list(buf.log) == [(1, 2), (2, 5), (5, 10), (7, 14)]


def test_applied_action_by_hand():
    a = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    u, e, dry = applied_action(a, 2, 5, 2)
    np.testing.assert_array_equal(u, [3.0, 4.0])
    assert (e, dry) == (1, False)
    u, e, dry = applied_action(a, 2, 9, 2)
    np.testing.assert_array_equal(u, [5.0, 6.0])
    assert (e, dry) == (2, True)
    u, e, dry = applied_action(a, 2, 9, 2, "zero")
    np.testing.assert_array_equal(u, [0.0, 0.0])
    assert dry
    u, e, dry = applied_action(None, None, 9, 2)
    np.testing.assert_array_equal(u, [0.0, 0.0])
    assert (e, dry) == (None, False)
    # A packet "from the future" (clock mismatch) plays its first entry.
    u, e, _ = applied_action(a, 5, 9, 2)
    np.testing.assert_array_equal(u, [1.0, 2.0])
    assert e == 0


def test_applied_action_returns_a_copy():
    a = np.array([[1.0, 2.0]])
    u, _, _ = applied_action(a, 0, 0, 2)
    u[0] = 99.0
    assert a[0, 0] == 1.0


def test_invalid_dry_policy_raises():
    with pytest.raises(ValueError):
        ActuatorBuffer(N, u_max=12.0, dry_policy="coast")
