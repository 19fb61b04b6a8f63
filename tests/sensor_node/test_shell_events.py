"""The sensor shell reads the node through its contract only (sensor_node/shell.py): the
events of a datagram are pulled when it is handed to the node, with the time the shell
read it (``sensor_receipts.csv``'s ``read_ns``), and traced with the slot's, in the order
the node made them; slots and watchdog changes are counted from the events."""

from __future__ import annotations

import argparse
import csv
import time

import numpy as np

from common.events import (
    ControlReceived,
    MeasurementSent,
    Refused,
    RoundTrip,
    SampleTaken,
    SlotPlayed,
)
from common.wire import ControlPacket, encode
from sensor_node.node import SensorNode
from sensor_node.shell import SensorProcess, add_arguments
from tests.cores import SinkLog
from wsn_io.files import CsvStream


def test_a_control_packet_is_traced_with_the_time_the_shell_read_it(tmp_path):
    p = argparse.ArgumentParser()
    add_arguments(p)
    proc = SensorProcess(p.parse_args(["--insecure", "--out", str(tmp_path)]))
    node = proc.node = SensorNode(proc.system, 1)
    proc.sink = SinkLog()
    proc._csv, proc._sends_csv = {}, None
    proc._receipts_csv = CsvStream(tmp_path / "r.csv", ["t_ns", "k", "seq", "read_ns"])
    T = node.T_ns
    # Slot 0 as the shell runs it: act, sample, the measurement pulled, advance.
    node.act(0)
    node.sample(0)
    assert [dest for _, dest in node.datagrams_to_send(0)] == ["base"]
    node.advance()
    proc._consume()
    # Slot 1: the answer to sample 0 arrives (kernel stamp T - 5), then junk.
    pkt = ControlPacket.from_array("ugv1", 4, 0, 0, np.ones((node.L, 2)), node.N)
    before = time.monotonic_ns()
    proc._receive(encode(pkt), T - 5)
    after = time.monotonic_ns()
    proc._receive(b"junk", T - 4)
    node.act(T)
    node.sample(T)
    node.advance()
    proc._consume()
    proc._receipts_csv.close()
    kinds = [type(e) for e in proc.sink.events]
    assert kinds == [SlotPlayed, SampleTaken, MeasurementSent, ControlReceived, RoundTrip,
                     Refused, SlotPlayed]
    assert node.next_event() is None and proc.slots == 2
    with open(tmp_path / "r.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert (int(row["t_ns"]), int(row["k"]), int(row["seq"])) == (T - 5, 0, 4)
    assert before <= int(row["read_ns"]) <= after
