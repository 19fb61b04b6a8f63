"""Configuration: the defaults in ``defaults.toml``, a user file merged over them,
and the scenario presets of section 5.2.

The defaults define the schema: a user file may only name keys that exist there
(new scenarios excepted), with values of the same type. Every error names the
file, the key and what was expected, so a typo never silently does nothing.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from common.link_params import DIRECTIONS, LinkParamError, LinkParams

__all__ = [
    "PLUGIN_SECTIONS", "SCENARIO_KEYS", "ConfigError", "ConfigPaths", "Scenario",
    "config_paths", "dump_toml", "load_config", "load_defaults", "overlay", "plugin_params",
    "read_config_text", "resolve_scenario", "run_t_max", "validate", "with_overrides",
]

SCENARIO_KEYS = {
    "description": str,
    "control": str,
    "filter": bool,
    "event_triggered": bool,
    "noise": bool,
    "disturbance": bool,
    "network": bool,
}


#: The plug-in points (common/plugins.py): a ``kind`` and the plug-in's ``params`` each.
PLUGIN_SECTIONS = ("sensor_trigger", "controller_trigger", "estimator", "controller", "link")


def load_defaults() -> dict[str, Any]:
    """The packaged ``common/defaults.toml``, parsed (no validation, no overrides).

    Returns
    -------
    dict
        The default configuration, as parsed.
    """
    text = resources.files("common").joinpath("defaults.toml").read_text()
    return tomllib.loads(text)


def _type_name(v: Any) -> str:
    return type(v).__name__


def _check_value(where: str, default: Any, value: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(default, list):
        if not isinstance(value, list) or len(value) != len(default):
            raise ConfigError(f"{where}: expected a list of {len(default)} items, got {value!r}")
        return [
            _check_value(f"{where}[{i}]", d, v)
            for i, (d, v) in enumerate(zip(default, value, strict=True))
        ]
    raise ConfigError(f"{where}: unsupported value {value!r}")


def _merge(where: str, base: dict[str, Any], over: dict[str, Any]) -> None:
    for key, value in over.items():
        path = f"{where}.{key}" if where else key
        if key not in base:
            known = ", ".join(sorted(base))
            raise ConfigError(f"unknown key '{path}' (known here: {known})")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{path}: expected a table, got {value!r}")
            _merge(path, base[key], value)
        else:
            base[key] = _check_value(path, base[key], value)


def _get_dotted(cfg: dict[str, Any], dotted: str) -> tuple[dict[str, Any], str]:
    parts = dotted.split(".")
    node = cfg
    for p in parts[:-1]:
        if p not in node or not isinstance(node[p], dict) or p == "scenarios":
            raise ConfigError(f"scenario override '{dotted}': no section '{p}'")
        node = node[p]
    if parts[-1] not in node or isinstance(node[parts[-1]], dict):
        raise ConfigError(f"scenario override '{dotted}': no such key")
    return node, parts[-1]


def _check_scenarios(cfg: dict[str, Any], source: str) -> None:
    for name, sc in cfg["scenarios"].items():
        if not isinstance(sc, dict):
            raise ConfigError(f"{source}: scenarios.{name} must be a table")
        for key, v in sc.items():
            where = f"{source}: scenarios.{name}.{key}"
            if key in SCENARIO_KEYS:
                if not isinstance(v, SCENARIO_KEYS[key]):
                    raise ConfigError(f"{where}: expected {SCENARIO_KEYS[key].__name__}")
            elif _plugin_param(key):
                pass  # checked against the kind the scenario selects: load_config resolves it
            elif "." in key:
                node, leaf = _get_dotted(cfg, key)
                _check_value(where, node[leaf], v)
            else:
                raise ConfigError(
                    f"{where}: unknown scenario key (known: {', '.join(SCENARIO_KEYS)}, "
                    'or a dotted override such as "timing.N")'
                )
        missing = [k for k in SCENARIO_KEYS if k not in sc]
        if missing:
            raise ConfigError(f"{source}: scenarios.{name} lacks {', '.join(missing)}")
        if sc["control"] not in ("single_rate", "dual_rate"):
            raise ConfigError(f"{source}: scenarios.{name}.control must be single_rate|dual_rate")


#: What ``--config`` gives: None, one file, or several (the flag is repeatable).
ConfigPaths = str | Path | Sequence[str | Path] | None


def config_paths(path: ConfigPaths) -> list[str]:
    """The configuration files named by ``path``, in order.

    Parameters
    ----------
    path : str or pathlib.Path or sequence of them or None
        What ``--config`` gave.

    Returns
    -------
    list of str
        The files (empty for None).
    """
    if path is None:
        return []
    if isinstance(path, (str, Path)):
        return [str(path)]
    return [str(p) for p in path]


def read_config_text(path: ConfigPaths) -> str | None:
    """The text of the configuration at ``path`` (None for none): what a run on another
    machine receives instead of a path it may not have (wsn_ugv/app/execution.py).

    Several files (``--config A --config B``) are merged key by key, a later file's value
    replacing an earlier one's (:func:`overlay`), into one TOML text; one file is its own
    text, unchanged.

    Parameters
    ----------
    path : str or pathlib.Path or sequence of them or None
        The configuration file or files, or None for the defaults alone.

    Returns
    -------
    str or None
        The text, or None when no file is given.
    """
    paths = config_paths(path)
    if not paths:
        return None
    texts = []
    for p in paths:
        try:
            texts.append(Path(p).read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {p}") from None
    if len(texts) == 1:
        return texts[0]
    merged: dict[str, Any] = {}
    for p, text in zip(paths, texts, strict=True):
        try:
            overlay(merged, tomllib.loads(text))
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{p}: not valid TOML: {e}") from None
    return dump_toml(merged)


def overlay(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over``'s keys merged into ``base`` (in place, and returned), table by table: a
    later configuration file overriding an earlier one key by key. A plug-in point whose
    ``kind`` changes takes the later file's table whole: the earlier ``params`` belong to
    the earlier kind.

    Parameters
    ----------
    base : dict
        The configuration so far (changed in place).
    over : dict
        A later file's tables.

    Returns
    -------
    dict
        ``base``.
    """
    for k, v in over.items():
        old = base.get(k)
        if isinstance(v, dict) and isinstance(old, dict):
            if k in PLUGIN_SECTIONS and "kind" in v and v["kind"] != old.get("kind"):
                base[k] = copy.deepcopy(v)
            else:
                overlay(old, v)
        else:
            base[k] = copy.deepcopy(v)
    return base


