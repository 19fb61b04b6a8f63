"""The demo's and compose's energy section: the same model as simulate, on the counts the
processes keep (datagram sizes sent and received, and the per-slot truth)."""

from __future__ import annotations

import json

import pytest

from common.config import load_config, resolve_scenario
from common.system import build_system
from wsn_ugv.app.demo import demo_energy
from wsn_ugv.app.sim import VirtualRunner


def _as_json(counter) -> dict[str, int]:
    # What the processes write: a JSON object, so the sizes come back as strings.
    return json.loads(json.dumps({int(k): v for k, v in counter.items()}))


def test_demo_energy_equals_the_simulators_on_the_same_traffic():
    system = build_system(resolve_scenario(load_config(), "e"))
    runner = VirtualRunner(system, 3, keep_records=True)
    res = runner.run()
    sz = runner.sizes
    slots = list(res.records.slots)
    sensor = {
        "slots": len(slots),
        "datagram_bytes": {"sent": _as_json(sz["sc_sent"]),
                           "received": _as_json(sz["ca_delivered"])},
        "truth": {"u": [list(x.u) for x in slots], "w": [list(x.w) for x in slots],
                  "d": [x.d for x in slots]},
    }
    base = {"datagram_bytes": {"sent": _as_json(sz["ca_sent"]),
                               "received": _as_json(sz["sc_delivered"])}}
    got, want = demo_energy(system, sensor, base), res.energy
    assert got["bytes_sent"] == want["bytes_sent"]
    for side in ("always_on", "duty_cycled"):
        g, w = got["sensor"][side], want["sensor"][side]
        for k in ("datagrams_sent", "datagrams_received", "frames_sent", "frames_received"):
            assert g[k] == w[k], (side, k)
        # The simulator's run ends at its last event, the demo's after its last slot: the
        # listening time differs by at most a slot (T of 22 s here, 0.5 %).
        assert g["energy_mJ"] == pytest.approx(w["energy_mJ"], rel=6e-3)
    assert got["base"]["frames_received"] == want["base"]["frames_received"]
    assert got["motors_mJ"] == pytest.approx(want["motors_mJ"], rel=1e-9)
    assert got["radio_share_always_on"] == pytest.approx(want["radio_share_always_on"], rel=6e-3)


def test_summaries_without_the_counts_give_no_energy_section():
    system = build_system(resolve_scenario(load_config(), "e"))
    old = {"slots": 10, "truth": {"d": [0.0] * 10}}
    assert demo_energy(system, old, {}) is None
