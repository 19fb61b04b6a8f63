"""The wall-clock netem proxy, measured from the outside on loopback."""

import csv
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.stats

from common.limits import MAX_DATAGRAM
from netem.__main__ import main as netem_main
from netem.shell.ctl import main as ctl_main
from netem.shell.ctl import request
from netem.shell.probe import open_probe_socket, run_probe
from netem.shell.service import RATE_BUCKET_S
from netem.shell.trace import TRACE_HEADER
from wsn_io.sockets import enable_timestamps, kernel_time_ns, realtime_offset_ns

from .conftest import EARLY_NS, GROSS_MEDIAN_NS, MIN_SPUN_SHARE, ROOT, model_fates, run_ctl

# The link of section 2.1; with seed 1 the delays drawn for the datagrams of 2000 it keeps
# give KS p = 0.97 against eq. (2) (the seed's draws, the same on every run and host).
ETA, PHI, LOSS, SEED = 0.02, 0.01, 0.1, 1
N_FIDELITY, RATE_FIDELITY = 2000, 500


# The proxy runs with its defaults: SCHED_FIFO and mlockall where permitted, the release spin.
# What these tests assert holds under any load: every datagram counted once and traced
# once, each datagram's fate the seeded model's, nothing released before its time less the
# clipped advance, a clean exit; the timing itself only against gross failure
# (GROSS_MEDIAN_NS). How close to the model the host lets the proxy come is measured by the
# timing report (wsn-ugv selftest: wsn_ugv/app/selftest/proxy.py), never asserted here.


def hp(addr):
    return "{}:{}".format(*addr)


def _read_trace(path):
    with open(path, newline="") as f:
        header = f.readline().rstrip("\n")
        rows = list(csv.DictReader(f, fieldnames=header.split(",")))
    return header, rows


def _fidelity_run(netem_proxy, tmp_path):
    sock = open_probe_socket()
    trace, stats = tmp_path / "trace.csv", tmp_path / "stats.json"
    pp = netem_proxy(
        "--listen", "127.0.0.1:0", "--forward", hp(sock.getsockname()),
        "--eta", ETA, "--phi", PHI, "--loss", LOSS, "--seed", SEED,
        "--trace", trace, "--stats", stats,
    )
    res = run_probe(sock, pp.addr(), n=N_FIDELITY, rate_hz=RATE_FIDELITY, linger_s=1.0)
    sock.close()
    assert pp.stop(signal.SIGTERM) == 0, pp.stderr_tail
    return res, json.loads(stats.read_text()), trace, pp.stderr_tail