def load_config(
    path: ConfigPaths = None, *, text: str | None = None, source: str | None = None
) -> dict[str, Any]:
    """Defaults merged with the TOML file(s) at ``path`` (several: merged in order, see
    :func:`read_config_text`; or the TOML ``text`` of one, named ``source`` in errors),
    validated.

    Parameters
    ----------
    path : str or pathlib.Path or sequence of them or None
        The TOML file or files (None: the defaults alone).
    text : str or None
        The TOML text of a file instead of ``path``.
    source : str or None
        The name the errors give to ``text`` (default: the path, or ``config``).

    Returns
    -------
    dict
        The merged, validated configuration. :class:`ConfigError` names the file, key and fix
        otherwise.
    """
    cfg = load_defaults()
    if path is not None and config_paths(path):
        text = read_config_text(path)
        source = " + ".join(config_paths(path))
    if text is None:
        source = "defaults.toml"
        _fill_plugin_params(cfg, {})
    else:
        p = source = source or "config"
        try:
            user = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{p}: not valid TOML: {e}") from None
        user_sc = user.pop("scenarios", {})
        # A plug-in's params table has the plug-in's schema, known once its kind is.
        user_params = {}
        for section in PLUGIN_SECTIONS:
            table = user.get(section)
            if isinstance(table, dict) and "params" in table:
                user_params[section] = table.pop("params")
        try:
            _merge("", cfg, user)
            _fill_plugin_params(cfg, user_params)
        except ConfigError as e:
            raise ConfigError(f"{p}: {e}") from None
        if not isinstance(user_sc, dict):
            raise ConfigError(f"{p}: scenarios must be a table")
        for name, sc in user_sc.items():
            if name in cfg["scenarios"] and isinstance(sc, dict):
                cfg["scenarios"][name].update(sc)
            else:
                cfg["scenarios"][name] = sc
    _check_scenarios(cfg, source)
    validate(cfg, source)
    for name, sc in cfg["scenarios"].items():
        if any(_plugin_param(k) for k in sc):
            try:
                resolve_scenario(cfg, name)
            except ConfigError as e:
                raise ConfigError(f"{source}: {e}") from None
    return cfg


