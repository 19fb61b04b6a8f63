"""Authenticated datagrams as a user meets them: keys, refusals, mismatches, an attacker.

The wall-clock tests here are short (a few seconds) except the attack during a demo run
(about 25 s), which sends over 10,000 forged, untagged, tampered and replayed datagrams.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from common.auth import parse_key
from tests.ports import free_ports
from wsn_io.keyfiles import KEY_ENV, write_secret

ROOT = Path(__file__).resolve().parents[3]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != KEY_ENV}
    env.update(extra)
    return env


def _cli(*args: str, env: dict | None = None, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "wsn_ugv.app.cli", *args],
        capture_output=True, text=True, timeout=timeout, env=env or _env(), cwd=ROOT,
    )


@pytest.mark.live
def test_keygen_makes_a_private_key_and_never_overwrites_by_accident(tmp_path):
    f = tmp_path / "k" / "auth.key"
    r = _cli("keygen", str(f))
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(f.stat().st_mode) == 0o600
    key = parse_key(f.read_bytes())
    assert len(key) == 32 and f.read_text().strip() == key.hex()
    r = _cli("keygen", str(f))
    assert r.returncode == 1 and "exists" in r.stderr
    assert parse_key(f.read_bytes()) == key
    assert _cli("keygen", "--if-missing", str(f)).returncode == 0
    assert parse_key(f.read_bytes()) == key
    assert _cli("keygen", "--force", str(f)).returncode == 0
    assert parse_key(f.read_bytes()) != key
    assert stat.S_IMODE(f.stat().st_mode) == 0o600


@pytest.mark.live
@pytest.mark.parametrize("cmd", ["sensor", "base"])
def test_a_process_without_a_key_refuses_to_start_and_says_how_to_fix_it(cmd):
    port = free_ports(1)[0]
    r = _cli(cmd, "--listen", f"127.0.0.1:{port}", "--peer", "127.0.0.1:9")
    assert r.returncode == 2
    for hint in ("no key", "--key-file", KEY_ENV, "wsn-ugv keygen", "--insecure"):
        assert hint in r.stderr, r.stderr


@pytest.mark.parametrize(
    "content, message",
    [
        (b"00" * 16, "too short: 16 bytes"),
        (b"\x01" * 20, "not a hex key: 0x01 at offset 0"),
        (None, "cannot read key file"),
    ],
)
def test_an_unusable_key_file_is_a_clear_error(tmp_path, capsys, content, message):
    f = tmp_path / "key"
    if content is not None:
        f.write_bytes(content)
        f.chmod(0o600)
    # In the process (the exit code of a real process is the previous test's): the same
    # parsing and the same words, without three interpreter start-ups per case.
    for cmd in ("sensor", "base"):
        rc, err = _in_process(capsys, cmd, "--key-file", str(f), "--listen", "127.0.0.1:0",
                              "--peer", "127.0.0.1:9")
        assert rc == 2 and message in err and str(f) in err, err
    rc, _ = _in_process(capsys, "sensor", "--key-file", str(f), "--insecure")
    assert rc == 2


def _in_process(capsys, *argv: str) -> tuple[int, str]:
    """`wsn-ugv ARGV` in this process: its exit code and standard error."""
    from wsn_ugv.app.cli import main

    capsys.readouterr()
    try:
        rc = main(list(argv))
    except SystemExit as e:
        rc = e.code
    return rc, capsys.readouterr().err


def _pair(tmp_path: Path, sensor_key: list[str], base_key: list[str], env: dict | None = None):
    """A sensor node (3 s from its slot 0) and a base station wired directly (no proxy)."""
    ps, pb = free_ports(2)
    out = tmp_path / "run"
    base = subprocess.Popen(
        [sys.executable, "-m", "base_station", "--listen", f"127.0.0.1:{pb}", "--peer",
         f"127.0.0.1:{ps}", "--out", str(out), "--duration", "120", "--rerun", "off",
         *base_key],
        stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT,
    )
    head = []
    try:
        for line in base.stderr:
            head.append(line)
            if line.startswith("base: ready "):
                break
        sensor = subprocess.run(
            [sys.executable, "-m", "sensor_node", "--listen", f"127.0.0.1:{ps}", "--peer",
             f"127.0.0.1:{pb}", "--out", str(out), "--duration", "3", "--start-delay", "0.5",
             "--rerun", "off", *sensor_key],
            capture_output=True, text=True, env=env or _env(), cwd=ROOT, timeout=90,
        )
    finally:
        base.send_signal(signal.SIGTERM)
        _, base_err = base.communicate(timeout=60)
    return sensor.returncode, base.returncode, sensor.stderr, "".join(head) + base_err, out


@pytest.mark.wallclock
def test_the_key_in_an_environment_variable_works(tmp_path):
    key = tmp_path / "auth.key"
    write_secret(key)
    rs, rb, _, err, out = _pair(tmp_path, [], ["--key-file", str(key)],
                                env=_env(**{KEY_ENV: str(key)}))
    assert rs == rb == 0, err
    base = json.loads((out / "base_summary.json").read_text())
    sensor = json.loads((out / "sensor_summary.json").read_text())
    assert base["received"] >= 10 and sensor["control_received"] >= 10
    assert base["rejected"] == {} and sensor["rejected"] == {}
    assert base["auth"]["key_mismatch"] is False
    _check_counted_once(base, sensor)


@pytest.mark.wallclock
@pytest.mark.parametrize("case", ["another key", "no key on the base station"])
def test_a_key_mismatch_is_a_clear_error_not_a_silent_stall(tmp_path, case):
    ka, kb = tmp_path / "a.key", tmp_path / "b.key"
    write_secret(ka)
    write_secret(kb)
    base_key = ["--key-file", str(kb)] if case == "another key" else ["--insecure"]
    rs, rb, _, err, out = _pair(tmp_path, ["--key-file", str(ka)], base_key)
    assert rs == rb == 0
    base = json.loads((out / "base_summary.json").read_text())
    assert base["received"] == 0  # nothing was acted on
    assert base["auth"]["key_mismatch"] is True
    assert "auth.key_mismatch" in err
    if case == "another key":
        assert base["rejected"]["bad_mac"] >= 10
        assert "none of the first 10 datagrams" in err
    # And in the run's summary.json (wsn-ugv summarize, as after a manual run).
    r = _cli("summarize", str(out))
    assert r.returncode == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["auth"]["key_mismatch"] is True
    assert any("auth.key_mismatch" in f for f in s["failures"])


@pytest.mark.wallclock
def test_an_attacker_without_the_key_gets_nothing_acted_on_during_a_demo(tmp_path):
    """Issue 8, item 3: over 10,000 datagrams sent to the sensor node's and the base
    station's ports during a demo run: forged (valid msgpack, random tag), untagged,
    tampered (a bit flipped in a datagram captured on the proxy's forward path) and
    replayed (captured ones sent again 0.2 s or more later, also in bursts of 20). The run
    completes and each process counts exactly what was sent, reason by reason."""
    if os.geteuid() != 0:
        pytest.skip("capturing datagrams on lo needs CAP_NET_RAW")
    out = tmp_path / "run"
    port = 48260
    r = _cli("demo", "--scenario", "e", "--seed", "2", "--attack", "260", "--rerun", "off",
             "--port-base", str(port), "--out", str(out), timeout=200)
    s = json.loads((out / "summary.json").read_text())
    assert r.returncode == 0, r.stdout + r.stderr
    assert s["completed"] is True
    a = s["attack"]
    assert a["stop_reason"] == "path end"
    assert a["total"] >= 10_000, a
    assert a["send_errors"] == 0
    for victim in ("sensor", "base"):
        assert all(n > 0 for n in a["sent"][victim].values()), a["sent"]
        assert a["bursts"][victim] > 0
        # Exactly the datagrams sent, under their own reasons, and nothing else rejected.
        assert a["observed_rejected"][victim] == a["expected_rejected"][victim]
        assert s["rejected"]["by_reason"][victim] == {
            k: v for k, v in a["expected_rejected"][victim].items() if v
        }
    assert a["matched"] is True
    # Nothing of it was acted on: the sensor node played exactly the packets the proxy
    # delivered, the base station handled only genuine measurements.
    sensor = json.loads((out / "sensor_summary.json").read_text())
    base = json.loads((out / "base_summary.json").read_text())
    assert sensor["control_received"] == s["packets"]["ca"]["delivered"]
    assert base["auth"]["accepted"] <= s["packets"]["sc"]["delivered"]
    _check_counted_once(base, sensor)
    assert not s["auth"]["key_mismatch"]
    # The run's secrets are private to the user.
    for f in ("auth.key", "control.token"):
        assert stat.S_IMODE((out / f).stat().st_mode) == 0o600


def _check_counted_once(base: dict, sensor: dict) -> None:
    """Every datagram a process read is counted once, under one reason, however the processes
    were scheduled: accepted (MAC and decoder) or rejected by reason; at the base station an
    accepted measurement was handled or, read in one backlog behind a newer one, superseded
    (BaseStation.receive_batch), and at the sensor node every accepted packet is counted as
    received (then buffered or refused by reason)."""
    for name, p in (("base", base), ("sensor", sensor)):
        read = sum(p["datagram_bytes"]["received"].values())
        assert read == p["auth"]["accepted"] + sum(p["rejected"].values()), (name, p)
    assert base["auth"]["accepted"] == base["received"] + base["superseded"], base
    assert base["refused"]["superseded"] == base["superseded"]
    assert sensor["auth"]["accepted"] == sensor["control_received"], sensor


def _attack_report(sent: dict, rejected: dict, restarted=()) -> dict:
    """Attack.report on given counts (no capture, no thread: the bookkeeping alone)."""
    from types import SimpleNamespace

    from wsn_ugv.app.attack import Attack

    fake = SimpleNamespace(
        sent=sent, bursts={n: 0 for n in sent}, send_errors=0,
        capture=SimpleNamespace(count={}, filtered=""), started_at=0.0, stopped_at=1.0,
        stop_reason="path end",
    )
    fake.expected = lambda: Attack.expected(fake)
    return Attack.report(fake, rejected, restarted)


def test_a_victim_restarted_mid_attack_is_checked_on_its_last_boot_only():
    """`demo --attack R --fault kill:base@6,restart:base@9`: the restarted base station
    counts only its last boot's rejections and got nothing while it was down, so its check
    is 'no more than was sent' per reason; the other victim still matches exactly, and a
    genuine datagram rejected (one more than sent) still fails."""
    sent = {"sensor": {"forged": 5, "untagged": 4, "tampered": 3, "replay": 7},
            "base": {"forged": 6, "untagged": 2, "tampered": 1, "replay": 9}}
    exact = {"sensor": {"bad_mac": 8, "unauthenticated": 4, "replay": 7},
             "base": {"bad_mac": 7, "unauthenticated": 2, "replay": 9}}
    partial = {"sensor": exact["sensor"], "base": {"bad_mac": 3, "unauthenticated": 1,
                                                   "replay": 4}}
    assert _attack_report(sent, exact)["matched"] is True
    assert _attack_report(sent, partial)["matched"] is False
    r = _attack_report(sent, partial, restarted={"base", "netem"})
    assert r["matched"] is True and r["last_boot_only"] == ["base"]
    too_many = {**partial, "base": {**partial["base"], "replay": 10}}
    assert _attack_report(sent, too_many, restarted={"base"})["matched"] is False
    short = {**exact, "sensor": {**exact["sensor"], "bad_mac": 7}}
    assert _attack_report(sent, short, restarted={"base"})["matched"] is False
