"""Example wsn-ugv plug-ins (docs/plugins.md): :class:`SendOnDelta`, a sensor trigger,
:class:`SteadyStateKF`, an estimator, and :class:`LogNormalLink`, a link model; all
registered in this package's pyproject.toml."""

from wsn_ugv_plugins_example.lognormal_link import LogNormalLink
from wsn_ugv_plugins_example.send_on_delta import SendOnDelta
from wsn_ugv_plugins_example.steady_kf import SteadyStateKF

__all__ = ["LogNormalLink", "SendOnDelta", "SteadyStateKF"]
