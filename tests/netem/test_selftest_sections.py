"""The timing report's proxy and relay sections (wsn_ugv/app/selftest/proxy.py, relay.py)
run end to end: they start the real processes, so they are wall-clock tests, and assert
only that the measurement is made and reported (figures with samples, each beside the host
of its own run, written to report.json and report.md): never what the figures are."""

from __future__ import annotations

import pytest

from wsn_ugv.app.selftest import measure, proxy, relay
from wsn_ugv.app.selftest.report import Report, load


def _written(tmp_path, report: Report, name: str) -> dict:
    j, md = report.write(tmp_path / "out")
    d = load(j)
    (section,) = [s for s in d["sections"] if s["name"] == name]
    text = md.read_text()
    assert f"## {report.sections[0].title}" in text
    for f in report.sections[0].figures:
        assert f"| {f.name} ({f.unit}) |" in text
    return section


@pytest.mark.wallclock
def test_the_proxy_section_measures_every_rate_beside_its_host(tmp_path, monkeypatch):
    # The short budget's code path on less time: a test checks that it measures, not what.
    monkeypatch.setattr(proxy, "SECONDS", 0.5)
    report = measure(["proxy"], "short", tmp_path / "work")
    (s,) = report.sections
    assert s.name == "proxy" and s.error is None, s.error
    assert s.host["timer_wake_us"]["n"] > 0 and s.seconds > 0
    names = ["added_error", "applied_minus_sampled", "one_way_delay", "read_lag", "loss"]
    assert [f.name for f in s.figures] == names * len(proxy.RATES)
    for i, rate in enumerate(proxy.RATES):
        figs = {f.name: f for f in s.figures[i * len(names):(i + 1) * len(names)]}
        assert {f.context["rate_per_s"] for f in figs.values()} == {rate}
        sent = int(rate * proxy.SECONDS)
        loss = figs["loss"]
        assert loss.n == sent and loss.base_p50 == proxy.LOSS
        # Each reason a datagram did not come back is counted apart, none twice.
        assert loss.context["missing"] >= 0
        for name in ("added_error", "one_way_delay", "read_lag"):
            assert figs[name].n > 0 and figs[name].p50 is not None, name
        # Read, refused or not: every datagram the kernel did not drop.
        assert figs["read_lag"].n == sent - loss.context["kernel_drops"]
        joined = figs["applied_minus_sampled"]
        if not loss.context["refused"] and not loss.context["kernel_drops"]:
            assert joined.n == figs["one_way_delay"].n
        # Beside the host measured in the same run (the proxy's own host probe).
        for name in ("added_error", "applied_minus_sampled", "read_lag"):
            assert figs[name].baseline == "host timer wake-up"
            assert figs[name].base_p99 is not None and figs[name].base_p99 > 0
        assert figs["one_way_delay"].base_p50 == pytest.approx(proxy.model_quantiles()[0])
        assert 0 <= figs["one_way_delay"].context["ks_D_sampled"] <= 1
    assert set(s.facts) >= {"model", "proxy policy", "rates held"}
    written = _written(tmp_path, report, "proxy")
    assert [f["name"] for f in written["figures"]] == names * len(proxy.RATES)
    assert written["host"]["timer_wake_us"]["n"] > 0
    assert "windows_ns" not in written["host"]["stalls"]
    assert written["figures"][0]["n"] == s.figures[0].n


@pytest.mark.wallclock
def test_the_relay_section_measures_both_directions_beside_its_host(tmp_path, monkeypatch):
    monkeypatch.setattr(relay, "SECONDS", 0.75)
    report = measure(["relay"], "short", tmp_path / "work")
    (s,) = report.sections
    assert s.name == "relay" and s.error is None, s.error
    assert s.host["timer_wake_us"]["n"] > 0
    assert [(f.name, f.context.get("direction")) for f in s.figures] == [
        ("added_error", None), ("released_from_spin", None), ("held_delay", "sc"),
        ("beyond_model", "sc"), ("held_delay", "ca"), ("beyond_model", "ca")]
    f = {(f.name, f.context.get("direction")): f for f in s.figures}
    n = int(relay.RATE_HZ * relay.SECONDS)
    added = f[("added_error", None)]
    assert added.n > 0 and added.base_p99 is not None and added.base_p99 > 0
    assert 0 <= f[("released_from_spin", None)].p50 <= 1
    assert f[("held_delay", "sc")].n + f[("held_delay", "ca")].n == added.n
    for d in ("sc", "ca"):
        assert 0 < f[("held_delay", d)].n <= n
        # Every sample the relay released reached the receiver.
        assert f[("beyond_model", d)].n == f[("held_delay", d)].n
    written = _written(tmp_path, report, "relay")
    assert len(written["figures"]) == 6 and written["error"] is None