def _fill_plugin_params(cfg: dict[str, Any], user_params: dict[str, Any]) -> None:
    """Each plug-in section's ``params``: the selected plug-in's ``PARAMS`` defaults, with
    ``user_params[section]`` merged over them and checked as the rest of the file is."""
    for section in PLUGIN_SECTIONS:
        cfg[section]["params"] = plugin_params(
            section, cfg[section]["kind"], user_params.get(section, {})
        )


def plugin_params(section: str, kind: str, over: Any) -> dict[str, Any]:  # noqa: ANN401
    """Plug-in ``kind``'s ``PARAMS`` of ``section`` with ``over`` merged over them, checked
    as a config file is (an unknown key or a wrong type is a :class:`ConfigError` naming
    ``section.params.key``); also the proxy's ``--link-params``.

    Parameters
    ----------
    section : str
        The config section (``estimator``, ``link`` ...).
    kind : str
        The plug-in's kind in that section.
    over : Any
        The user's ``[section.params]`` table (or None).

    Returns
    -------
    dict
        The plug-in's parameters, defaults first.
    """
    from common.plugins import PluginError, load

    try:
        cls = load(section, kind)
    except PluginError as e:
        raise ConfigError(str(e)) from None
    params = copy.deepcopy(cls.PARAMS)
    if not isinstance(over, dict):
        raise ConfigError(f"{section}.params: expected a table, got {over!r}")
    if over and not params:
        raise ConfigError(
            f"{section}.params: {section}.kind = {kind!r} takes no parameters "
            f"(got {', '.join(sorted(over))})"
        )
    _merge(f"{section}.params", params, over)
    return params


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


def validate(cfg: dict[str, Any], source: str = "config", packet_based: bool = True) -> None:
    """Range checks that the type schema cannot express.

    ``packet_based``: whether the packets carry h periods of actions (scenarios with the
    filter; the defaults are checked as such), which bounds ``safety.max_open_loop``.

    Parameters
    ----------
    cfg : dict
        A merged configuration.
    source : str
        Where it came from, for the messages.
    packet_based : bool
        Whether the scenario's packets carry h periods of actions.
    """
    t, pl, rb = cfg["timing"], cfg["plant"], cfg["robot"]
    _require(t["T"] > 0, f"{source}: timing.T must be > 0")
    _require(t["N"] >= 1, f"{source}: timing.N must be >= 1")
    _require(pl["tau"] > 0 and pl["K"] != 0, f"{source}: plant.tau must be > 0 and plant.K != 0")
    _require(pl["u_max"] > 0, f"{source}: plant.u_max must be > 0")
    _require(rb["wheel_radius"] > 0 and rb["axle_length"] > 0, f"{source}: robot sizes must be > 0")
    _require(rb["substeps"] >= 1, f"{source}: robot.substeps must be >= 1")
    _require(cfg["noise"]["std"] >= 0, f"{source}: noise.std must be >= 0")
    _require(cfg["disturbance"]["rms"] >= 0, f"{source}: disturbance.rms must be >= 0")
    _require(cfg["packet"]["h"] >= 1, f"{source}: packet.h must be >= 1")
    _require(
        cfg["packet"]["dry_policy"] in ("hold", "zero"),
        f"{source}: packet.dry_policy must be hold|zero",
    )
    pk = cfg["packet"]
    _require(
        pk["plan_start"] in ("auto", "always", "never"),
        f"{source}: packet.plan_start must be auto|always|never",
    )
    _require(
        0 <= pk["arrival_quantile"] <= 1, f"{source}: packet.arrival_quantile must be in [0, 1]"
    )
    _require(0 <= pk["brake"] < pk["h"], f"{source}: packet.brake must be in [0, packet.h)")
    _require(cfg["filter"]["history"] >= 0, f"{source}: filter.history must be >= 0")
    _require(cfg["trigger"]["refresh_age"] >= 0, f"{source}: trigger.refresh_age must be >= 0")
    _require(cfg["controller"]["track_band"] >= 0, f"{source}: controller.track_band must be >= 0")
    _require(
        cfg["controller"]["windup_bound"] >= cfg["plant"]["u_max"],
        f"{source}: controller.windup_bound must be >= plant.u_max",
    )
    for d in DIRECTIONS:
        # The one definition of a link's parameters and their errors (common.link_params).
        try:
            LinkParams.from_toml(cfg["network"][d])
        except LinkParamError as e:
            raise ConfigError(f"{source}: network.{d}.{e.key}: {e}") from None
    tr = cfg["trigger"]
    for k in ("delta_s", "sigma_s", "delta_c", "sigma_c"):
        _require(tr[k] >= 0, f"{source}: trigger.{k} must be >= 0")
    _require(
        tr["max_silent"] >= 1 and tr["max_age"] >= 1,
        f"{source}: trigger.max_silent and max_age must be >= 1",
    )
    _require(
        cfg["controller"]["g2_design"] in ("eq38", "eq39"),
        f"{source}: controller.g2_design must be eq38|eq39",
    )
    _require(
        cfg["controller"]["Kp"] > 0 and cfg["controller"]["Ti"] > 0,
        f"{source}: controller.Kp and controller.Ti must be > 0",
    )
    from common.energy import check_energy_config

    errs = check_energy_config(cfg["energy"], source)
    _require(not errs, "; ".join(errs))
    pp = cfg["pure_pursuit"]
    _require(
        pp["odometry_step"] in ("T", "NT"), f"{source}: pure_pursuit.odometry_step must be T|NT"
    )
    for k in ("v_ref", "lad", "goal_tolerance"):
        _require(pp[k] > 0, f"{source}: pure_pursuit.{k} must be > 0")
    _require(pp["search_slack"] >= 0, f"{source}: pure_pursuit.search_slack must be >= 0")
    _require(
        cfg["path"]["kind"] in ("square", "staircase"),
        f"{source}: path.kind must be square|staircase",
    )
    _require(cfg["path"]["size"] > 0, f"{source}: path.size must be > 0")
    _require(cfg["network"]["compute_delay"] >= 0, f"{source}: network.compute_delay must be >= 0")
    fc = cfg["filter"]
    _require(
        fc["W_scale"] > 0 and fc["q_motor"] >= 0,
        f"{source}: filter.W_scale must be > 0 and filter.q_motor >= 0",
    )
    _require(cfg["run"]["t_max"] > 0, f"{source}: run.t_max must be > 0")
    sf = cfg["safety"]
    _require(sf["max_open_loop"] > 0, f"{source}: safety.max_open_loop must be > 0")
    _require(sf["ramp_time"] > 0, f"{source}: safety.ramp_time must be > 0")
    if packet_based:
        hNT = cfg["packet"]["h"] * t["N"] * t["T"]
        _require(
            sf["max_open_loop"] <= hNT + 1e-9,
            f"{source}: safety.max_open_loop = {sf['max_open_loop']} s exceeds the plan a "
            f"packet carries, packet.h * timing.N * timing.T = {hNT:g} s",
        )
    _require(cfg["run"]["laps"] >= 1, f"{source}: run.laps must be >= 1")
    _require(
        cfg["run"]["laps"] == 1 or cfg["path"]["kind"] == "square",
        f"{source}: run.laps > 1 needs a closed path (path.kind = \"square\")",
    )
    _require(cfg["run"]["cost_period"] > 0, f"{source}: run.cost_period must be > 0")


