"""Make ``sim_fates_v1.json``: the per-datagram fates of both links and the summary of seeded
virtual runs of scenario e with every impairment of the time on (burst loss, duplication, a
sampled delay trace) and a netem kill, recorded with the code before the link became a
pipeline of stages (issue 24, at main 107ff19).

``tests/netem/test_stages_identity.py`` runs the same through today's code (the rate stage
off) and compares exactly. Run from the root of the checkout whose code is to record:
``PYTHONPATH=. .venv/bin/python tests/data/make_sim_fates.py OUT.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
TRACE = HERE / "netem_fates_trace.csv"
SEEDS = (1, 2)


def config_text() -> str:
    """The impaired network, both directions (the trace is the fixture's own)."""
    return f"""
[network.sc]
ge_p = 0.05
ge_r = 0.3
ge_1h = 0.9
ge_1k = 0.01
duplicate = 0.2
[network.ca]
duplicate = 0.3
delay_trace = "{TRACE}"
delay_trace_mode = "sample"
"""


def run(tmp: Path) -> dict:
    from common.config import load_config, resolve_scenario
    from wsn_ugv.app.faults import parse_faults
    from wsn_ugv.app.sim import simulate

    f = tmp / "impaired.toml"
    f.write_text(config_text())
    scen = resolve_scenario(load_config(f), "e")
    out = {}
    for seed in SEEDS:
        faults = parse_faults("kill:netem@4,restart:netem@4.5") if seed == 2 else ()
        r = simulate(scen, seed, faults=faults, keep_records=True)
        fates = {link.direction: [[x.seq, x.t_in_ns, x.t_out_ns, x.delay_ns, x.dropped,
                                   x.duplicate] for x in link.records] for link in r.links}
        out[str(seed)] = {"fates": fates, "summary": r.summary()}
    return out


def main() -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        res = run(Path(d))
    Path(sys.argv[1]).write_text(json.dumps(res, separators=(",", ":"), default=str) + "\n")


if __name__ == "__main__":
    main()
