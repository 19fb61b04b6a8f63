"""Make ``netem_fates_v1.json``: the per-datagram fates of seeded datagram streams through the
netem engine, recorded with the code before the link became a pipeline of stages (issue 24,
made at main 107ff19 with the old ``receive_datagram(direction, data, now_ns)`` API).

``tests/netem/test_stages_identity.py`` replays the same streams through today's code and
compares every fate and every release exactly. Run from the repository's root:
``.venv/bin/python tests/data/make_netem_fates.py`` (only on the old code: kept as the
record of how the fixture was made).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from common.link_params import LinkParams  # noqa: E402
from netem.engine import NetemEngine  # noqa: E402
from netem.link import link_from_params  # noqa: E402

MS = 1_000_000
HERE = Path(__file__).resolve().parent
TRACE = HERE / "netem_fates_trace.csv"


class StepModel:
    """A plug-in link model: a pure function of its uniforms (docs/plugins.md)."""

    def ppf(self, u: np.ndarray) -> np.ndarray:
        return 0.004 + 0.03 * np.asarray(u) ** 2

    def drops(self, u: np.ndarray) -> np.ndarray:
        return np.asarray(u) > 0.8

    def __repr__(self) -> str:
        return "StepModel()"


#: name -> (sc params, ca params, seed, the set requests sent at datagram 600, plug-in?)
CASES: dict[str, tuple[dict, dict, int, list[dict], bool]] = {
    "paper": ({"eta": 0.015, "phi": 0.025, "cap": 0.095, "loss": 0.2},
              {"eta": 0.01, "phi": 0.03, "loss": 0.3}, 7, [], False),
    "impaired": ({"eta": 0.005, "phi": 0.02, "loss": 0.1,
                  "gemodel": (0.05, 0.3, 0.9, 0.01), "duplicate": 0.2},
                 {"eta": 0.02, "phi": 0.01, "duplicate": 0.5}, 11, [], False),
    "trace": ({"delay_trace": str(TRACE), "delay_trace_mode": "sample", "duplicate": 0.3},
              {"delay_trace": str(TRACE), "loss": 0.2, "duplicate": 0.4}, 3, [], False),
    "live": ({"eta": 0.015, "phi": 0.025, "loss": 0.2}, {"eta": 0.01, "phi": 0.01}, 5,
             [{"cmd": "set", "direction": "sc", "eta": 0.002, "cap": 0.05, "loss": 0.05,
               "gemodel": [0.1, 0.4], "duplicate": 0.25},
              {"cmd": "set", "phi": 0.04},
              {"cmd": "set", "direction": "ca", "delay_trace": str(TRACE),
               "delay_trace_mode": "sample"}], False),
    "plugin": ({"duplicate": 0.2}, {"gemodel": [0.02, 0.5]}, 9,
               [{"cmd": "set", "duplicate": 0.6}], True),
}

N = 900


def make_engine(sc: dict, ca: dict, seed: int, plugin: bool) -> NetemEngine:
    return NetemEngine(
        link_from_params(LinkParams(**p), d, seed, i, model=StepModel() if plugin else None)
        for i, (d, p) in enumerate((("sc", sc), ("ca", ca))))


def stream(seed: int) -> list[tuple[int, str, int]]:
    """N datagrams (arrival ns, direction, size): irregular spacing, sizes 20 to 1400."""
    rng = np.random.default_rng(seed)
    t = 0
    out = []
    for _ in range(N):
        t += int(rng.integers(0, 8 * MS))
        out.append((t, "sc" if rng.random() < 0.6 else "ca", int(rng.integers(20, 1400))))
    return out


def fate(r) -> list:  # noqa: ANN001
    return [r.direction, r.seq, r.t_in_ns, r.t_out_ns, r.delay_ns, r.dropped, r.duplicate]


def rel(r) -> list:  # noqa: ANN001
    return [r.direction, r.seq, r.duplicate]


#: The statistics compared (the link's counters then; later versions add others).
STATS = ("received", "delivered", "dropped", "loss_rate", "reordered", "pending", "delay_ms",
         "duplicated", "burst_dropped", "oversize", "config")


def run(name: str) -> dict:
    sc, ca, seed, sets, plugin = CASES[name]
    eng = make_engine(sc, ca, seed, plugin)
    fates, released = [], []
    for i, (t, d, size) in enumerate(stream(seed)):
        if i == 600:
            for req in sets:
                assert eng.handle_command(req, t)["ok"], req
        released += [rel(rec) for _, _, rec in eng.handle_timer(t)]
        fates += [fate(r) for r in eng.receive_datagram(d, bytes(size), t)]
    released += [rel(rec) for _, _, rec in eng.handle_timer(1 << 62)]
    stats = {d: {k: st[k] for k in STATS} for d, st in eng.stats()["links"].items()}
    return {"fates": fates, "released": released, "stats": stats}


def main() -> None:
    rng = np.random.default_rng(1)
    TRACE.write_text("delay_ms\n" + "".join(f"{x:.3f}\n" for x in rng.gamma(2.0, 6.0, 97)))
    out = {name: run(name) for name in CASES}
    (HERE / "netem_fates_v1.json").write_text(json.dumps(out, separators=(",", ":")) + "\n")


if __name__ == "__main__":
    main()
