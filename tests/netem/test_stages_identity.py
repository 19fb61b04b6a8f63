"""The link as a pipeline of stages decides every datagram as the link before it did.

``tests/data/netem_fates_v1.json`` holds the fates and the release order of seeded streams
through the engine, recorded with the code before the stages (tests/data/make_netem_fates.py,
at main 107ff19): the paper's model, every impairment, a delay trace, live changes through
``set``, a plug-in link model. Today's code, with the rate stage off, must give the same
records, the same releases and the same counters, exactly.
"""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import pytest

from common.events import PacketFate, PacketReleased

DATA = Path(__file__).resolve().parents[1] / "data"
FIXTURE = json.loads((DATA / "netem_fates_v1.json").read_text())


def _maker():  # the fixture's maker, for its streams, cases and model (not its old calls)
    spec = importlib.util.spec_from_file_location("make_netem_fates",
                                                  DATA / "make_netem_fates.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


M = _maker()


def _fate(r: PacketFate) -> list:
    return [r.direction, r.seq, r.t_in_ns, r.t_out_ns, r.delay_ns, r.dropped, r.duplicate]


def _run(name: str) -> dict:
    sc, ca, seed, sets, plugin = M.CASES[name]
    eng = M.make_engine(sc, ca, seed, plugin)
    fates, released = [], []

    def pull() -> None:
        for ev in iter(eng.next_event, None):
            if type(ev) is PacketFate:
                fates.append(_fate(ev))
                assert ev.queue_ns == 0  # the rate stage is off
                assert (ev.drop_reason is not None) == ev.dropped
            elif type(ev) is PacketReleased:
                released.append([ev.fate.direction, ev.fate.seq, ev.fate.duplicate])

    for i, (t, d, size) in enumerate(M.stream(seed)):
        if i == 600:
            for req in sets:
                assert eng.handle_command(req, t)["ok"], req
        eng.datagrams_to_send(t)
        pull()
        eng.receive_datagram(bytes(size), t, d)
        pull()
    eng.datagrams_to_send(1 << 62)
    pull()
    stats = {d: {k: st[k] for k in M.STATS} for d, st in eng.stats()["links"].items()}
    return {"fates": fates, "released": released, "stats": stats}


def _portable(stats: dict) -> dict:
    """The trace's path as its file name (the fixture was made in another checkout); the
    rate stage's fields, off, are new in the config."""
    for st in stats.values():
        cfg = st["config"]
        for new in ("rate_kbit", "queue_packets"):
            assert cfg.pop(new, None) is None
        if cfg.get("delay_trace"):
            cfg["delay_trace"] = os.path.basename(cfg["delay_trace"])
    return stats


@pytest.mark.parametrize("name", sorted(M.CASES))
def test_the_stages_give_the_fates_releases_and_counters_of_the_old_link(name):
    if not M.TRACE.exists():  # the maker writes it; the fixture's is committed
        pytest.fail(f"missing {M.TRACE}")
    old = FIXTURE[name]
    new = json.loads(json.dumps(_run(name)))  # tuples as lists, as in the fixture
    assert new["fates"] == old["fates"]
    assert new["released"] == old["released"]
    assert _portable(new["stats"]) == _portable(old["stats"])


def test_a_virtual_run_with_every_old_impairment_is_the_run_of_the_old_link(tmp_path):
    """The same seed gives the same virtual run: both links' fates and the summary of scenario
    e with burst loss, duplication and a sampled trace (and a netem kill), as recorded with the
    code before the stages (tests/data/make_sim_fates.py at main 107ff19)."""
    spec = importlib.util.spec_from_file_location("make_sim_fates", DATA / "make_sim_fates.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    old = json.loads((DATA / "sim_fates_v1.json").read_text())
    new = json.loads(json.dumps(mod.run(tmp_path), default=str))
    assert new.keys() == old.keys()
    for seed, run in old.items():
        assert new[seed]["fates"] == run["fates"], seed
        # Every figure the old summary had is the same; figures added since (one place:
        # wsn_ugv/app/summary.py) are not in the fixture.
        got, want = dict(new[seed]["summary"]), dict(run["summary"])
        units = got.pop("units")
        assert {k: units[k] for k in want.pop("units")} == run["summary"]["units"], seed
        assert {k: got[k] for k in want} == want, seed
