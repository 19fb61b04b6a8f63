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

from .conftest import ROOT, run_ctl

# With a fixed seed the sampled delays are fixed too (for seed 1 they alone give KS p = 0.97
# against eq. (2)), so what the test measures is the distortion the wall clock adds.
ETA, PHI, LOSS, SEED = 0.02, 0.01, 0.1, 1


# The proxy runs with its defaults: SCHED_FIFO and mlockall where permitted, the release spin.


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
        # The host probe's stall windows from 1 ms on: the KS is over the datagrams the host
        # did not hold back by a millisecond or more.
        "--stall-threshold-ms", 1,
        # Above the suite's other wall-clock processes (SCHED_FIFO 10 by default), as the
        # sensor's host test runs its node: at their priority the proxy waited behind them
        # and its probe, one level up, did not (a fresh-clone run: p99 193 us against a
        # bound of 177 us from a host p99 of 84.5 us).
        "--rt-priority", 20,
    )
    res = run_probe(sock, pp.addr(), n=2000, rate_hz=200, linger_s=1.0)
    sock.close()
    assert pp.stop(signal.SIGTERM) == 0, pp.stderr_tail
    return res, json.loads(stats.read_text()), trace, pp.stderr_tail


def host_p99_us(st):
    """The host probe's timer wake-up p99 of the same run (the host's own limit)."""
    host = st["host"]
    assert "error" not in host, host
    assert host["timer_wake_us"]["n"] > 0
    return host["timer_wake_us"]["p99"]


