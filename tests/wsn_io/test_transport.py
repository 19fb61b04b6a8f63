"""wsn_io.transport: UDP and Zenoh datagram transports, on loopback only."""

import argparse
import asyncio
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.ports import mesh_ports
from wsn_io.transport import (
    DEFAULT_PORTS,
    KEY_PREFIX,
    UdpTransport,
    ZenohSettings,
    ZenohTransport,
    add_zenoh_arguments,
    make_transport,
    robot_keys,
    settings_from_args,
    validate_robot_id,
    zenoh_config,
)

ROOT = Path(__file__).resolve().parents[2]  # the project root, for the children




def new_threads(before):
    """Threads started since ``before`` (other tests may leave daemon threads, e.g. tqdm's)."""
    return [t for t in threading.enumerate() if t not in before]


async def wait_for(cond, timeout=5.0):
    t_end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t_end:
            raise TimeoutError("condition not met")
        await asyncio.sleep(0.002)


# -- keys, settings, flags (no network) ---------------------------------------------------------


def test_robot_keys():
    k = robot_keys("ugv1")
    assert k.measurement == f"{KEY_PREFIX}/ugv1/measurement" == "wsn/ugv/ugv1/measurement"
    assert k.control == "wsn/ugv/ugv1/control"
    assert k.raw_measurement == "wsn/ugv/ugv1/raw/measurement"
    assert k.raw_control == "wsn/ugv/ugv1/raw/control"
    for ok in ("r2", "UGV_7", "a.b-c", "x" * 64):
        assert validate_robot_id(ok) == ok


@pytest.mark.parametrize(
    "bad", ["", "*", "**", "ugv*", "$*", "a$b", "a/b", "/", "a#b", "a?b", "a b", " ugv1",
            "ugv1\n", "@x", "-x", ".", "x" * 65, "ü", None, 7],
)
def test_bad_robot_ids_rejected(bad):
    with pytest.raises(ValueError):
        validate_robot_id(bad)
    with pytest.raises(ValueError):
        robot_keys(bad)
    with pytest.raises(ValueError):
        ZenohTransport(bad, "sensor", ZenohSettings(listen=[], connect=[]))


def _cfg_json(settings):
    c = zenoh_config(settings)
    return {k: json.loads(c.get_json(k)) for k in ("mode", "listen", "connect", "scouting")}


@pytest.mark.parametrize("role", ["sensor", "base", "relay"])
@pytest.mark.parametrize("relay", [False, True])
def test_default_settings_loopback_only_no_multicast(role, relay):
    for s in (ZenohSettings(), ZenohSettings().resolve(role, relay=relay)):
        j = _cfg_json(s)
        assert j["mode"] == "peer"
        assert j["scouting"]["multicast"]["enabled"] is False
        endpoints = list(j["listen"]["endpoints"]) + list(j["connect"]["endpoints"])
        for e in endpoints:
            assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", e), e
    r = ZenohSettings().resolve(role, relay=relay)
    assert r.listen == [f"tcp/127.0.0.1:{DEFAULT_PORTS[role]}"]
    # Connections go one way only (later processes to earlier ones), never to oneself.
    assert r.listen[0] not in r.connect
    assert ZenohSettings().multicast_scouting is False


def test_zenoh_own_default_would_listen_everywhere():
    """Why zenoh_config always sets the listen endpoints: Zenoh's default is every interface."""
    import zenoh

    assert "[::]" in zenoh.Config().get_json("listen")
    assert "[::]" not in zenoh_config(ZenohSettings()).get_json("listen")


def test_default_mesh_connects():
    s = ZenohSettings()
    p = {r: f"tcp/127.0.0.1:{DEFAULT_PORTS[r]}" for r in DEFAULT_PORTS}
    assert s.resolve("sensor").connect == [p["base"]]
    assert s.resolve("base").connect == []
    assert s.resolve("sensor", relay=True).connect == [p["base"], p["relay"]]
    assert s.resolve("base", relay=True).connect == [p["relay"]]
    assert s.resolve("relay").connect == []


