"""The operator's errors are one family (common/errors.py): every class an operator can meet
derives from WsnUgvError, the value errors stay ValueErrors (old ``except ValueError`` still
catch them), and the CLI turns any of them into one line on stderr with its exit status."""

from __future__ import annotations

import argparse
import os
import stat

import pytest

from common import errors
from common.auth import open_file, parse_key
from common.config import ConfigError
from common.errors import (
    CheckpointError,
    ExecutionError,
    KeyFileError,
    PluginError,
    UsageError,
    WsnUgvError,
)
from common.limits import validate_robot_id
from common.link_params import LinkParamError
from netem.shell import flags as netem_flags
from wsn_io.args import parse_addr
from wsn_io.keyfiles import key_from_args, read_key_file
from wsn_io.viz.flags import RerunArgError
from wsn_ugv.app import cli
from wsn_ugv.app.attack import CaptureError
from wsn_ugv.app.execution import ExecutionError as ExecutionErrorOfTheRunner
from wsn_ugv.app.faults import FaultSpecError, parse_faults
from wsn_ugv.app.soak.resume import ResumeError

#: Every operator error class of the project, with the builtin each must still be.
FAMILY = {
    ConfigError: ValueError, PluginError: ValueError, LinkParamError: ValueError,
    KeyFileError: ValueError, UsageError: ValueError, CheckpointError: ValueError,
    RerunArgError: ValueError, FaultSpecError: ValueError, ResumeError: ValueError,
    ExecutionError: RuntimeError, CaptureError: OSError,
}


@pytest.mark.parametrize("cls", list(FAMILY), ids=lambda c: c.__name__)
def test_every_operator_error_is_a_wsn_ugv_error_and_keeps_its_builtin(cls):
    assert issubclass(cls, WsnUgvError) and issubclass(cls, FAMILY[cls])


def test_one_class_per_concept_each_module_reexports_the_floors():
    assert netem_flags.UsageError is UsageError
    assert ExecutionErrorOfTheRunner is ExecutionError
    assert set(errors.__all__) == {
        "WsnUgvError", "ConfigError", "PluginError", "KeyFileError", "UsageError",
        "CheckpointError", "ExecutionError",
    }


def _key(tmp_path, text: bytes, mode: int = 0o600):
    p = tmp_path / "k"
    p.write_bytes(text)
    os.chmod(p, mode)
    return p


def test_key_file_errors_are_key_file_errors_naming_the_fix(tmp_path):
    with pytest.raises(KeyFileError, match="keygen"):
        read_key_file(tmp_path / "missing")
    with pytest.raises(KeyFileError, match="chmod 600"):
        read_key_file(_key(tmp_path, b"ab" * 32, 0o644))
    with pytest.raises(KeyFileError, match="keygen"):
        parse_key(b"abc")
    with pytest.raises(KeyFileError, match="keygen"):
        parse_key(b"00" * 40)
    assert stat.S_IMODE(os.stat(_key(tmp_path, b"ab" * 32)).st_mode) == 0o600


def test_flag_errors_are_usage_errors():
    ns = argparse.Namespace(key_file="x", insecure=True)
    with pytest.raises(UsageError, match="give one of them"):
        key_from_args(ns, "t")
    with pytest.raises(UsageError, match="--key-file"):
        key_from_args(argparse.Namespace(key_file=None, insecure=False), "t")
    with pytest.raises(UsageError):
        parse_addr("127.0.0.1:99999")
    with pytest.raises(UsageError):
        validate_robot_id("-bad")
    with pytest.raises(UsageError):
        parse_faults("explode:base@3")


def test_an_unauthenticated_file_is_a_checkpoint_error():
    with pytest.raises(CheckpointError, match="not authenticated"):
        open_file(b"k" * 32, b"plain bytes, no MAC")


@pytest.mark.parametrize(("exc", "rc"), [
    (KeyFileError("key file k: too short (make one with: wsn-ugv keygen FILE)"), 2),
    (UsageError("--a and --b exclude each other"), 2),
    (CheckpointError("the MAC does not verify"), 2),
    (ConfigError("[run] seed: not an integer"), 2),
    (ExecutionError("no worker: start one with dask worker"), 1),
])
def test_the_cli_reports_any_operator_error_as_one_line(monkeypatch, capsys, exc, rc):
    def fail(args):
        raise exc

    monkeypatch.setattr(cli, "cmd_design", fail)
    assert cli.main(["design"]) == rc
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(exc) in err and "Traceback" not in err
