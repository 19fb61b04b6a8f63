"""DemoOptions: the flags of `wsn-ugv demo` as one value that a caller builds directly."""

from __future__ import annotations

import argparse
from dataclasses import fields

import pytest

from wsn_ugv.app.demo import DemoOptions, add_arguments, run_demo


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="wsn-ugv demo")
    add_arguments(p)
    return p.parse_args(argv)


def test_every_flag_is_a_field_with_the_flag_s_default():
    """A flag added to the demo without its field would be lost on the way to run_demo."""
    ns = _parse([])
    assert set(vars(ns)) == {f.name for f in fields(DemoOptions)}
    assert DemoOptions.from_args(ns) == DemoOptions()


def test_the_flags_arrive_as_typed_fields():
    ns = _parse(["--scenario", "d", "--seed", "4", "--port-base", "47300", "--no-pin-cpus",
                 "--laps", "2", "--fault", "kill:base@3", "--rerun", "off", "--timeout", "9"])
    o = DemoOptions.from_args(ns)
    assert (o.scenario, o.seed, o.port_base, o.pin_cpus, o.laps, o.fault, o.rerun,
            o.timeout) == ("d", 4, 47300, False, 2, "kill:base@3", ["off"], 9.0)


@pytest.mark.parametrize("opts, message", [
    (DemoOptions(scenario="a"), "has no network"),
    (DemoOptions(port_base=80), "--port-base must be in 1024..65530"),
    (DemoOptions(malformed=5.0, transport="zenoh"), "--malformed sends UDP datagrams"),
    (DemoOptions(fault="explode:base@1"), "--fault"),
    (DemoOptions(laps=0), "laps"),
])
def test_a_bad_option_is_a_usage_error_before_any_process_starts(opts, message, capsys,
                                                                   tmp_path):
    opts = DemoOptions(**{**{f.name: getattr(opts, f.name) for f in fields(opts)},
                          "out": str(tmp_path / "run")})
    assert run_demo(opts) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run" / "auth.key").exists()  # nothing was started
