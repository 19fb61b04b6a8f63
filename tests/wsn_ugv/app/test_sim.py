"""The virtual-time runner end to end: determinism and the shape of Table 1 (section 5.2)."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from common.config import load_config, resolve_scenario
from common.system import build_system
from tests.harness import Loop
from wsn_ugv.app.sim import VirtualRunner, simulate

ROOT = Path(__file__).resolve().parents[3]
SEEDS = (1, 2, 3)


@functools.cache
def _system(name):
    return build_system(resolve_scenario(load_config(), name))


@functools.cache
def run(name, seed):
    return VirtualRunner(_system(name), seed).run()


def mean(name, key, true=False):
    return float(np.mean([getattr(run(name, s).costs_true if true else run(name, s).costs, key)
                          for s in SEEDS]))


def test_same_seed_same_summary_bit_for_bit():
    sc = resolve_scenario(load_config(), "e")
    a = json.dumps(simulate(sc, 5).summary(), sort_keys=True)
    b = json.dumps(simulate(sc, 5).summary(), sort_keys=True)
    assert a == b


@pytest.mark.parametrize("name", ["d", "e"])
def test_different_seeds_differ(name):
    s1, s2 = run(name, 1).summary(), run(name, 2).summary()
    assert s1["J1"] != s2["J1"] and s1["packets"] != s2["packets"]
    assert s1["disturbance_rms_error_ratio"] != s2["disturbance_rms_error_ratio"]


@pytest.mark.parametrize("name, J4", [("a", 50.0), ("b", 100.0), ("c", 50.0)])
def test_time_triggered_traffic(name, J4):
    r = run(name, 1)
    assert r.costs.J4 == J4
    # Without a network nothing is lost: sends per T are exact.
    assert r.packets["sc"]["dropped"] == 0 and r.packets["ca"]["dropped"] == 0


@pytest.mark.parametrize("name", ["a", "b", "c"])
def test_ideal_scenarios_complete(name):
    r = run(name, 1)
    assert r.completed and r.reached
    assert r.disturbance_rms_error_ratio is None
    # The true robot stays close to the square (a few cm in the corners at most).
    assert r.costs_true.J2 < 60.0


@pytest.mark.parametrize("seed", SEEDS)
def test_scenario_d_completes_and_estimates_the_disturbance(seed):
    r = run("d", seed)
    assert r.completed
    assert r.disturbance_rms_error_ratio is not None
    assert r.disturbance_rms_error_ratio <= 0.4


def test_scenario_e_saves_traffic():
    assert mean("e", "J4") <= 30.0
    assert mean("e", "J4") < 0.75 * mean("d", "J4")
    for s in SEEDS:
        assert run("e", s).completed


def test_without_filter_the_lossy_network_hurts():
    """c_net (no TVDRKF, no packets) tracks clearly worse than d with noise AND disturbance."""
    assert mean("c_net", "J2", true=True) > 1.3 * mean("d", "J2", true=True)


def test_J3_of_b_to_e_agree():
    j3 = {n: mean(n, "J3") for n in ("b", "c", "d", "e")}
    assert max(j3.values()) - min(j3.values()) <= 0.2 + 1e-9, j3


def test_disturbance_is_honest_against_the_measurement_noise():
    """In d the disturbance's effect on the wheel speed, K d, is at least the noise std."""
    r = run("d", 1)
    cfg = r.system.cfg
    d = np.array([s.d for s in r.records.slots])
    assert math.sqrt(np.mean((cfg["plant"]["K"] * d) ** 2)) >= cfg["noise"]["std"]
    # ... and the measurements really carry noise of that size.
    y = np.array([smp.y for smp in r.records.samples])
    w = np.array([r.records.slots[smp.k * r.system.N].w for smp in r.records.samples])
    assert np.std(y - w) == pytest.approx(cfg["noise"]["std"], rel=0.15)


