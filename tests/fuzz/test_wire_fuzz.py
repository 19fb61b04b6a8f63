"""The short version of the wire fuzzer (tests/fuzz/wire_fuzz.py; the long one is
``python -m tests.fuzz.wire_fuzz`` or ``benchmarks/fuzz_wire.py``, 120,000 inputs)."""

from __future__ import annotations

from tests.fuzz.wire_fuzz import Tally, linearity, make_test, run


def test_mutated_messages_never_crash_the_decoders_nor_get_accepted_when_invalid():
    res = run(150, timing=False)
    # The assertions are inside (check_plain, check_auth); here: the fuzzer reached both
    # outcomes on both paths, so it is not trivially rejecting (or accepting) everything.
    assert res["inputs"] >= 3000
    assert res["plain"]["accepted"] > 0 and len(res["plain"]["rejected_by_reason"]) >= 5
    assert res["auth"]["accepted_untouched"] > 0
    assert set(res["auth"]["rejected_by_reason"]) <= {"bad_mac", "unauthenticated"}


def test_structural_mutations_are_exercised():
    tally = Tally()
    make_test(60, tally, seed=1, bulk=0)()
    assert {"swap", "drop", "wide_int"} & set(tally.ops)
    assert {"flip", "truncate", "splice"} & set(tally.ops)


def test_decoder_time_is_linear_in_the_length():
    """O(length): the per-byte cost at 16 kB is no more than at 4 kB (a quadratic decoder
    would show x4), for every adversarial family, and a 16 kB datagram costs < 5 ms even on
    a loaded machine (~0.5 ms measured when idle)."""
    res = linearity(sizes=(1000, 4000, 16000), repeats=5, inner=5)
    for name, r in res.items():
        assert r["growth_per_byte"] < 2.0, (name, r)
        assert r["max_us"] < 5000.0, (name, r)
