"""Fuzz the wire decoder and the MAC verify path (issue 8, item 4): 120,000 inputs by default.

A thin entry point to :mod:`tests.fuzz.wire_fuzz` (where the strategies, the mutations and
the oracle live, shared with the short version in the suite): hypothesis generates valid
messages and mutates them (bit flips, truncations, insertions, splices, msgpack type swaps,
...); the decoder must raise nothing but WireError and accept only valid messages, unchanged;
the authenticated path must accept only genuinely sealed datagrams. Then the decode time
against the length for adversarial families, fitted to ``t = a + b L``. Prints the figures
and writes JSON (default benchmarks/results/fuzz_wire.json).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.fuzz.wire_fuzz import main  # noqa: E402

if __name__ == "__main__":
    argv = sys.argv[1:]
    if "--json" not in argv:
        argv += ["--json", "benchmarks/results/fuzz_wire.json"]
    sys.exit(main(argv))