def run_t_max(cfg: dict[str, Any]) -> float:
    """The whole run's give-up time, s: run.t_max per lap, times run.laps.

    Parameters
    ----------
    cfg : dict
        A configuration.

    Returns
    -------
    float
        ``run.t_max * run.laps``, s.
    """
    return cfg["run"]["t_max"] * cfg["run"]["laps"]


@dataclass(frozen=True)
class Scenario:
    """A named preset resolved against the configuration."""

    name: str
    description: str
    control: str
    filter: bool
    event_triggered: bool
    noise: bool
    disturbance: bool
    network: bool
    cfg: dict[str, Any]  # the configuration with the scenario's overrides applied


def resolve_scenario(cfg: dict[str, Any], name: str) -> Scenario:
    """Scenario ``name`` (a-e of section 5, or the user's) with its overrides applied and
    the result validated; an unknown name raises :class:`ConfigError` listing the known.

    Parameters
    ----------
    cfg : dict
        A configuration from :func:`load_config`.
    name : str
        The scenario's name (a key of ``[scenarios]``).

    Returns
    -------
    Scenario
        The scenario, its ``cfg`` with the overrides applied.
    """
    if name not in cfg["scenarios"]:
        raise ConfigError(
            f"unknown scenario {name!r} (known: {', '.join(sorted(cfg['scenarios']))})"
        )
    sc = cfg["scenarios"][name]
    eff = copy.deepcopy(cfg)
    # A plug-in's parameters (e.g. "estimator.params.set_scale") apply after its kind: a
    # scenario that picks another kind sets that plug-in's parameters.
    dotted = [(k, v) for k, v in sc.items() if "." in k]
    later = [(k, v) for k, v in dotted if _plugin_param(k)]
    for key, v in dotted:
        if not _plugin_param(key):
            node, leaf = _get_dotted(eff, key)
            node[leaf] = _check_value(f"scenarios.{name}.{key}", node[leaf], v)
    # A scenario that picks another kind gets that plug-in's default parameters.
    changed = [s for s in PLUGIN_SECTIONS if eff[s]["kind"] != cfg[s]["kind"]]
    if changed:
        kept = {s: eff[s]["params"] for s in PLUGIN_SECTIONS if s not in changed}
        try:
            _fill_plugin_params(eff, kept)
        except ConfigError as e:
            raise ConfigError(f"scenarios.{name}: {e}") from None
    for key, v in later:
        try:
            node, leaf = _get_dotted(eff, key)
        except ConfigError:
            section = key.split(".", 1)[0]
            raise ConfigError(
                f"scenarios.{name}.{key}: {section}.kind = {eff[section]['kind']!r} has no "
                f"such parameter (it takes: {', '.join(eff[section]['params']) or 'none'})"
            ) from None
        node[leaf] = _check_value(f"scenarios.{name}.{key}", node[leaf], v)
    validate(eff, f"scenario {name}", packet_based=sc["filter"])
    return Scenario(
        name=name,
        cfg=eff,
        **{k: sc[k] for k in SCENARIO_KEYS},
    )


