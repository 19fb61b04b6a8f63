"""The paper's controller as a plug-in (common.plugins.Controller): the dual-rate PI of
Fig. 5, (36)-(39), or the single-rate one of (46)-(47), as the scenario's ``control`` says.

Registered as ``dual_rate_pi`` in ``wsn_ugv.controllers``. Kept apart from
:mod:`base_station.dual_rate` so that loading the configuration (which reads every
selected plug-in's schema, in every process) does not import python-control.
"""

from __future__ import annotations

from typing import Any, ClassVar


class DualRatePI:
    """The entry point of the paper's controller; its gains are in the config's
    ``[controller]`` (Kp, Ti, g2_design, track_band, windup_bound)."""

    #: No ``[controller.params]``: the paper's values are in [controller] itself.
    PARAMS: ClassVar[dict[str, Any]] = {}

    @classmethod
    def from_config(cls, system: Any, params: dict[str, Any]) -> Any:  # noqa: ANN401
        """The scenario's :class:`base_station.dual_rate.DualRateController`."""
        from base_station.dual_rate import make_controller, system_design

        # One per system: the controller keeps no state of its own (the station holds its
        # ControllerState), and folding it and its tracking gain (dlqe) costs milliseconds.
        key = ("controller_obj", system.scenario.control, system.N)
        hit = system.design_cache.get(key)
        if hit is None:
            hit = make_controller(system_design(system), system.scenario.control, system.N)
            system.design_cache[key] = hit
        return hit
