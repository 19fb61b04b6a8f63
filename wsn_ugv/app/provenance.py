"""What made a result (provenance): every output records the build, the digest of each
scenario's resolved configuration and, per plug-in point, the kind, its params and the
distribution and version that provided it; ``wsn-ugv summarize`` and the report print it.
"""

from __future__ import annotations

from typing import Any

__all__ = ["describe", "plugin_sources", "provenance"]


def plugin_sources(cfg: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per plug-in point of a resolved configuration: the ``kind``, its ``params``, the
    ``object`` its entry point names and the ``distribution`` and ``version`` that
    provide it.

    Parameters
    ----------
    cfg : dict
        A scenario's effective configuration (``System.cfg``).

    Returns
    -------
    dict
        Section -> ``{kind, params, object, distribution, version}``.
    """
    from common.config import PLUGIN_SECTIONS
    from common.plugins import installed

    rows = {(r["section"], r["name"]): r for r in installed()}
    out: dict[str, dict[str, Any]] = {}
    for section in PLUGIN_SECTIONS:
        spec = cfg[section]
        r = rows.get((section, spec["kind"]), {})
        out[section] = {
            "kind": spec["kind"],
            "params": dict(spec["params"]),
            "object": r.get("object"),
            "distribution": r.get("distribution"),
            "version": r.get("version"),
        }
    return out


def provenance(cfgs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """What made a result, for every output that holds one (a run's JSON, ``table1.json``,
    ``summary.json``, ``soak.sweep.json``, ``tune.md``, ``report.json``): the project's
    version and source digest (as the Dask fingerprint computes them), and per scenario
    the digest of its resolved configuration and the plug-ins that ran it.

    Parameters
    ----------
    cfgs : dict
        Scenario name -> its effective configuration (``System.cfg``).

    Returns
    -------
    dict
        ``{wsn_ugv, wsn_ugv_source_sha256, scenarios: {name: {config_sha256, plugins}}}``.
    """
    from wsn_ugv.app.execution import digest, fingerprint

    fp = fingerprint()
    return {
        "wsn_ugv": fp["wsn_ugv"],
        "wsn_ugv_source_sha256": fp["wsn_ugv_source_sha256"],
        "scenarios": {
            name: {"config_sha256": digest(cfg), "plugins": plugin_sources(cfg)}
            for name, cfg in cfgs.items()
        },
    }


def describe(prov: dict[str, Any]) -> list[str]:
    """:func:`provenance` as lines for a terminal or a report page.

    Parameters
    ----------
    prov : dict
        What :func:`provenance` returned.

    Returns
    -------
    list of str
        One line for the build, then one per scenario.
    """
    lines = [f"made by wsn-ugv {prov['wsn_ugv']} (source sha256 "
             f"{prov['wsn_ugv_source_sha256'][:12]})"]
    for name, sc in prov["scenarios"].items():
        parts = []
        for section, p in sc["plugins"].items():
            params = ", ".join(f"{k}={v}" for k, v in p["params"].items())
            parts.append(f"{section} {p['kind']} ({p['distribution']} {p['version']}"
                         + (f"; {params}" if params else "") + ")")
        lines.append(f"{name}: config sha256 {sc['config_sha256'][:12]}; " + "; ".join(parts))
    return lines