@pytest.mark.wallclock
def test_delay_fidelity_trace_and_sigterm(netem_proxy, tmp_path):
    """2000 datagrams at 500/s through eta=20 ms, phi=10 ms, p=0.1 (eqs. (2)-(4)): each
    datagram's fate is the seeded model's, to the ns; every datagram is counted once and
    traced once; the trace is flushed and closed by SIGTERM. The wall clock is guarded
    against gross failure only (the timing report measures it)."""
    n = N_FIDELITY
    dist = scipy.stats.expon(loc=ETA, scale=PHI)
    res, st, trace, stderr = _fidelity_run(netem_proxy, tmp_path)
    want_drop, want_delay = model_fates(n, seed=SEED, eta=ETA, phi=PHI, loss=LOSS)
    kept = ~want_drop

    # Counts: 4 MB socket buffers at 500/s, so the kernel dropped nothing and the link's
    # seq is the probe's; every loss is the model's, every other datagram came back once.
    assert st["kernel_rx_drops"] == {k: 0 for k in st["kernel_rx_drops"]}
    link = st["links"]["sc"]
    assert link["received"] == n and link["dropped"] == int(want_drop.sum()) == res.lost
    assert link["delivered"] == int(kept.sum()) and link["pending"] == 0
    assert st["pending_at_exit"] == 0 and st["refused"] == {}
    assert (res.received == kept).all()
    assert res.duplicates == 0 and res.foreign == 0
    # Arrivals are the kernel's receive timestamps: each before the proxy read it.
    assert st["read_lag_us"]["n"] == n and st["read_lag_us"]["min"] > 0
    assert "added error us" in stderr

    # Trace: exact header, one row per datagram, each datagram's row the model's decision.
    header, rows = _read_trace(trace)
    assert header == TRACE_HEADER == ("direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate,"
                                      "queue_ns,drop_reason")
    assert sorted(int(r["seq"]) for r in rows) == list(range(n))
    assert all(r["direction"] == "sc" and r["duplicate"] == "0" for r in rows)
    dropped = [r for r in rows if r["dropped"] == "1"]
    assert sorted(int(r["seq"]) for r in dropped) == np.flatnonzero(want_drop).tolist()
    assert all(r["t_out_ns"] == "" and r["delay_ns"] == "" for r in dropped)
    sent = sorted((r for r in rows if r["dropped"] == "0"), key=lambda r: int(r["seq"]))
    t_in = np.array([int(r["t_in_ns"]) for r in sent])
    t_out = np.array([int(r["t_out_ns"]) for r in sent])
    delay = np.array([int(r["delay_ns"]) for r in sent])
    # The sampled delay of datagram k is the model's k-th draw, to the ns.
    assert (delay == want_delay[kept]).all()
    # The draws themselves are eq. (2)'s (seeded: the same data on every run).
    assert scipy.stats.kstest(delay / 1e9, dist.cdf).pvalue >= 0.01
    assert abs(delay.mean() / 1e9 - dist.mean()) / dist.mean() <= 0.03

    # The statistics' added error is the trace's, sample for sample: the same figure.
    added = t_out - t_in - delay
    e = st["added_error_us"]
    assert e["n"] == len(sent)
    assert np.percentile(added, 50) == pytest.approx(e["p50"] * 1e3, abs=1.0)
    assert e["max"] * 1e3 == pytest.approx(added.max(), abs=1.0)
    host_p99 = st["host"]["timer_wake_us"]["p99"]
    assert st["host"]["timer_wake_us"]["n"] > 0
    assert st["added_error_over_host_p99"] == pytest.approx(e["p99"] / host_p99)
    # Never early beyond the clipped advance: the proxy's own clock, and the probe's (which
    # stamps its send before the kernel stamps the proxy's arrival; 0.1 ms for the two
    # realtime-to-monotonic conversions).
    assert max(st["advance_us"].values()) * 1e3 <= EARLY_NS
    assert added.min() >= -EARLY_NS
    measured = res.recv_ns[kept] - res.send_ns[kept]
    assert (measured >= delay - EARLY_NS - 100_000).all()

    # Gross guards only: centred by the learnt advance, released from the spin.
    assert abs(e["p50"]) * 1e3 < GROSS_MEDIAN_NS
    assert np.median(measured - delay) < GROSS_MEDIAN_NS
    assert st["release_spin_us"] > 0 and st["spun"] >= MIN_SPUN_SHARE * len(sent), st["spun"]