def test_client_mode_and_validation():
    c = ZenohSettings(mode="client").resolve("sensor")
    assert c.listen == [] and c.connect == ["tcp/127.0.0.1:7447"]
    assert _cfg_json(c)["mode"] == "client"
    with pytest.raises(ValueError):
        ZenohSettings(mode="client", listen=["tcp/127.0.0.1:1"])
    with pytest.raises(ValueError):
        ZenohSettings(mode="router")
    with pytest.raises(ValueError):
        ZenohSettings(listen="tcp/127.0.0.1:1")
    with pytest.raises(ValueError):
        ZenohSettings(connect=["127.0.0.1:7447"])
    with pytest.raises(ValueError):
        ZenohSettings().resolve("proxy")
    s = ZenohSettings.from_mapping({"mode": "peer", "ports": {"base": 5000}})
    assert s.resolve("base").listen == ["tcp/127.0.0.1:5000"]
    with pytest.raises(ValueError):
        ZenohSettings.from_mapping({"multicast": True})


def test_flags(tmp_path):
    p = argparse.ArgumentParser()
    p.add_argument("--transport", default="udp")
    add_zenoh_arguments(p, raw_flag=True)
    a = p.parse_args([])
    assert settings_from_args(a, "base") == ZenohSettings().resolve("base")
    a = p.parse_args(["--zenoh-listen", "tcp/127.0.0.1:6000", "--zenoh-listen",
                      "tcp/127.0.0.1:6001", "--zenoh-connect", "tcp/127.0.0.1:6002", "--zenoh-raw"])
    s = settings_from_args(a, "sensor")
    assert s.listen == ["tcp/127.0.0.1:6000", "tcp/127.0.0.1:6001"]
    assert s.connect == ["tcp/127.0.0.1:6002"]
    a = p.parse_args(["--zenoh-mode", "client", "--zenoh-connect", "tcp/10.0.0.1:7447"])
    s = settings_from_args(a, "sensor")
    assert (s.mode, s.listen, s.connect) == ("client", [], ["tcp/10.0.0.1:7447"])
    with pytest.raises(SystemExit):
        p.parse_args(["--zenoh-mode", "router"])
    with pytest.raises(SystemExit):
        p.parse_args(["--zenoh-listen", "not an endpoint"])
    # --zenoh-config: the file is the whole configuration.
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:6100"] },\n'
                 '  scouting: { multicast: { enabled: false } } }\n')
    a = p.parse_args(["--zenoh-config", str(f), "--zenoh-listen", "tcp/127.0.0.1:6000"])
    s = settings_from_args(a, "base")
    assert s.config_file == str(f)
    assert json.loads(zenoh_config(s).get_json("listen/endpoints")) == ["tcp/127.0.0.1:6100"]


# -- UDP -------------------------------------------------------------------------------------------


@pytest.mark.wallclock
def test_udp_round_trip_and_drain():
    async def main():
        loop = asyncio.get_running_loop()
        a = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", 9))
        b = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", int(a.local.rsplit(":", 1)[1])),
                         kernel_stamps=True)
        a.peer = ("127.0.0.1", int(b.local.rsplit(":", 1)[1]))
        got_a, got_b = [], []
        a.start(loop, lambda d, t: got_a.append((d, t)))
        b.start(loop, lambda d, t: got_b.append((d, t)))
        t0 = time.monotonic_ns()
        for i in range(20):
            assert a.send(b"a%d" % i) and b.send(b"b%d" % i)
        await wait_for(lambda: len(got_a) == 20 and len(got_b) == 20)
        assert [d for d, _ in got_b] == [b"a%d" % i for i in range(20)]
        assert [d for d, _ in got_a] == [b"b%d" % i for i in range(20)]
        ts = [t for _, t in got_b]
        assert ts == sorted(ts) and t0 <= ts[0] <= time.monotonic_ns()
        # drain(): with the loop blocked, the datagrams wait in the socket; drain takes them all
        # and the reader then has nothing more to deliver. Each has the kernel's receive time
        # (loopback receives within the send), not the time of the late read.
        sent_at = []
        for i in range(5):
            t_before = time.monotonic_ns()
            a.send(b"late%d" % i)
            sent_at.append((t_before, time.monotonic_ns()))
        time.sleep(0.05)
        t_read = time.monotonic_ns()
        drained = b.drain()
        assert [d for d, _ in drained] == [b"late%d" % i for i in range(5)]
        # (The stamp may come from the receive softirq after the send returns, later on a
        # loaded host, and the realtime-to-monotonic offset is read in user space: some us.)
        for (_, t), (t_before, _) in zip(drained, sent_at, strict=True):
            assert t_before - 50_000 <= t < t_read
        await asyncio.sleep(0.05)
        assert len(got_b) == 20
        assert a.stats == {"sent": 25, "received": 20, "send_errors": 0}
        assert b.stats["received"] == 25
        a.close()
        a.close()
        assert a.send(b"x") is False and a.stats["send_errors"] == 1
        b.close()

    asyncio.run(main())


