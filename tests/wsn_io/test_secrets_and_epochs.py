"""Key files (one strict format; non-regular and world-readable files refused) and boot
epochs that only go forward whatever the clock does (issue 16)."""

from __future__ import annotations

import argparse
import os
import threading

import pytest

from base_station.station import BaseStation
from common.auth import MIN_KEY_LEN
from sensor_node.node import SensorNode
from tests.base_station.test_station import _system
from tests.cores import Tap
from wsn_io.files import next_boot_epoch
from wsn_io.keyfiles import add_key_arguments, key_from_args, read_key_file, write_secret

HEX = bytes(range(1, 33)).hex()


def _file(tmp_path, content: bytes, mode: int = 0o600):
    f = tmp_path / "auth.key"
    f.write_bytes(content)
    f.chmod(mode)
    return f


def test_what_keygen_writes_is_read_back(tmp_path):
    f = tmp_path / "k"
    write_secret(f)
    assert len(read_key_file(f)) == 32


@pytest.mark.parametrize(
    "content, message",
    [
        (b"passwordpassword" * 2, "not a hex key"),
        (bytes(32), "not a hex key"),
        (HEX[:7].encode() + b"x" + HEX[8:].encode(), "'x' at offset 7"),
        (HEX[:20].encode() + b" " + HEX[20:].encode(), "whitespace at offset 20"),
        (HEX.encode()[:62], "too short"),
    ],
)
def test_a_key_file_in_any_other_format_is_refused_with_its_reason(tmp_path, content, message):
    with pytest.raises(ValueError, match=message) as e:
        read_key_file(_file(tmp_path, content))
    assert "auth.key" in str(e.value)


def test_raw_bytes_only_behind_the_flag(tmp_path):
    raw = os.urandom(32) + b"\xff"
    f = _file(tmp_path, raw)
    with pytest.raises(ValueError, match="not a hex key"):
        read_key_file(f)
    assert read_key_file(f, raw=True) == raw
    p = argparse.ArgumentParser()
    add_key_arguments(p)
    assert key_from_args(p.parse_args(["--key-file", str(f), "--raw-key"]), "t") == raw
    with pytest.raises(ValueError, match="raw key too short"):
        read_key_file(_file(tmp_path, raw[: MIN_KEY_LEN - 1]), raw=True)


def test_a_world_readable_key_is_refused_unless_allowed(tmp_path, capsys):
    f = _file(tmp_path, HEX.encode() + b"\n", 0o644)
    with pytest.raises(ValueError, match="readable by everyone.*--allow-readable-key"):
        read_key_file(f)
    assert read_key_file(f, allow_readable=True) == bytes(range(1, 33))
    assert "warning" in capsys.readouterr().err
    p = argparse.ArgumentParser()
    add_key_arguments(p)
    assert key_from_args(p.parse_args(["--key-file", str(f), "--allow-readable-key"]), "t")
    # Readable by the group only: used, with a warning.
    f.chmod(0o640)
    assert read_key_file(f) == bytes(range(1, 33))
    assert "readable by others" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["fifo", "directory", "device"])
def test_a_key_path_that_is_not_a_regular_file_is_refused_without_blocking(tmp_path, kind):
    # Before the fix a FIFO hung the process for ever (opened before it was checked).
    f = tmp_path / "auth.key"
    if kind == "fifo":
        os.mkfifo(f, 0o600)
    elif kind == "directory":
        f.mkdir()
    else:
        f = "/dev/zero"
    out: list[object] = []
    t = threading.Thread(target=lambda: out.append(_refusal(f)), daemon=True)
    t.start()
    t.join(10.0)
    assert not t.is_alive(), "reading the key file blocked"
    assert out and "is not a regular file" in str(out[0]), out


def _refusal(f) -> object:
    try:
        read_key_file(f)
    except ValueError as e:
        return e
    return None


# -- boot epochs ---------------------------------------------------------------------------


def test_boot_epochs_only_go_forward_when_the_clock_steps_back(tmp_path):
    f = tmp_path / "sensor_boot_epoch"
    t = 1_700_000_000 * 10**9
    e1 = next_boot_epoch(f, t)
    assert e1 == t
    e2 = next_boot_epoch(f, t - 3600 * 10**9)  # the clock stepped back an hour
    assert e2 == e1 + 1
    e3 = next_boot_epoch(f, t + 10**9)  # and forward again
    assert e3 == t + 10**9
    assert int(f.read_text()) == e3
    assert next_boot_epoch(None, 42) == 42


@pytest.mark.parametrize("content", [b"", b"x", b"-5", b"1e9", str(2**63).encode()])
def test_a_damaged_boot_epoch_file_is_a_clear_error(tmp_path, content):
    f = tmp_path / "base_boot_epoch"
    f.write_bytes(content)
    with pytest.raises(ValueError, match="boot epoch file"):
        next_boot_epoch(f, 10**18)


def test_a_fifo_as_epoch_file_is_refused(tmp_path):
    f = tmp_path / "e"
    os.mkfifo(f)
    with pytest.raises(ValueError, match="not a regular file"):
        next_boot_epoch(f, 1)


def test_a_process_restarted_after_a_clock_step_back_is_served_and_old_boots_are_not(tmp_path):
    # Before the fix a robot or a base station restarted after the clock stepped back took a
    # smaller epoch than its previous boot: all its datagrams were refused (as old_epoch at
    # the base, as replays at the robot).
    system = _system("e")
    key = bytes(range(1, 33))
    files = {p: tmp_path / p for p in ("sensor", "base")}
    t = 1_700_000_000 * 10**9
    base = Tap(BaseStation(system, epoch=next_boot_epoch(files["base"], t), key=key))
    node = Tap(SensorNode(system, 1, epoch=next_boot_epoch(files["sensor"], t), key=key))
    old_node = node
    for reboot in ("sensor", "base"):
        stepped = t - 600 * 10**9  # ten minutes back
        if reboot == "sensor":
            node = Tap(SensorNode(system, 1, epoch=next_boot_epoch(files["sensor"], stepped),
                                  key=key))
        else:
            base = Tap(BaseStation(system, epoch=next_boot_epoch(files["base"], stepped),
                                   key=key))
        for slot in range(40):
            now = slot * system.T_ns
            data = node.sample(now)
            node.actuate(now)
            if data is not None:
                for pkt in base.answer(data, now + 10**7):
                    node.receive_datagram(pkt, now + 2 * 10**7)
        assert base.stats.old_epoch == 0 and node.decoder.rejected["replay"] == 0, reboot
        assert node.buffer.newest_kp is not None and node.buffer.newest_kp >= 15, reboot
    # A datagram of the first boot of the robot is an old boot's: never acted on.
    assert old_node.sampling_slot
    stale = old_node.sample(old_node.get_timer())
    received = base.stats.received
    assert base.answer(stale, 10**9) == []
    assert base.refused()["replay"] == 1 and base.stats.received == received


def test_a_boot_epoch_is_on_disk_before_it_is_handed_out(tmp_path, monkeypatch):
    """A host crash right after a boot must not lose the epoch (the next boot would hand
    it out again if the clock stepped back): the file and its folder are fsynced."""
    import os

    synced: list[str] = []
    real = os.fsync

    def fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    f = tmp_path / "boot.epoch"
    next_boot_epoch(f, 1000)
    assert str(f.with_name(f.name + ".tmp")) in synced and str(tmp_path) in synced, synced
