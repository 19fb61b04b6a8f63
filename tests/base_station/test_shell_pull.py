"""The base shell drives the station through its contract (base_station/shell.py): a
backlog goes in as one batch, and the one answer the station has to send is pulled and
sent at once; the step is traced from the events after it."""

from __future__ import annotations

import argparse

from base_station.shell import BaseProcess, add_arguments
from common.events import StationStep
from common.wire import ControlPacket, Measurement, decode, encode
from tests.cores import SinkLog


class _Transport:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)


def test_a_backlog_is_answered_once_and_the_answer_is_sent():
    p = argparse.ArgumentParser()
    add_arguments(p)
    proc = BaseProcess(p.parse_args(["--insecure"]))
    proc.sink = SinkLog()
    P = proc.system.N * proc.system.T_ns
    batch = [(encode(Measurement("ugv1", k, k, k * P, (0.0, 0.0))), k * P + 10) for k in range(3)]
    tr = _Transport()
    proc.handle_batch(batch, tr, None)
    (out,) = tr.sent
    pkt = decode(out)
    assert isinstance(pkt, ControlPacket) and pkt.k == 2
    assert proc.sizes["sent"] == {len(out): 1} and proc.sizes["received"].total() == 3
    assert [e.k for e in proc.sink.events if isinstance(e, StationStep)] == [2]
    assert proc.station.datagrams_to_send(10**15) == []  # nothing left behind