@pytest.mark.wallclock
def test_live_reconfiguration_control_and_shutdown(netem_proxy, tmp_path):
    sock = open_probe_socket()
    trace, stats = tmp_path / "trace.csv", tmp_path / "stats.json"
    pp = netem_proxy(
        "--listen", ":0", "--forward", hp(sock.getsockname()), "--eta", 0.005,
        "--phi", 0, "--loss", 0, "--seed", 3, "--control", "127.0.0.1:0",
        "--trace", trace, "--stats", stats,
    )
    before = run_probe(sock, pp.addr(), n=100, rate_hz=500, linger_s=0.5)
    assert before.lost == 0
    # phi = 0: each delay is eta exactly; nothing leaves earlier than that less the clipped
    # advance; the median's excess only against gross failure (the timing report's figure).
    early_s = (EARLY_NS + 100_000) / 1e9
    assert before.delays_s.min() >= 0.005 - early_s
    assert np.median(before.delays_s) - 0.005 < GROSS_MEDIAN_NS / 1e9

    ctl = hp(pp.control)
    r = run_ctl("--control", ctl, "--direction", "sc", "--eta", 0.04, "--loss", 0.5)
    assert r.returncode == 0, r.stderr
    reply = json.loads(r.stdout)
    assert reply["ok"] and reply["from_seq"] == {"sc": 100}
    assert reply["config"]["sc"]["eta"] == 0.04 and reply["config"]["sc"]["loss"] == 0.5

    after = run_probe(sock, pp.addr(), n=400, rate_hz=500, linger_s=0.5)
    lo, hi = scipy.stats.binom.interval(0.99, 400, 0.5)
    assert lo <= after.lost <= hi
    # From the next datagram (seq 100) on, the new p on the same uniforms: the model's
    # decisions exactly, as if p had been 0.5 from the start.
    want_drop, _ = model_fates(500, seed=3, loss=0.5)
    assert (after.received == ~want_drop[100:]).all()
    assert after.delays_s.min() >= 0.04 - early_s
    assert np.median(after.delays_s) - 0.04 < GROSS_MEDIAN_NS / 1e9

    # Written continuously: the rows are in the file while the proxy still runs; each
    # datagram's delay is the one configured when it arrived.
    rows = _read_trace(trace)[1]
    assert len(rows) == 500
    by_seq = {int(r["seq"]): r for r in rows}
    assert [by_seq[k]["delay_ns"] for k in range(100)] == ["5000000"] * 100
    assert [k for k in range(100, 500) if by_seq[k]["dropped"] == "1"] == \
        (np.flatnonzero(want_drop[100:]) + 100).tolist()
    assert {by_seq[k]["delay_ns"] for k in range(100, 500) if by_seq[k]["dropped"] == "0"} \
        == {"40000000"}

    # Stats over the control endpoint, via netem-ctl and directly.
    r = run_ctl("--control", ctl, "--stats")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)["stats"]["links"]["sc"]
    assert s["received"] == 500 and s["dropped"] == after.lost
    # Bad requests get an error reply and change nothing.
    ctl_addr = pp.control
    for bad in ({"cmd": "set", "eta": -1}, {"cmd": "set", "loss": 1.0},
                {"cmd": "set", "direction": "xx", "loss": 0.1}, {"cmd": "nope"}, [1, 2],
                {"cmd": "set", "cap": 0.01}, {"cmd": "set", "eta": "0.1"},
                {"cmd": "set", "bogus": 1}):
        rep = request(ctl_addr, bad)
        assert rep["ok"] is False and rep["error"], bad
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
        c.settimeout(2)
        c.sendto(b"\xff{not json", ctl_addr)
        assert json.loads(c.recv(65535))["ok"] is False
    cfg = request(ctl_addr, {"cmd": "config"})["config"]["sc"]
    assert (cfg["eta"], cfg["phi"], cfg["loss"], cfg["cap"]) == (0.04, 0.0, 0.5, None)
    r = run_ctl("--control", ctl, "--loss", 1.5)
    assert r.returncode == 2 and "loss probability must be in [0, 1)" in r.stderr

    # Never crash on odd datagrams: empty and maximal ones are forwarded as they are; a
    # longer one (up to the largest UDP payload) is dropped and counted, never truncated.
    assert request(ctl_addr, {"cmd": "set", "eta": 0, "phi": 0, "loss": 0})["ok"]
    sock.setblocking(True)
    sock.settimeout(5)
    for payload in (b"", b"x" * MAX_DATAGRAM):
        sock.sendto(payload, pp.addr())
        assert sock.recv(65535) == payload
    for size in (MAX_DATAGRAM + 1, 65507):
        sock.sendto(b"y" * size, pp.addr())
    sock.sendto(b"after", pp.addr())
    assert sock.recv(65535) == b"after"
    s = request(ctl_addr, {"cmd": "stats"})["stats"]["links"]["sc"]
    assert s["oversize"] == 2 and s["received"] == 503

    # Sparse arrivals, 50 ms apart through 5 ms: each release waits for its own timer, not
    # for the next arrival's read (a timer armed late hides behind a dense stream).
    assert request(ctl_addr, {"cmd": "set", "eta": 0.005})["ok"]
    sock.setblocking(False)
    sparse = run_probe(sock, pp.addr(), n=10, rate_hz=20, linger_s=0.3)
    assert sparse.lost == 0
    assert sparse.delays_s.min() >= 0.005 - early_s
    assert np.median(sparse.delays_s) - 0.005 < GROSS_MEDIAN_NS / 1e9

    # Pending datagrams at shutdown: SIGINT exits 0 at once and traces them as unsent.
    assert request(ctl_addr, {"cmd": "set", "eta": 30})["ok"]
    for i in range(5):
        sock.sendto(b"late%d" % i, pp.addr())
    time.sleep(0.2)
    t0 = time.monotonic()
    assert pp.stop(signal.SIGINT) == 0
    assert time.monotonic() - t0 < 10
    sock.close()
    header, rows = _read_trace(trace)
    assert header == TRACE_HEADER and len(rows) == 518
    pending = [r for r in rows if r["t_out_ns"] == "" and r["dropped"] == "0"]
    assert len(pending) == 5 and all(r["delay_ns"] == "30000000000" for r in pending)
    st = json.loads(stats.read_text())
    assert st["pending_at_exit"] == 5 and st["links"]["sc"]["received"] == 518
    assert st["links"]["sc"]["oversize"] == 2