def test_make_transport_udp():
    ns = argparse.Namespace(transport="udp", listen=("127.0.0.1", 0), peer=("127.0.0.1", 9))
    t = make_transport(ns, "sensor")
    assert isinstance(t, UdpTransport) and t.local.startswith("127.0.0.1:")
    t.close()


# -- Zenoh -----------------------------------------------------------------------------------------


def _own_inet_sockets():
    """(proto, local, remote) of this process's IPv4/IPv6 sockets, from /proc."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            link = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6", "raw", "raw6"):
        try:
            lines = Path(f"/proc/net/{proto}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[9] in inodes:
                out.append((proto, f[1], f[2]))
    return out


def _is_loopback(hexaddr):
    ip = hexaddr.split(":")[0]
    if len(ip) == 8:  # IPv4, little-endian hex: 127.x.x.x ends with 7F
        return ip.endswith("7F")
    return ip == "00000000000000000000000001000000"  # ::1


# Gross guards (s), over 10x beyond what the product reaches here under stress-ng --cpu 2:
# a sample's hop on loopback (a few ms there), the close of two sessions, a child process
# that opens, uses and closes two sessions (about 1.5 s there) until it exits.
GROSS_HOP_S = 1.0
GROSS_CLOSE_S = 10.0
GROSS_CHILD_S = 30.0
# A burst of 200 samples while the loop is blocked: one wake-up (a few under load).
GROSS_BURST_WAKEUPS = 50
# The Zenoh spin test tries at most this many spins, until one caught this many samples.
SPIN_TRIES = 100
SPIN_CATCHES = 3


@pytest.mark.wallclock
def test_zenoh_two_ends_both_ways_then_clean_close():
    before = set(threading.enumerate())
    ports = mesh_ports()

    async def main():
        loop = asyncio.get_running_loop()
        settings = ZenohSettings(ports=ports)
        base = ZenohTransport("t1", "base", settings)
        sensor = ZenohTransport("t1", "sensor", settings)
        assert sensor.settings.connect == [f"tcp/127.0.0.1:{ports['base']}"]
        info = sensor.info()
        assert info["pub"] == "wsn/ugv/t1/measurement" and info["sub"] == "wsn/ugv/t1/control"
        await wait_for(lambda: sensor.matched() and base.matched())
        assert base.peers() and sensor.peers()
        got_s, got_b = [], []
        sensor.start(loop, lambda d, t: got_s.append((d, t, threading.current_thread())))
        base.start(loop, lambda d, t: got_b.append((d, t, threading.current_thread())))
        sent_ns = []
        for i in range(50):
            sent_ns.append(time.monotonic_ns())
            assert sensor.send(b"m%03d" % i)
            assert base.send(b"c%03d" % i)
            await asyncio.sleep(0.002)
        await wait_for(lambda: len(got_s) == 50 and len(got_b) == 50)
        assert [d for d, _, _ in got_b] == [b"m%03d" % i for i in range(50)]
        assert [d for d, _, _ in got_s] == [b"c%03d" % i for i in range(50)]
        for got in (got_s, got_b):
            ts = [t for _, t, _ in got]
            assert ts == sorted(ts), "arrival times must be monotone"
            assert all(th is threading.main_thread() for _, _, th in got), "not on the loop"
        hops = [t - s for (_, t, _), s in zip(got_b, sent_ns, strict=True)]
        assert min(hops) > 0  # after the send
        # drain(): the loop is blocked, the samples queue; drain takes them (with the times
        # they arrived, before the drain) and on_datagram never sees them.
        t_send = time.monotonic_ns()
        for i in range(10):
            sensor.send(b"late%d" % i)
        time.sleep(0.1)
        t_drain = time.monotonic_ns()
        drained = base.drain()
        assert [d for d, _ in drained] == [b"late%d" % i for i in range(10)]
        assert all(t_send < t < t_drain for _, t in drained)
        await asyncio.sleep(0.05)
        assert len(got_b) == 50
        assert base.stats["received"] == 60 and sensor.stats["sent"] == 60
        assert sensor.stats["send_errors"] == 0
        # Only loopback TCP sockets: no UDP (multicast scouting), nothing on other interfaces.
        socks = _own_inet_sockets()
        assert socks, "expected zenoh's TCP sockets"
        for proto, local, remote in socks:
            assert proto == "tcp", (proto, local, remote)
            assert _is_loopback(local), local
            assert remote.startswith("00000000:") or _is_loopback(remote), remote
        assert new_threads(before), "zenoh's callback threads should be running"
        t = time.monotonic()
        sensor.close()
        base.close()
        sensor.close()  # idempotent
        close_s = time.monotonic() - t
        assert sensor.send(b"x") is False
        assert sensor.stats["send_errors"] == 1
        assert sensor.drain() == []
        return hops, close_s

    hops, close_s = asyncio.run(main())
    assert new_threads(before) == []
    print(f"hops ms p50 {sorted(hops)[len(hops) // 2] / 1e6:.3f} max {max(hops) / 1e6:.3f}, "
          f"close {close_s:.3f} s")
    assert max(hops) / 1e9 < GROSS_HOP_S
    assert close_s < GROSS_CLOSE_S


@pytest.mark.wallclock
def test_zenoh_raw_keys_bypass_receivers():
    """With raw=True the sensor publishes to .../raw/measurement: without a relay, the base
    station (subscribed to .../measurement) gets nothing."""
    ports = mesh_ports()

    async def main():
        loop = asyncio.get_running_loop()
        base = ZenohTransport("t2", "base", ZenohSettings(ports=ports))
        sensor = ZenohTransport("t2", "sensor", ZenohSettings(ports=ports), raw=True)
        assert sensor.pub_key == "wsn/ugv/t2/raw/measurement"
        got = []
        base.start(loop, lambda d, t: got.append(d))
        await wait_for(lambda: base.peers())
        await asyncio.sleep(0.1)
        assert not sensor.matched()
        for _ in range(5):
            sensor.send(b"x")
        await asyncio.sleep(0.1)
        sensor.close()
        base.close()
        assert got == []

    asyncio.run(main())


_CHILD = r"""
import asyncio, sys, threading, time
sys.path.insert(0, {root!r})
from wsn_io.transport import ZenohSettings, ZenohTransport
ports = {ports!r}
async def main():
    loop = asyncio.get_running_loop()
    b = ZenohTransport("c1", "base", ZenohSettings(ports=ports))
    s = ZenohTransport("c1", "sensor", ZenohSettings(ports=ports))
    got = []
    b.start(loop, lambda d, t: got.append(d))
    s.start(loop, lambda d, t: None)
    t_end = time.monotonic() + 5
    while not s.matched() and time.monotonic() < t_end:
        await asyncio.sleep(0.01)
    for i in range(20):
        s.send(b"x")
        await asyncio.sleep(0.005)
    await asyncio.sleep(0.1)
    if {close!r}:
        s.close()
        b.close()
    print("got", len(got), "threads", len(threading.enumerate()), flush=True)