@pytest.mark.wallclock
def test_delay_fidelity_trace_and_sigterm(netem_proxy, tmp_path):
    """2000 datagrams at 200/s through eta=20 ms, phi=10 ms, p=0.1 (eqs. (2)-(3)).

    No retry: what the host does is measured in the same run (the host probe) and set apart,
    so a stall of the host can neither fail the test nor hide a fault of the proxy."""
    dist = scipy.stats.expon(loc=ETA, scale=PHI)
    res, st, trace, stderr = _fidelity_run(netem_proxy, tmp_path)
    windows = st["host"]["stalls"]["windows_ns"]
    ok = res.received
    # The measured delays of the datagrams whose send and release met no host stall (the
    # arrivals at both ends are the kernel's timestamps, which a stall does not move).
    due = np.full(ok.size, -1, dtype=np.int64)
    out = np.full(ok.size, -1, dtype=np.int64)
    for r in _read_trace(trace)[1]:
        if r["t_out_ns"]:
            due[int(r["seq"])] = int(r["t_in_ns"]) + int(r["delay_ns"])
            out[int(r["seq"])] = int(r["t_out_ns"])
    assert (due[ok] >= 0).all()
    clean = ok.copy()
    for a, b in windows:
        clean &= ~((np.minimum(due, out) <= b) & (out >= a))
        clean &= ~((res.send_ns >= a) & (res.send_ns <= b))
    d = (res.recv_ns[clean] - res.send_ns[clean]) / 1e9
    share = 1 - clean.sum() / ok.sum()
    ks = scipy.stats.kstest(d, dist.cdf)
    mean_err = abs(d.mean() - dist.mean()) / dist.mean()
    print(f"KS D={ks.statistic:.4f} p={ks.pvalue:.3f} over {d.size} datagrams ({share:.2%} in "
          f"host stalls), mean {d.mean() * 1e3:.3f} ms ({mean_err:.2%}), added error "
          f"{st['added_error_us']}, host {st['host']['timer_wake_us']} steal "
          f"{st['host']['steal_percent']}, ratio {st['added_error_over_host_p99']}")
    if share > 0.5:
        pytest.skip(f"host-limited run: {share:.0%} of the datagrams in host stalls")
    assert ks.pvalue >= 0.01
    assert mean_err <= 0.03

    # Loss: eqs. (3)-(4), within the binomial 99% interval; every loss is the model's.
    lo, hi = scipy.stats.binom.interval(0.99, 2000, LOSS)
    assert lo <= res.lost <= hi
    assert st["kernel_rx_drops"] == {k: 0 for k in st["kernel_rx_drops"]}
    link = st["links"]["sc"]
    assert link["received"] == 2000 and link["dropped"] == res.lost
    assert res.duplicates == 0 and res.foreign == 0

    # The proxy's own added error (actual - scheduled send) against the host's timer in the
    # same run: the host's stalls set apart, at most 1.5 times the host's p99 (+50 us for
    # the p99 of ~2000 values on each side).
    err = st["added_error_excl_host_stalls_us"]
    assert err["p99"] <= 1.5 * host_p99_us(st) + 50.0
    assert st["added_error_over_host_p99"] == pytest.approx(
        st["added_error_us"]["p99"] / host_p99_us(st))
    # Centred on zero by the learnt advance.
    assert abs(err["p50"]) <= 50.0
    # Arrivals are the kernel's receive timestamps: each before the proxy read it.
    assert st["read_lag_us"]["n"] == 2000 and st["read_lag_us"]["min"] > 0
    assert "added error us" in stderr

    # Trace: exact header, one row per datagram, flushed and closed by SIGTERM.
    header, rows = _read_trace(trace)
    assert header == TRACE_HEADER == "direction,seq,t_in_ns,t_out_ns,delay_ns,dropped,duplicate"
    assert sorted(int(r["seq"]) for r in rows) == list(range(2000))
    assert all(r["direction"] == "sc" for r in rows)
    dropped = [r for r in rows if r["dropped"] == "1"]
    assert len(dropped) == res.lost
    assert all(r["t_out_ns"] == "" and r["delay_ns"] == "" for r in dropped)
    sent = [r for r in rows if r["dropped"] == "0"]
    sampled = np.array([int(r["delay_ns"]) for r in sent]) / 1e9
    added = np.array([int(r["t_out_ns"]) - int(r["t_in_ns"]) - int(r["delay_ns"]) for r in sent])
    # The trace holds every send: the same figure as the whole run's, to the ns (``err`` sets
    # the sends in host stalls apart: a failed run here had 10 us between the two medians).
    assert np.percentile(added, 50) == pytest.approx(st["added_error_us"]["p50"] * 1e3, abs=1.0)
    assert scipy.stats.kstest(sampled, dist.cdf).pvalue >= 0.01
    # Seed-independent view of the proxy's distortion: measured vs sampled delays.
    assert scipy.stats.ks_2samp(d, sampled).pvalue >= 0.01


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
    assert np.median(before.delays_s) == pytest.approx(0.005, abs=0.002)

    ctl = hp(pp.control)
    r = run_ctl("--control", ctl, "--direction", "sc", "--eta", 0.04, "--loss", 0.5)
    assert r.returncode == 0, r.stderr
    reply = json.loads(r.stdout)
    assert reply["ok"] and reply["from_seq"] == {"sc": 100}
    assert reply["config"]["sc"]["eta"] == 0.04 and reply["config"]["sc"]["loss"] == 0.5

    after = run_probe(sock, pp.addr(), n=400, rate_hz=500, linger_s=0.5)
    lo, hi = scipy.stats.binom.interval(0.99, 400, 0.5)
    assert lo <= after.lost <= hi
    assert np.median(after.delays_s) == pytest.approx(0.04, abs=0.002)
    assert after.delays_s.min() > 0.035

    # Written continuously: the rows are in the file while the proxy still runs.
    assert len(_read_trace(trace)[1]) == 500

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
    assert header == TRACE_HEADER and len(rows) == 508
    pending = [r for r in rows if r["t_out_ns"] == "" and r["dropped"] == "0"]
    assert len(pending) == 5 and all(r["delay_ns"] == "30000000000" for r in pending)
    st = json.loads(stats.read_text())
    assert st["pending_at_exit"] == 5 and st["links"]["sc"]["received"] == 508
    assert st["links"]["sc"]["oversize"] == 2


