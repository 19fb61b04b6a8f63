"""The planner's anti-windup tracking (Planner.track) is its definition on arrays.

Planner.track decides on plain floats whether anything is to be tracked (it is called for
every planned period); these tests hold that decision, and the state it returns, to the
array expression of the definition: the excess of |played - clip(actions - d)| over
controller.track_band and of |actions - d| over controller.windup_bound.
"""

from __future__ import annotations

import numpy as np
import pytest

from base_station.station import BaseStation
from common.config import load_config, resolve_scenario
from common.system import build_system


@pytest.fixture(scope="module")
def station():
    return BaseStation(build_system(resolve_scenario(load_config(), "e"))).planner


def _definition(st, ctrl, actions, d, played):
    want = actions - d
    other = played - np.clip(want, -st.u_max, st.u_max)
    excess = np.abs(other) - st.track_band
    big = np.abs(want) - st.windup_bound
    miss = np.sign(other) * np.maximum(excess, 0.0) - np.sign(want) * np.maximum(big, 0.0)
    tracked = bool((excess > 0).any() or (big > 0).any())
    return tracked, st.controller.track(ctrl, miss)


def _state(st, rng):
    c = st.controller.initial_state()
    c.g1[:] = rng.normal(size=c.g1.shape)
    c.g2[:] = rng.normal(size=c.g2.shape)
    return c


@pytest.mark.parametrize("seed", range(40))
def test_tracking_is_the_definition(station, seed):
    st = station
    rng = np.random.default_rng(seed)
    N = st.N
    ctrl = _state(st, rng)
    # Actions around and beyond the rails and the wind-up bound; what was played differs from
    # the computed (clipped, compensated) actions by less or more than the band, on one
    # wheel or one slot only, or not at all.
    actions = rng.normal(0.0, [3.0, 15.0, 40.0][seed % 3], size=(N, 2))
    d = rng.normal(0.0, 1.0, size=(N, 1))
    played = np.clip(actions - d, -st.u_max, st.u_max)
    i, w = seed % N, (seed // N) % 2
    played[i, w] += [0.0, 0.5 * st.track_band, 1.5 * st.track_band, -2.0 * st.track_band][
        (seed // 2) % 4
    ]
    tracked, want = _definition(st, ctrl, actions, d, played)
    got = st.track(ctrl, actions, d, played)
    assert (got is ctrl) == (not tracked)
    np.testing.assert_array_equal(got.g1, want.g1)
    np.testing.assert_array_equal(got.g2, want.g2)


@pytest.mark.parametrize("wheel", [0, 1])
def test_a_difference_on_either_wheel_alone_is_tracked(station, wheel):
    st = station
    ctrl = _state(st, np.random.default_rng(7))
    actions = np.full((st.N, 2), 2.0)
    d = np.full((st.N, 1), 0.5)
    played = actions - d
    assert st.track(ctrl, actions, d, played) is ctrl
    played[-1, wheel] += 2 * st.track_band
    got = st.track(ctrl, actions, d, played)
    assert got is not ctrl and not np.array_equal(got.g1, ctrl.g1)
    # Beyond the wind-up bound on one wheel only: tracked too.
    actions[0, wheel] = st.windup_bound + 5.0
    played = np.clip(actions - d, -st.u_max, st.u_max)
    assert st.track(ctrl, actions, d, played) is not ctrl
