"""A backlog read after a stall (``BaseStation.receive_batch``) that spans a reboot of the
sensor node: the newest measurement is judged by (sensor boot epoch, k), never by k alone.
Sample numbers restart at 0 with each boot, so the old boot's highest k is older than any
sample of the new one; answering it would serve a robot that no longer exists and drop the
reboot's first measurement as superseded. docs/design.md "Failure semantics"."""

from __future__ import annotations

import pytest

from base_station.station import BaseStation
from common.wire import ControlPacket, Measurement, decode, encode
from tests.base_station.test_station import _system
from tests.cores import Tap, answer_batch


def _m(k: int, epoch: int, seq: int) -> bytes:
    P = _system("e").N * _system("e").T_ns
    return encode(Measurement("ugv1", seq, k, k * P, (0.1, 0.1), epoch=epoch))


@pytest.fixture
def station() -> BaseStation:
    """A station serving boot epoch 1 of the sensor, up to sample 40."""
    st = Tap(BaseStation(_system("e")))
    for k in range(0, 41, 5):
        st.receive_datagram(_m(k, 1, k), k)
    assert st.sensor_epoch == 1 and st.committed.k == 40
    return st


@pytest.mark.parametrize("order", ["old_boot_first", "new_boot_first"])
def test_the_newest_of_a_backlog_across_a_reboot_is_the_new_boots(station, order):
    old = [_m(k, 1, 100 + k) for k in (45, 50)]  # the old boot's last, high k
    new = [_m(k, 2, k) for k in (0, 1)]  # the rebooted sensor's first two
    batch = old + new if order == "old_boot_first" else new + old
    out = answer_batch(station, [(d, 10**9 + i) for i, d in enumerate(batch)])
    assert len(out) == 1
    pkt = decode(out[0])
    assert isinstance(pkt, ControlPacket)
    assert (pkt.sensor_epoch, pkt.k) == (2, 1)
    assert station.sensor_epoch == 2 and station.stats.resyncs == 1
    assert station.stats.superseded == 3
    # Every measurement accepted by the decoder is handled or superseded, once.
    assert station.decoder.accepted == station.stats.received + station.stats.superseded


def test_within_one_boot_the_highest_sample_is_the_newest(station):
    batch = [_m(k, 1, k) for k in (47, 52, 44, 49)]
    out = answer_batch(station, [(d, 10**9 + i) for i, d in enumerate(batch)])
    assert [decode(d).k for d in out] == [52]
    assert station.stats.superseded == 3


def test_a_backlog_of_nothing_decodable_answers_nothing(station):
    before = station.stats.received
    assert answer_batch(station, [(b"junk", 1), (b"\x00", 2)]) == []
    assert station.stats.received == before and station.stats.superseded == 0