asyncio.run(main())
"""


@pytest.mark.wallclock
@pytest.mark.parametrize("close", [True, False])
def test_subprocess_exits_promptly(close):
    """A process that opens sessions, sends and closes exits at once; one that forgets to
    close still exits (zenoh's callback threads are non-daemon: the shutdown hook closes)."""
    code = _CHILD.format(root=str(ROOT), ports=mesh_ports(), close=close)
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=2 * GROSS_CHILD_S)
    dt = time.monotonic() - t
    print(f"the child took {dt:.2f} s")
    assert r.returncode == 0, r.stderr
    assert "got 20" in r.stdout, r.stdout + r.stderr
    if close:
        assert "threads 1" in r.stdout
    assert dt < GROSS_CHILD_S


@pytest.mark.wallclock
@pytest.mark.skipif(shutil.which("strace") is None, reason="needs strace")
def test_no_traffic_off_loopback_strace(tmp_path):
    """Every socket zenoh binds, connects or sends to is 127.0.0.1 TCP; no UDP, no multicast."""
    code = _CHILD.format(root=str(ROOT), ports=mesh_ports(), close=True)
    log = tmp_path / "strace.txt"
    r = subprocess.run(
        ["strace", "-f", "-qq", "-e",
         "trace=socket,bind,connect,sendto,sendmsg,sendmmsg,setsockopt",
         "-o", str(log), sys.executable, "-c", code],
        capture_output=True, text=True, timeout=60,
    )
    if r.returncode != 0 and "ptrace" in r.stderr.lower():
        pytest.skip(f"strace not permitted here: {r.stderr.strip()[:200]}")
    assert r.returncode == 0, r.stderr
    assert "got 20" in r.stdout
    text = log.read_text()
    inet = [ln for ln in text.splitlines() if "AF_INET" in ln]
    assert inet, "expected some IPv4 sockets"
    for ln in inet:
        if "socket(" in ln:
            assert "SOCK_STREAM" in ln and "AF_INET6" not in ln, ln
        if "sin_addr=" in ln:
            assert 'inet_addr("127.0.0.1")' in ln, ln
    assert "224.0.0" not in text and "IP_ADD_MEMBERSHIP" not in text
    assert "SOCK_DGRAM" not in "".join(ln for ln in inet if "socket(AF_INET" in ln)