def _plugin_param(key: str) -> bool:
    """Whether a dotted key is a plug-in's parameter (``<section>.params.<name>``)."""
    parts = key.split(".")
    return len(parts) >= 3 and parts[0] in PLUGIN_SECTIONS and parts[1] == "params"


def with_overrides(
    cfg: dict[str, Any], name: str, overrides: dict[str, Any]
) -> dict[str, Any]:
    """A copy of ``cfg`` whose scenario ``name`` also sets the dotted keys of ``overrides``.

    They apply after the scenario's own overrides (so ``timing.N`` beats scenario b's),
    the same way in virtual time and in a config file written with :func:`dump_toml` for
    the wall-clock processes. Each key and value is checked here: an unknown key, a value
    of the wrong type or out of range is a :class:`ConfigError` that names it.

    Parameters
    ----------
    cfg : dict
        A configuration.
    name : str
        The scenario whose overrides grow.
    overrides : dict
        Dotted keys (``network.sc.loss``) and their values.

    Returns
    -------
    dict
        The new configuration (``cfg`` is left as it was).
    """
    if name not in cfg["scenarios"]:
        raise ConfigError(
            f"unknown scenario {name!r} (known: {', '.join(sorted(cfg['scenarios']))})"
        )
    out = copy.deepcopy(cfg)
    for key, v in overrides.items():
        if key in SCENARIO_KEYS or "." not in key:
            raise ConfigError(f"'{key}' is not a dotted configuration key (e.g. network.sc.loss)")
        if _plugin_param(key):
            # Checked by resolve_scenario, against the parameters of the kind it selects.
            out["scenarios"][name][key] = v
            continue
        try:
            node, leaf = _get_dotted(out, key)
        except ConfigError:
            raise ConfigError(f"unknown configuration key '{key}'") from None
        _check_value(key, node[leaf], v)
        out["scenarios"][name][key] = v
    try:
        resolve_scenario(out, name)
    except ConfigError as e:
        what = ", ".join(f"{k} = {v!r}" for k, v in overrides.items())
        raise ConfigError(f"{what}: {e}") from None
    return out


def dump_toml(cfg: dict[str, Any]) -> str:
    """A TOML rendering of a configuration (for `wsn-ugv config`).

    Parameters
    ----------
    cfg : dict
        A configuration.

    Returns
    -------
    str
        Its TOML text.
    """

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines: list[str] = []

    def name(k: str) -> str:
        return f'"{k}"' if not k.replace("_", "").replace("-", "").isalnum() else k

    def section(prefix: str, d: dict[str, Any]) -> None:
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
        if scalars or (prefix and not d):  # an empty table too (a plug-in's params)
            lines.append(f"[{prefix}]")
            for k, v in scalars.items():
                key = f'"{k}"' if "." in k else k
                lines.append(f"{key} = {val(v)}")
            lines.append("")
        for k, v in d.items():
            if isinstance(v, dict):
                section(f"{prefix}.{name(k)}" if prefix else name(k), v)

    section("", cfg)
    return "\n".join(lines)