@pytest.mark.wallclock
def test_two_direction_mode(netem_proxy, tmp_path):
    sensor, base = open_probe_socket(), open_probe_socket()
    trace = tmp_path / "t.csv"
    pp = netem_proxy(
        "--sensor-side", "127.0.0.1:0", "--base-side", "127.0.0.1:0",
        "--sensor", hp(sensor.getsockname()), "--base", hp(base.getsockname()),
        "--sc-eta", 0.002, "--ca-eta", 0.012, "--phi", 0.001, "--ca-loss", 0.3, "--seed", 5,
        "--trace", trace,
    )
    # The sensor sends to the sensor side; the proxy forwards from the base side to base.
    sensor_side, base_side = pp.addr("sc", "in"), pp.addr("ca", "in")
    assert pp.addr("sc", "out") == base_side and pp.addr("ca", "out") == sensor_side
    sc = _relay(sensor, base, sensor_side, 100)
    ca = _relay(base, sensor, base_side, 100)
    assert pp.stop() == 0
    assert sc.lost == 0 and 0.002 <= np.median(sc.delays_s) < 0.006
    assert 10 <= ca.lost <= 50 and 0.012 <= np.median(ca.delays_s) < 0.016
    rows = _read_trace(trace)[1]
    assert {r["direction"] for r in rows} == {"sc", "ca"} and len(rows) == 200


def _relay(src, dst, proxy_addr, n):
    """Send n numbered datagrams from src via the proxy; timestamp them as dst gets them."""
    send_ns = np.full(n, -1, np.int64)
    recv_ns = np.full(n, -1, np.int64)

    def receive():
        dst.settimeout(0.5)
        while True:
            try:
                data = dst.recv(100)
            except TimeoutError:
                return
            recv_ns[int.from_bytes(data[:8], "big")] = time.monotonic_ns()

    rx = threading.Thread(target=receive)
    rx.start()
    for i in range(n):
        send_ns[i] = time.monotonic_ns()
        src.sendto(i.to_bytes(8, "big"), proxy_addr)
        time.sleep(0.002)
    rx.join()
    ok = recv_ns >= 0
    return SimpleNamespace(lost=int((~ok).sum()), delays_s=(recv_ns[ok] - send_ns[ok]) / 1e9)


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
    """--max-rate 500 against 2000 datagrams/s: about three quarters refused (a 50 ms
    bucket of tolerance), counted as 'refused', neither traced nor relayed; the rest on
    time. How many exactly depends on how evenly the host let the sender send: the count
    is the bucket's over the measured send times (a sender stalled and catching up sends
    a burst). A fixed band of 1400-1560 failed once with 1606 refused, cause unknown; an
    even 2000/s gives about 1475."""
    sock = open_probe_socket()
    trace, stats = tmp_path / "trace.csv", tmp_path / "stats.json"
    pp = netem_proxy("--listen", ":0", "--forward", hp(sock.getsockname()), "--eta", 0.005,
                     "--seed", 2, "--max-rate", 500, "--trace", trace, "--stats", stats)
    res = run_probe(sock, pp.addr(), n=2000, rate_hz=2000, linger_s=0.5)
    sock.close()
    assert pp.stop() == 0
    st = json.loads(stats.read_text())
    refused = st["refused"]["sc"]
    want = bucket_refusals(res.send_ns[res.send_ns >= 0], 500, RATE_BUCKET_S)
    print(f"refused {refused}, the bucket over the measured send times {want}, "
          f"sent over {(res.send_ns.max() - res.send_ns.min()) / 1e6:.0f} ms")
    # The proxy stamps arrivals with the kernel's receive time, a few us after the send.
    assert abs(refused - want) <= 20, (refused, want, st["max_rate_hz"], pp.stderr_tail)
    link = st["links"]["sc"]
    assert link["received"] + refused == 2000 and link["dropped"] == 0
    assert res.received.sum() == link["delivered"] == link["received"]
    assert len(_read_trace(trace)[1]) == link["received"]
    assert st["max_rate_hz"] == 500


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
