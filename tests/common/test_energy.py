"""The radio and motor energy model (common/energy.py) against hand-worked 802.15.4 figures."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from common.config import ConfigError, load_config, validate
from common.energy import Radio, energy_summary, motor_energy_mJ, radio_energy


@pytest.fixture(scope="module")
def cfg():
    return load_config(None)


@pytest.fixture(scope="module")
def radio(cfg):
    return Radio.from_config(cfg)


def test_a_small_datagram_is_one_frame_and_the_largest_that_fits_is_110_bytes(radio):
    # 127-byte PSDU - 9 MHR - 2 FCS - 6 compressed IPv6/UDP = 110 bytes of UDP payload.
    assert radio.frames(30) == [9 + 6 + 30 + 2]
    assert radio.frames(110) == [127]
    assert len(radio.frames(111)) == 2


@pytest.mark.parametrize("n", [111, 200, 500, 760, 1500])
def test_fragments_carry_the_whole_datagram_in_multiples_of_8(radio, n):
    frames = radio.frames(n)
    assert all(f <= 127 for f in frames)
    payload = [frames[0] - 9 - 4 - 6 - 2] + [f - 9 - 5 - 2 for f in frames[1:]]
    assert sum(payload) == n
    assert all(p % 8 == 0 for p in payload[:-1])
    # No fragment could have been left out: each but the last is as full as 8-byte
    # alignment allows.
    assert payload[0] == 104 and all(p == 104 for p in payload[1:-1])


def test_one_datagram_costs_what_the_standard_says(radio):
    """30 bytes, one frame: CSMA (3.5 back-off periods + CCA + turnaround), 53 bytes on air,
    turnaround and an 11-byte ACK, worked by hand at 16 us per symbol, 32 us per byte."""
    r = radio_energy(radio, [30], [], duration_s=1e-2, policy="duty_cycled")
    t_tx = 53 * 32e-6
    t_rx = (3.5 * 20 + 8 + 12) * 16e-6 + 12 * 16e-6 + 11 * 32e-6
    assert r.t_tx == pytest.approx(t_tx)
    assert r.t_rx == pytest.approx(t_rx)
    assert r.t_idle == pytest.approx(1e-2 - t_tx - t_rx)
    charge = 17.4e-3 * t_tx + 18.8e-3 * t_rx + 0.426e-3 * (1e-2 - t_tx - t_rx)
    assert r.energy_mJ == pytest.approx(charge * 3.0 * 1e3)
    assert r.bytes_sent == 30 and r.bytes_on_air_sent == 53 and r.frames_sent == 1


def test_one_received_datagram_costs_its_air_time_the_turnaround_and_the_ack(radio):
    """Received: 30 bytes (53 on air) in RX, the turnaround, then our 11-byte ACK in TX; and
    each of several datagrams of repeated sizes costs as much as when it comes alone."""
    r = radio_energy(radio, [], [30], duration_s=1e-2, policy="duty_cycled")
    assert r.t_rx == pytest.approx(53 * 32e-6 + 12 * 16e-6)
    assert r.t_tx == pytest.approx(11 * 32e-6)
    assert r.frames_received == 1 and r.frames_sent == 0
    sizes_tx, sizes_rx = [30, 760, 30, 110, 760], [40, 30, 40, 760]
    many = radio_energy(radio, sizes_tx, sizes_rx, 10.0, "duty_cycled")
    alone = [radio_energy(radio, [n], [], 10.0, "duty_cycled") for n in sizes_tx] + [
        radio_energy(radio, [], [n], 10.0, "duty_cycled") for n in sizes_rx
    ]
    for key in ("t_tx", "t_rx", "frames_sent", "frames_received", "bytes_on_air_sent"):
        assert getattr(many, key) == pytest.approx(sum(getattr(a, key) for a in alone)), key


def test_listening_dominates_an_always_on_radio(radio):
    r = radio_energy(radio, [40] * 100, [760] * 30, duration_s=20.0)
    listen_only = 18.8e-3 * 3.0 * 20.0 * 1e3
    assert r.energy_mJ == pytest.approx(listen_only, rel=0.01)
    dc = radio_energy(radio, [40] * 100, [760] * 30, 20.0, "duty_cycled", 25 * 0.195)
    assert dc.energy_mJ < r.energy_mJ
    full = radio_energy(radio, [40] * 100, [760] * 30, 20.0, "duty_cycled", 1e9)
    assert full.energy_mJ == pytest.approx(r.energy_mJ)


def test_a_fragmented_packet_costs_its_frames(radio):
    one = radio_energy(radio, [760], [], 0.0, "duty_cycled")
    n = len(radio.frames(760))
    assert n == 8 and one.frames_sent == 8
    assert one.t_tx == pytest.approx(sum((6 + f) * 32e-6 for f in radio.frames(760)))


def test_motor_energy_from_the_plant_model(cfg):
    K, R, T = cfg["plant"]["K"], 2.0, 0.1
    u = np.full((10, 2), 6.0)
    # At steady state w = K (u + d): no armature current, no electrical energy.
    assert motor_energy_mJ(u, K * u, np.zeros(10), T, K, R) == pytest.approx(0.0, abs=1e-9)
    # Stalled: P = u^2 / R on each wheel.
    stalled = motor_energy_mJ(u, np.zeros((10, 2)), np.zeros(10), T, K, R)
    assert stalled == pytest.approx(2 * 10 * 36.0 / R * T * 1e3)
    # Braking returns nothing.
    assert motor_energy_mJ(-u, K * u, np.zeros(10), T, K, R) >= 0.0


def test_energy_summary_reports_battery_life_and_the_radio_share(cfg):
    s = energy_summary(
        cfg, [40] * 100, [760] * 30, [760] * 40, [40] * 90, 20.0, 25,
        np.full((200, 2), 6.0), np.zeros((200, 2)), np.zeros(200),
    )
    on = s["sensor"]["always_on"]
    hours = 2500 * 3.6 / (on["charge_C"] / 20.0) / 3600
    assert s["sensor"]["battery_hours_always_on"] == pytest.approx(hours)
    assert s["sensor"]["battery_hours_duty_cycled"] > s["sensor"]["battery_hours_always_on"]
    total = on["energy_mJ"] + s["motors_mJ"]
    assert s["radio_share_always_on"] == pytest.approx(on["energy_mJ"] / total)
    assert s["bytes_sent"] == {"sc": 4000, "ca": 30400}


def test_a_bad_energy_value_is_an_error_naming_the_key(cfg):
    bad = copy.deepcopy(cfg)
    bad["energy"]["radio"]["i_tx_mA"] = -1.0
    with pytest.raises(ConfigError, match="energy.radio.i_tx_mA"):
        validate(bad, "x.toml")