def test_summary_is_consistent_with_the_run():
    """The packet counts agree with what each end saw (the sensor's and the station's own
    records), not only with the link's."""
    r = run("d", 1)
    s = r.summary()
    assert s["J3"] == pytest.approx(s["l"] * 0.2)
    sc, ca = s["packets"]["sc"], s["packets"]["ca"]
    # Sensor to controller: what the sensor's trace says it sent, what the station got.
    assert sc["sent"] == sum(1 for smp in r.records.samples if smp.sent) == r.node.stats.sent
    assert sc["delivered"] == r.station.stats.received
    assert sc["dropped"] == sc["sent"] - r.station.stats.received - r.links[0].stats()["pending"]
    # Controller to actuator: what the station's trace says it sent, what the node got.
    assert ca["sent"] == sum(1 for st in r.records.steps if st.sent) == r.station.stats.sent
    assert ca["delivered"] == r.node.stats.control_received
    assert ca["dropped"] == ca["sent"] - r.node.stats.control_received - r.links[1].stats()[
        "pending"]
    # Loss rates near the configured p_sc = 0.1 and p_ca = 0.3 (binomial, ~100 trials each).
    assert sc["dropped"] / sc["sent"] < 0.25
    assert 0.1 < ca["dropped"] / ca["sent"] < 0.5


@pytest.mark.parametrize("name", ["d", "e"])
def test_J4_counts_every_datagram_put_on_the_network(name):
    """(43), counted by hand from the per-sample traces of both ends: every measurement and
    every control packet sent in [t0, t0 + J3), delivered or lost, over 2 J3 / T."""
    r = run(name, 1)
    system = r.system
    T, NT = system.T, system.N * system.T
    compute = system.cfg["network"]["compute_delay"]
    t_first = next(x.t_ns for x in r.records.slots if x.kp is not None) / 1e9
    t0 = np.floor(t_first / NT + 1e-9) * NT  # the sensing period of the first command
    t1 = t0 + r.costs.J3
    measurements = [smp.t_ns / 1e9 for smp in r.records.samples if smp.sent]
    controls = [st.t_ns / 1e9 + compute for st in r.records.steps if st.sent]
    n = sum(1 for t in measurements + controls if t0 - 1e-9 <= t < t1 - 1e-9)
    # Some were lost, so a count of the delivered ones would differ.
    assert r.packets["sc"]["dropped"] > 0 and r.packets["ca"]["dropped"] > 0
    assert r.costs.NoT == n
    assert r.costs.J4 == pytest.approx(100.0 * n / (2 * r.costs.J3 / T))


def test_scenario_d_tracks_as_in_table1():
    """The true path error J1 of scenario d (filter, packets, disturbance compensation)
    over three seeds lies within 12 % of the 20-seed mean in docs/table1.json."""
    ref = json.loads((ROOT / "docs" / "table1.json").read_text())["scenarios"]["d"]
    for key in ("J1_true", "J1"):
        want = ref[key]["mean"]
        got = mean("d", key.removesuffix("_true"), true=key.endswith("_true"))
        assert abs(got - want) <= 0.12 * want, f"{key} = {got:.0f} mm, Table 1 {want:.0f} mm"


def test_the_test_loop_is_the_virtual_runner():
    """tests/harness.py's Loop wires the endpoints exactly as the simulator does."""
    r = run("d", 1)
    lp = Loop(r.system, 1).run(10.0)
    n = len(lp.slots)
    assert n == 100
    assert lp.slots == r.records.slots[:n]
    assert lp.samples == r.records.samples[: len(lp.samples)]
    assert lp.steps == r.records.steps[: len(lp.steps)]
    for mine, theirs in ((lp.sc, r.links[0]), (lp.ca, r.links[1])):
        assert len(mine.records) > 40
        assert mine.records == theirs.records[: len(mine.records)]


def _disorder_system():
    """Scenario e with delays past NT both ways: packets overtake each other, and late
    measurements re-run the station's corrections."""
    cfg = load_config()
    for d in ("sc", "ca"):
        cfg["network"][d].update(eta=0.02, phi=0.12, cap=0.45)
    return build_system(resolve_scenario(cfg, "e"))


@pytest.mark.parametrize("faults", ["", "kill:base@5,restart:base@6"])
def test_the_records_of_the_events_are_the_stations_own_results(faults):
    """The runner reads events, never the cores' lists: what it keeps of them is what the
    last station holds at the end (odometry, and d-hat as re-runs revised it), with a
    station restored from a checkpoint too (its results up to the checkpoint included)."""
    from wsn_ugv.app.faults import parse_faults

    vr = VirtualRunner(_disorder_system(), 1, faults=parse_faults(faults) if faults else ())
    res = vr.run()
    st = res.station
    assert st.stats.out_of_order > 0  # re-runs happened
    assert res.records.odometry == st.odometry and len(st.odometry) > 100
    assert res.records.d_hat == st.d_hat and len(st.d_hat) > 100
    assert len(vr.records.station_steps) == (2 if faults else 1)
    assert res.records.slots[-1].slot == res.node.slot - 1