@pytest.mark.wallclock
def test_zenoh_queue_before_start_coalesced_wakeups_and_drain_after_spin():
    ports = mesh_ports()

    async def main():
        loop = asyncio.get_running_loop()
        base = ZenohTransport("t3", "base", ZenohSettings(ports=ports))
        sensor = ZenohTransport("t3", "sensor", ZenohSettings(ports=ports))
        try:
            await wait_for(lambda: sensor.matched())
            # Before start(): samples queue, as in a socket buffer, and start() delivers them.
            for i in range(5):
                sensor.send(b"early%d" % i)
            await asyncio.sleep(0.1)
            got = []
            wakeups = [0]
            deliver = base._deliver

            def counting_deliver():
                wakeups[0] += 1
                deliver()

            base._deliver = counting_deliver
            base.start(loop, lambda d, t: got.append(d))
            await wait_for(lambda: len(got) == 5)
            assert got == [b"early%d" % i for i in range(5)]
            # A burst while the loop is blocked costs one wake-up, not one per sample.
            wakeups[0] = 0
            for i in range(200):
                sensor.send(b"burst%d" % i)
            time.sleep(0.2)
            # Our publishers drop a sample that finds zenoh's tx queue full (real time over
            # completeness): under load a burst may lose some, never reorder or repeat one,
            # and every sample that reached the subscriber is delivered.
            await asyncio.sleep(0.3)
            await wait_for(lambda: len(got) == base.stats["received"])
            burst = [b"burst%d" % i for i in range(200)]
            assert got[5:] == [d for d in burst if d in set(got[5:])] and len(got) > 5
            print(f"the burst: {len(got) - 5} of 200 through")
            burst_wakeups = wakeups[0]
            # The sensor node's spin before an actuation: with the process's GIL switch
            # interval, zenoh's callback stamps a sample sent at the start of the spin while
            # the loop spins, and the spin's reads of the queue take it before the deadline.
            # How often it does is the host's (zenoh's threads must run in those 3 ms): the
            # share is a figure of the timing report; the test tries until the spin caught
            # SPIN_CATCHES samples (at most SPIN_TRIES tries) and checks what it took.
            from wsn_io.rtclock import DeadlineTimer, set_gil_switch_interval

            set_gil_switch_interval()
            timer = DeadlineTimer(loop, record=False)
            tries = []
            caught = 0
            for i in range(SPIN_TRIES):
                if caught >= SPIN_CATCHES:
                    break
                taken: list[tuple[bytes, int]] = []
                t0 = time.monotonic_ns()
                deadline = t0 + 3_000_000
                sensor.send(b"spin%d" % i)
                await timer.sleep_until(deadline, 3_000_000,
                                        lambda now, taken=taken: taken.extend(base.drain()))
                late = base.drain()  # stamped after the deadline: the next slot's
                tries.append((t0, deadline, taken, late))
                caught += b"spin%d" % i in {d for d, _ in taken}
                await asyncio.sleep(0.01)
            timer.close()
            await asyncio.sleep(0.1)
            await wait_for(lambda: sum(len(t) + len(lt) for *_, t, lt in tries)
                           + len(got) == base.stats["received"])
            n_burst = sum(1 for d in got if d.startswith(b"burst"))
            # drain() never waits for a sample that has not taken its arrival time: with
            # none in flight it returns at once; with one in flight it yields until queued.
            sleeps = []
            real_sleep = time.sleep
            try:
                time.sleep = lambda s: sleeps.append(s)
                assert base.drain() == []
                assert sleeps == []
                base._inflight += 1
                base.drain()
                assert len(sleeps) == base.drain_yields
            finally:
                base._inflight -= 1
                time.sleep = real_sleep
            return burst_wakeups, tries, got[5 + n_burst:]
        finally:
            sensor.close()
            base.close()

    burst_wakeups, tries, delivered = asyncio.run(main())
    # The burst costs one wake-up, or a few if the host held zenoh's thread back meanwhile
    # (a count of the report's kind); a wake-up per sample (200) fails this gross guard.
    print(f"the burst of 200 cost {burst_wakeups} wake-ups")
    assert 1 <= burst_wakeups <= GROSS_BURST_WAKEUPS
    caught = [i for i, (_, _, taken, _) in enumerate(tries)
              if b"spin%d" % i in {d for d, _ in taken}]
    # How many the spin caught is the host's (zenoh's threads must run in those 3 ms; a
    # flake-check round beside two other tiers and stress-ng had 0 of 100): the share is the
    # timing report's figure (selftest actuation, "zenoh spin reads"), not a guard here.
    print(f"the spin's reads took the sample in {len(caught)}/{len(tries)} of the tries")
    # Whatever the spin took was stamped before the deadline: its own sample after it was
    # sent, an earlier try's straggler (a fresh-clone run had one) whenever zenoh got to it.
    names = {b"spin%d" % j: j for j in range(len(tries))}
    for i, (a, deadline, taken, _) in enumerate(tries):
        for d, t in taken:
            assert t < deadline and (a < t if names[d] == i else names[d] < i), (i, d)
    # Every sample that reached the subscriber was taken once: in its spin, right after
    # it, or later through the loop (the wait above: as many as zenoh handed over).
    seen = [d for *_, taken, late in tries for d, _ in taken + late] + delivered
    assert len(seen) == len(set(seen)) and set(seen) <= set(names)


