"""sensor_node.shell.split_at_instant: what the node gets before it acts at an instant."""

from sensor_node.shell import MAX_BEFORE_ACT, split_at_instant

D = 1_000_000_000


def test_what_arrived_by_the_deadline_goes_before_the_actuation_the_rest_after():
    items = [(b"a", D - 900_000), (b"b", D - 10), (b"c", D), (b"d", D + 1), (b"e", D + 5)]
    before, after = split_at_instant(items, D)
    assert before == items[:3] and after == items[3:]
    assert split_at_instant([], D) == ([], [])
    assert split_at_instant(items[3:], D) == ([], items[3:])


def test_a_flood_before_the_deadline_costs_the_actuation_at_most_a_few_datagrams():
    flood = [(b"x%d" % i, D - 1_000_000 + i) for i in range(1000)]
    before, after = split_at_instant(flood + [(b"late", D + 1)], D)
    assert len(before) == MAX_BEFORE_ACT and before == flood[:MAX_BEFORE_ACT]
    # Nothing lost, the order kept: the rest right after the actuation.
    assert before + after == flood + [(b"late", D + 1)]
    assert 1 <= MAX_BEFORE_ACT <= 16