@pytest.mark.wallclock
def test_two_direction_mode(netem_proxy, tmp_path):
    sensor, base = open_probe_socket(), open_probe_socket()
    trace, stats = tmp_path / "t.csv", tmp_path / "s.json"
    pp = netem_proxy(
        "--sensor-side", "127.0.0.1:0", "--base-side", "127.0.0.1:0",
        "--sensor", hp(sensor.getsockname()), "--base", hp(base.getsockname()),
        "--sc-eta", 0.002, "--ca-eta", 0.012, "--phi", 0.001, "--ca-loss", 0.3, "--seed", 5,
        "--trace", trace, "--stats", stats,
    )
    # The sensor sends to the sensor side; the proxy forwards from the base side to base.
    sensor_side, base_side = pp.addr("sc", "in"), pp.addr("ca", "in")
    assert pp.addr("sc", "out") == base_side and pp.addr("ca", "out") == sensor_side
    sc = _relay(sensor, base, sensor_side, 100)
    ca = _relay(base, sensor, base_side, 100)
    assert pp.stop() == 0
    sensor.close()
    base.close()
    rows = _read_trace(trace)[1]
    assert {r["direction"] for r in rows} == {"sc", "ca"} and len(rows) == 200
    st = json.loads(stats.read_text())
    assert sum(st["kernel_rx_drops"].values()) == 0
    # Each direction on its own stream (sc 0, ca 1) with its own model: datagram k's fate
    # is the model's k-th decision, and exactly the datagrams it kept came back.
    for d, got, eta, loss in (("sc", sc, 0.002, 0.0), ("ca", ca, 0.012, 0.3)):
        want_drop, want_delay = model_fates(100, seed=5, direction=d, eta=eta, phi=0.001,
                                            loss=loss)
        mine = {int(r["seq"]): r for r in rows if r["direction"] == d}
        assert sorted(mine) == list(range(100))
        assert [mine[k]["dropped"] == "1" for k in range(100)] == want_drop.tolist()
        assert [int(mine[k]["delay_ns"]) for k in range(100) if not want_drop[k]] == \
            want_delay[~want_drop].tolist()
        assert (got.received == ~want_drop).all() and got.duplicates == 0
        ls = st["links"][d]
        assert (ls["received"], ls["dropped"]) == (100, int(want_drop.sum()))
        measured = got.recv_ns[~want_drop] - got.send_ns[~want_drop]
        # Never before its delay less the clipped advance; late only against gross failure.
        assert (measured >= want_delay[~want_drop] - EARLY_NS - 100_000).all()
        assert np.median(measured - want_delay[~want_drop]) < GROSS_MEDIAN_NS
    assert want_drop.sum() > 10  # ca's loss is there to be seen


def _relay(src, dst, proxy_addr, n):
    """Send n numbered datagrams from src via the proxy, every 2 ms; dst's arrivals are the
    kernel's receive stamps (a receiving thread scheduled late does not move them)."""
    send_ns = np.full(n, -1, np.int64)
    recv_ns = np.full(n, -1, np.int64)
    dups = [0]
    enable_timestamps(dst)

    def receive():
        dst.settimeout(0.5)
        while True:
            try:
                data, anc, _, _ = dst.recvmsg(100, 64)
            except TimeoutError:
                return
            now = time.monotonic_ns()
            i = int.from_bytes(data[:8], "big")
            if recv_ns[i] >= 0:
                dups[0] += 1
            recv_ns[i] = kernel_time_ns(anc, now, realtime_offset_ns())

    rx = threading.Thread(target=receive)
    rx.start()
    for i in range(n):
        send_ns[i] = time.monotonic_ns()
        src.sendto(i.to_bytes(8, "big"), proxy_addr)
        time.sleep(0.002)
    rx.join()
    dst.setblocking(False)
    return SimpleNamespace(received=recv_ns >= 0, send_ns=send_ns, recv_ns=recv_ns,
                           duplicates=dups[0])