def test_udp_handler_failure_does_not_lose_the_rest_of_the_batch():
    import asyncio as _asyncio
    import socket as _socket

    from wsn_io.transport import UdpTransport

    async def main():
        loop = _asyncio.get_running_loop()
        tr = UdpTransport(("127.0.0.1", 0), ("127.0.0.1", 9))
        port = int(tr.local.rsplit(":", 1)[1])
        got = []

        def cb(data, t):
            if data == b"bad":
                raise RuntimeError("handler bug")
            got.append(data)

        s = _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM)
        for d in (b"bad", b"a", b"b"):
            s.sendto(d, ("127.0.0.1", port))
        s.close()
        tr.start(loop, cb)
        for _ in range(100):
            await _asyncio.sleep(0.01)
            if len(got) == 2:
                break
        tr.close()
        return got, tr.stats

    got, stats = asyncio.run(main())
    assert got == [b"a", b"b"]
    assert stats["callback_errors"] == 1


def test_the_receive_stamps_offset_survives_a_preemption_between_the_clock_reads(monkeypatch):
    """A kernel stamp (CLOCK_REALTIME) is moved onto CLOCK_MONOTONIC with an offset read in
    user space; a process preempted between its two clock reads must not shift the stamps
    of the batch by the time it was off the CPU (5 ms here: a packet that arrived before a
    deadline would be stamped after it and play one slot late)."""
    from wsn_io import sockets

    true_off = 1_700_000_000_000_000_000
    clock = {"t": 10_000_000_000, "preempt": True}
    reads = []

    def mono():
        clock["t"] += 100
        reads.append("m")
        return clock["t"]

    def real():
        clock["t"] += 100
        reads.append("r")
        r = clock["t"] + true_off
        if clock["preempt"]:
            clock["t"] += 5_000_000  # preempted right after the first realtime read
            clock["preempt"] = False
        return r

    monkeypatch.setattr(sockets.time, "monotonic_ns", mono)
    monkeypatch.setattr(sockets.time, "time_ns", real)
    off = sockets.realtime_offset_ns()
    assert abs(off - true_off) <= 200, off - true_off
    # Without a preemption, one bracketed read is enough.
    reads.clear()
    assert abs(sockets.realtime_offset_ns() - true_off) <= 200
    assert reads == ["m", "r", "m"]
