"""Example wsn-ugv plug-ins (docs/plugins.md): :class:`SendOnDelta`, a sensor trigger, and
:class:`SteadyStateKF`, an estimator. Registered in this package's pyproject.toml."""

from wsn_ugv_plugins_example.send_on_delta import SendOnDelta
from wsn_ugv_plugins_example.steady_kf import SteadyStateKF

__all__ = ["SendOnDelta", "SteadyStateKF"]