@pytest.mark.parametrize(
    "argv, message",
    [
        ([], "no mode given"),
        (["--listen", "1.2.3:9000", "--forward", ":9001"], "host must be an IPv4 address"),
        (["--listen", ":70000", "--forward", ":9001"], "port must be in 0..65535"),
        (["--listen", ":9000", "--forward", ":0"], "port must be in 1..65535"),
        (["--listen", ":9000", "--forward", ":x"], "port must be an integer"),
        (["--listen", ":9000"], "needs both --listen and --forward"),
        (["--listen", ":9000", "--forward", ":9000"], "would loop"),
        (["--listen", ":9000", "--forward", ":9001", "--loss", "1"], "in [0, 1)"),
        (["--listen", ":9000", "--forward", ":9001", "--eta", "-0.1"],
         "argument --eta: eta must be in [0, 3600] s"),
        (["--listen", ":9000", "--forward", ":9001", "--phi", "nan"],
         "argument --phi: phi must be in [0, 3600] s"),
        (["--listen", ":9000", "--forward", ":9001", "--eta", "0.2", "--cap", "0.1"],
         "cap must be greater than eta"),
        (["--listen", ":9000", "--forward", ":9001", "--seed", "-3"], "seed must be >= 0"),
        (["--listen", ":9000", "--forward", ":9001", "--sc-loss", "0.1"],
         "two-direction mode"),
        (["--listen", ":9000", "--forward", ":9001", "--sensor", ":9002"], "choose one mode"),
        (["--sensor-side", ":9000", "--base-side", ":9001"],
         "needs --sensor, --base"),
        (["--sensor-side", ":9000", "--base-side", ":9000", "--sensor", ":1", "--base", ":2"],
         "must be different sockets"),
        (["--listen", ":9000", "--forward", ":9001", "--timer", "epoll"], "invalid choice"),
        (["--listen", ":9000", "--forward", ":9001", "--direction", "a,b"], "direction name"),
        (["--listen", ":9000", "--forward", ":9001", "--timer-advance", "x"], "'auto' or"),
    ],
)
def test_bad_flags_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        netem_main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        ([], "--control"),
        (["--control", "127.0.0.1:0"], "port must be in 1..65535"),
        (["--control", ":9100", "--loss", "2"], "in [0, 1)"),
        (["--control", ":9100", "--cap", "-1"], "argument --cap: cap must be in (0, 3600] s"),
    ],
)
def test_ctl_bad_flags_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        ctl_main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.live
def test_bad_flags_exit_code_of_the_process():
    r = subprocess.run(
        [sys.executable, "-m", "netem", "--listen", ":9000", "--forward", ":9001", "--loss",
         "-1"], cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 2
    assert "usage:" in r.stderr and "loss probability must be in [0, 1)" in r.stderr


def test_ctl_timeout_is_an_error(capsys):
    # A bound socket that never answers.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        rc = ctl_main(["--control", hp(s.getsockname()), "--stats", "--timeout", "0.2"])
    assert rc == 1
    assert "no reply" in capsys.readouterr().err


def bucket_refusals(t_ns: np.ndarray, rate_hz: float, bucket_s: float) -> int:
    """How many of the datagrams sent at ``t_ns`` a token bucket of ``rate_hz`` holding
    ``bucket_s`` of tokens (full at the start) refuses: what --max-rate must refuse of
    what the sender really did, bursts after its own stalls included."""
    full = rate_hz * bucket_s
    tokens, t_prev, refused = full, None, 0
    for t in np.sort(t_ns):
        if t_prev is not None:
            tokens = min(tokens + (t - t_prev) * rate_hz / 1e9, full)
        t_prev = t
        if tokens < 1.0:
            refused += 1
        else:
            tokens -= 1.0
    return refused


def test_bucket_refusals_counts_a_bucket():
    steady = np.arange(2000) * 500_000  # 2000/s for 1 s
    assert bucket_refusals(steady, 500, 0.05) == pytest.approx(2000 - 25 - 500, abs=2)
    burst = np.concatenate([steady[:1000], np.full(1000, steady[999])])  # half at once
    assert bucket_refusals(burst, 500, 0.05) > bucket_refusals(steady, 500, 0.05)


@pytest.mark.wallclock
def test_max_rate_refuses_the_excess_and_counts_it(netem_proxy, tmp_path):
    """--max-rate 500 against 2000 datagrams/s: the excess refused (a 50 ms bucket of
    tolerance), counted as 'refused', neither traced nor relayed; every datagram counted
    once. The arrivals the proxy accepted never exceed the bucket over any interval of its
    own arrival stamps (what a token bucket guarantees however the sender was scheduled);
    how many it refuses depends on how evenly the host let the sender send, so that count
    is checked against the bucket over the probe's send times only grossly (the bucket's
    logic itself belongs under a fake clock)."""
    n, rate = 2000, 500
    sock = open_probe_socket()
    trace, stats = tmp_path / "trace.csv", tmp_path / "stats.json"
    pp = netem_proxy("--listen", ":0", "--forward", hp(sock.getsockname()), "--eta", 0.005,
                     "--seed", 2, "--max-rate", rate, "--trace", trace, "--stats", stats)
    res = run_probe(sock, pp.addr(), n=n, rate_hz=2000, linger_s=0.5)
    sock.close()
    assert pp.stop() == 0
    st = json.loads(stats.read_text())
    refused = st["refused"]["sc"]
    want = bucket_refusals(res.send_ns[res.send_ns >= 0], rate, RATE_BUCKET_S)
    print(f"refused {refused}, the bucket over the measured send times {want}, "
          f"sent over {(res.send_ns.max() - res.send_ns.min()) / 1e6:.0f} ms")
    assert st["max_rate_hz"] == rate
    link = st["links"]["sc"]
    kdrops = sum(st["kernel_rx_drops"].values())
    assert link["received"] + refused + kdrops == n and link["dropped"] == 0
    assert res.received.sum() == link["delivered"] == link["received"]
    rows = _read_trace(trace)[1]
    assert len(rows) == link["received"]
    # The bucket's guarantee on the proxy's own arrival stamps: j - i + 1 accepted arrivals
    # within [t_i, t_j] need the full bucket plus what it refilled meanwhile.
    t = np.sort(np.array([int(r["t_in_ns"]) for r in rows], dtype=np.int64))
    span_s = (t[None, :] - t[:, None]) / 1e9
    count = np.arange(t.size)[None, :] - np.arange(t.size)[:, None] + 1
    upper = rate * RATE_BUCKET_S + rate * span_s + 1e-6
    assert ((count <= upper) | (count <= 0)).all()
    # Gross: a sender that ran evenly gives about 1475 refused; a bucket refilling 1000x too
    # fast refuses none, 1000x too slow nearly all.
    assert abs(refused - want) <= 0.1 * n, (refused, want, pp.stderr_tail)


@pytest.mark.wallclock
def test_a_rate_it_cannot_hold_is_refused_not_silently_drifted(netem_proxy, tmp_path):
    """A flood far beyond one core's worth: the proxy either holds it (datagrams read and
    released on time at the median) or says it cannot, on one line, and refuses the excess;
    never a run whose every delay drifts late with nothing said."""
    sock = open_probe_socket()
    stats = tmp_path / "stats.json"
    pp = netem_proxy("--listen", ":0", "--forward", hp(sock.getsockname()), "--eta", 0.01,
                     "--seed", 2, "--stats", stats)
    res = run_probe(sock, pp.addr(), n=60_000, rate_hz=40_000, linger_s=0.5)
    sock.close()
    assert pp.stop() == 0, pp.stderr_tail
    st = json.loads(stats.read_text())
    refused = sum(st["refused"].values())
    lines = [ln for ln in pp.stderr_tail.splitlines() if "cannot hold" in ln]
    print(f"refused {refused}, received {res.received.sum()}, read lag {st['read_lag_us']}, "
          f"added error {st['added_error_us']}, peak {st['peak_rate_hz']:.0f}/s, "
          f"{st['datagrams_per_cpu_s']:.0f} datagrams per CPU s; {lines}")
    held = st["read_lag_us"]["p50"] < 1000 and st["added_error_us"]["p50"] < 1000
    # Refusing says so, and every datagram is accounted for.
    assert not refused or lines
    assert st["links"]["sc"]["received"] + refused + sum(st["kernel_rx_drops"].values()) \
        == 60_000
    if lines:
        assert "refusing what exceeds" in lines[0] and st["max_rate_hz"] is not None
    elif not held:
        # Late without being saturated: something else held the proxy back (other work on
        # the two cores, the sender's bursts). That is said too, on one line, and counted.
        drift = [ln for ln in pp.stderr_tail.splitlines() if "is holding the proxy back" in ln]
        print(f"not held: {drift}, drift_windows {st['drift_windows']}, host p99 "
              f"{st['host']['timer_wake_us']['p99']} us")
        assert len(drift) == 1 and st["drift_windows"] >= 1, "drifted late without saying so"
