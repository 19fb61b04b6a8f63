"""The impairments through the wall-clock proxy: a recorded netem.csv replayed by a second
proxy, and each impairment changed live with netem-ctl.  The checks read the proxy's own
trace and statistics, not the wall clock, so a loaded machine cannot fail them."""

import csv
import json
import select
import struct

import pytest

from netem.shell.probe import open_probe_socket, run_probe

from .conftest import run_ctl


def hp(addr):
    return "{}:{}".format(*addr)


def _probe(sock, addr, n):
    """run_probe, then the late arrivals too (the copy of the last datagram may come after
    every original did, which ends run_probe), counted as duplicates."""
    res = run_probe(sock, addr, n=n, rate_hz=400, linger_s=0.3)
    while select.select([sock], [], [], 0.3)[0]:
        (seq,) = struct.unpack_from("!Q", sock.recv(65535))
        assert seq < n and res.recv_ns[seq] >= 0
        res.duplicates += 1
    return res


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _delays_by_seq(rows, first=0):
    """Delay of each original delivered (or pending) datagram, by seq, from ``first`` on."""
    return [int(r["delay_ns"]) for r in sorted(rows, key=lambda r: int(r["seq"]))
            if r["dropped"] == "0" and r["duplicate"] == "0" and int(r["seq"]) >= first]


@pytest.mark.wallclock
def test_replay_of_a_recorded_run_and_live_impairments(netem_proxy, tmp_path):
    sock = open_probe_socket()
    dest = hp(sock.getsockname())
    # 1. A run with delay, loss and duplication, recorded.
    a_csv = tmp_path / "a.csv"
    a = netem_proxy("--listen", ":0", "--forward", dest, "--eta", 0.002, "--phi", 0.004,
                    "--loss", 0.2, "--duplicate", 0.2, "--seed", 4, "--trace", a_csv)
    res = _probe(sock, a.addr(), 200)
    assert a.stop() == 0
    rows = _rows(a_csv)
    recorded = _delays_by_seq(rows)
    copies = sum(r["duplicate"] == "1" for r in rows)
    assert res.duplicates == copies > 10 and 120 < len(recorded) == 200 - res.lost
    L = len(recorded)

    # 2. Its delays replayed, in arrival order, by a second proxy without loss.
    b_csv, b_stats = tmp_path / "b.csv", tmp_path / "b.json"
    b = netem_proxy("--listen", ":0", "--forward", dest, "--delay-trace", a_csv, "--seed", 9,
                    "--control", "127.0.0.1:0", "--trace", b_csv, "--stats", b_stats)
    assert b.ready["links"]["sc"]["delay_trace"] == str(a_csv)
    assert _probe(sock, b.addr(), 150).lost == 0
    ctl = hp(b.control)

    def set_(*flags):
        r = run_ctl("--control", ctl, *flags)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)

    # 3. Live: duplicate everything; then burst loss p = r = 1 (every other one lost).
    assert set_("--duplicate", 1)["from_seq"] == {"sc": 150}
    res = _probe(sock, b.addr(), 10)
    assert res.lost == 0 and res.duplicates == 10
    cfg = set_("--gemodel", "1,1,1,0", "--duplicate", 0)["config"]["sc"]
    assert cfg["gemodel"] == [1.0, 1.0, 1.0, 0.0] and cfg["duplicate"] == 0.0
    res = _probe(sock, b.addr(), 10)
    assert res.received.tolist() == [True, False] * 5 and res.duplicates == 0
    # 4. Back to eq. (2), then the recorded delays sampled.
    set_("--gemodel", "none", "--delay-trace", "none", "--eta", 0.03)
    assert _probe(sock, b.addr(), 10).lost == 0
    sampled_from = set_("--delay-trace", a_csv, "--delay-trace-mode", "sample")["from_seq"]["sc"]
    assert sampled_from == 180
    assert _probe(sock, b.addr(), 60).lost == 0
    assert b.stop() == 0
    sock.close()

    # The replay, from the proxy's own trace: each delivered datagram took the next recorded
    # delay (a copy the one after its original), wrapping around at the end.
    rows = sorted(_rows(b_csv), key=lambda r: (int(r["seq"]), r["duplicate"]))
    expect, i = [], 0
    for r in rows:
        if r["dropped"] == "0" and int(r["seq"]) < 170:
            expect.append(recorded[i % L])
            i += 1
    assert [int(r["delay_ns"]) for r in rows if r["dropped"] == "0"][:len(expect)] == expect
    assert [int(r["seq"]) for r in rows if r["duplicate"] == "1"] == list(range(150, 160))
    assert [r["dropped"] for r in rows if 160 <= int(r["seq"]) < 170] == ["0", "1"] * 5
    assert {int(r["delay_ns"]) for r in rows if 170 <= int(r["seq"]) < 180} == {30_000_000}
    tail = _delays_by_seq(rows, first=sampled_from)
    assert len(tail) == 60 and set(tail) <= set(recorded) and len(set(tail)) > 20
    st = json.loads(b_stats.read_text())["links"]["sc"]
    assert (st["received"], st["duplicated"], st["burst_dropped"]) == (240, 10, 5)


@pytest.mark.wallclock
def test_the_rate_stage_through_the_proxy_and_live_with_netem_ctl(netem_proxy, tmp_path):
    """The proxy's --rate-kbit/--queue-packets are the virtual links' stage: its trace gives
    each datagram's queueing delay and tail drop, decided from the arrival times alone, and
    netem-ctl changes them live."""
    sock = open_probe_socket()
    trace = tmp_path / "r.csv"
    # 40 kbit/s: a probe datagram (~60 bytes) takes ~12 ms; the probe sends every 2.5 ms, so
    # the queue of 5 fills and the rest are tail-dropped.
    p = netem_proxy("--listen", ":0", "--forward", hp(sock.getsockname()), "--rate-kbit", 40,
                    "--queue-packets", 5, "--control", "127.0.0.1:0", "--trace", trace)
    assert (p.ready["links"]["sc"]["rate_kbit"], p.ready["links"]["sc"]["queue_packets"]) == (
        40.0, 5)
    res = _probe(sock, p.addr(), 60)
    r = run_ctl("--control", hp(p.control), "--rate-kbit", "none", "--queue-packets", "none")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["config"]["sc"]["rate_kbit"] is None
    after = _probe(sock, p.addr(), 20)
    assert p.stop() == 0
    rows = sorted(_rows(trace), key=lambda r: int(r["seq"]))
    first = rows[:60]
    drops = [r for r in first if r["dropped"] == "1"]
    assert drops and all(r["drop_reason"] == "queue" for r in drops)
    assert len(drops) == res.lost
    kept = [r for r in first if r["dropped"] == "0"]
    assert max(int(r["queue_ns"]) for r in kept) > 12_000_000
    # Rate off: no queue, nothing lost.
    assert after.lost == 0 and all(r["queue_ns"] == "0" for r in rows[60:])
