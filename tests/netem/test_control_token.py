"""The netem control endpoint with a token: only whoever holds it reconfigures the network."""

from __future__ import annotations

import json
import signal
import sys
from types import SimpleNamespace

import pytest

from netem.shell.ctl import request
from wsn_io.keyfiles import authorize, control_token_for, write_secret

from .conftest import run_ctl


def hp(addr):
    return "{}:{}".format(*addr)


@pytest.mark.wallclock
def test_requests_without_the_token_are_refused_and_counted(netem_proxy, tmp_path):
    token, wrong = tmp_path / "control.token", tmp_path / "wrong.token"
    write_secret(token)
    write_secret(wrong)
    stats = tmp_path / "stats.json"
    pp = netem_proxy("--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9", "--eta", 0.01,
                     "--control", "127.0.0.1:0", "--control-token-file", token,
                     "--stats", stats)
    assert pp.ready["control"].startswith("127.0.0.1:")  # still loopback by default
    ctl = hp(pp.control)
    # No token, a wrong one, a raw request with a forged field: refused, nothing changed.
    r = run_ctl("--control", ctl, "--loss", 0.9)
    assert r.returncode == 1 and "unauthorized" in r.stderr
    r = run_ctl("--control", ctl, "--token-file", wrong, "--loss", 0.9)
    assert r.returncode == 1 and "unauthorized" in r.stderr
    reply = request(pp.control, {"cmd": "set", "loss": 0.9, "token": 12345})
    assert reply["ok"] is False
    # With the token: accepted (by flag and by environment variable).
    r = run_ctl("--control", ctl, "--token-file", token, "--loss", 0.25)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[0])["config"]["sc"]["loss"] == 0.25
    reply = request(pp.control, {"cmd": "stats"}, token=token.read_bytes().strip())
    assert reply["ok"] is True
    assert reply["stats"]["control_refused"] == 3
    assert pp.stop(signal.SIGTERM) == 0
    st = json.loads(stats.read_text())
    assert st["control_refused"] == 3


def test_a_control_endpoint_off_loopback_needs_a_token(tmp_path):
    args = SimpleNamespace(control=("0.0.0.0", 47104), control_token_file=None)
    with pytest.raises(ValueError, match="not a loopback address"):
        control_token_for(args)
    assert control_token_for(SimpleNamespace(control=("127.0.0.1", 1),
                                             control_token_file=None)) is None
    token = tmp_path / "t"
    write_secret(token)
    args.control_token_file = str(token)
    assert control_token_for(args) == token.read_bytes().strip()


@pytest.mark.live
def test_the_proxy_refuses_to_open_an_unauthenticated_remote_endpoint():
    import subprocess

    r = subprocess.run(
        [sys.executable, "-m", "netem", "--listen", "127.0.0.1:0", "--forward", "127.0.0.1:9",
         "--control", "0.0.0.0:0"],
        capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 2 and "--control-token-file" in r.stderr


@pytest.mark.parametrize("content, message", [(b"short", "need 32..256"),
                                              (b"a b" * 20, "printable ASCII")])
def test_unusable_token_files_are_refused(tmp_path, content, message):
    f = tmp_path / "t"
    f.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        control_token_for(SimpleNamespace(control=None, control_token_file=str(f)))
    r = run_ctl("--control", "127.0.0.1:9", "--token-file", f, "--stats")
    assert r.returncode == 2 and message in r.stderr


def test_authorize_strips_the_token_and_compares_it():
    req = {"cmd": "stats", "token": "x" * 40}
    assert authorize(req, b"x" * 40) and "token" not in req
    assert not authorize({"cmd": "stats", "token": "y" * 40}, b"x" * 40)
    assert not authorize({"cmd": "stats"}, b"x" * 40)
    assert not authorize({"cmd": "stats", "token": ["x" * 40]}, b"x" * 40)
    assert authorize({"cmd": "stats"}, None)  # no token configured: loopback-only use
