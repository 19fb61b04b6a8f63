"""The stages of a link (netem/stages.py): each LinkParams field belongs to exactly one stage,
and that stage applies it; each random sub-stream has one owner."""

from __future__ import annotations

from collections import Counter

import pytest

from common.link_params import LinkParams
from netem.link import Link
from netem.stages import ORDER, PAPER_FIELDS

#: A value of each field that is not its default (the trace is written by the test).
VALUES = {
    "eta": 0.01, "phi": 0.02, "cap": 0.5, "loss": 0.25, "gemodel": (0.1, 0.4, 0.9, 0.02),
    "duplicate": 0.3, "delay_trace": None, "delay_trace_mode": "sample",
    "rate_kbit": 250.0, "queue_packets": 12,
}


def test_every_link_parameter_is_consumed_by_exactly_one_stage():
    owners = Counter(f for stage in ORDER for f in stage.FIELDS)
    assert set(owners) == set(LinkParams.names()), "a field no stage takes, or a stray one"
    assert all(n == 1 for n in owners.values()), owners
    assert [type(s) for s in Link("sc", None, None, 0).stages] == list(ORDER)
    assert set(VALUES) == set(LinkParams.names())


def test_every_sub_stream_has_one_stage_and_the_documented_number():
    subs = [i for stage in ORDER for i in stage.SUBSTREAMS]
    assert sorted(subs) == [0, 1, 2, 3, 4]  # loss, delay, burst, duplicate, copy's delay
    for stage in ORDER:
        assert len(stage.DRAWS) == len(stage.SUBSTREAMS)


@pytest.mark.parametrize("name", LinkParams.names())
def test_the_stage_that_declares_a_field_applies_it(name, tmp_path):
    trace = tmp_path / "d.csv"
    trace.write_text("delay_ms\n5\n7\n")
    change = {name: VALUES[name]}
    if name.startswith("delay_trace"):
        change["delay_trace"] = str(trace)
    if name == "cap":
        change["eta"] = 0.01
    link = Link("sc", None, None, seed=1)
    before = link.config()
    link.reconfigure(**change)
    after = link.config()
    for k, v in change.items():
        want = list(v) if isinstance(v, tuple) else v
        assert after[k] == want != before[k], k
    (owner,) = [s for s in link.stages if name in s.FIELDS]
    assert name in owner.config()
    # Only the fields given changed (a trace's mode shows with its trace).
    moved = {k for k in after if after[k] != before[k]}
    assert moved - {"delay_trace_mode"} == set(change) - {"delay_trace_mode"}


def test_a_plug_in_link_refuses_the_paper_s_fields_and_takes_the_others():
    class Model:
        def ppf(self, u):  # noqa: ANN001, ANN202
            return 0.01 + 0 * u

        def drops(self, u):  # noqa: ANN001, ANN202
            return u > 0.9

    link = Link("sc", Model(), Model(), seed=1)
    assert "model" in link.config() and not PAPER_FIELDS & set(link.config())
    for name in PAPER_FIELDS:
        with pytest.raises(ValueError, match="eta, phi, cap and loss cannot be set"):
            link.reconfigure(**{name: VALUES[name]})
    link.reconfigure(rate_kbit=100.0, duplicate=0.5)
    assert (link.config()["rate_kbit"], link.config()["duplicate"]) == (100.0, 0.5)
