"""Plug-in points: the contracts (``typing.Protocol``) a researcher's own sensor trigger,
controller trigger, estimator or link model meets, and the registry that finds them
through Python entry points (docs/plugins.md).

Each plug-in point is a config section (:data:`GROUPS`: ``sensor_trigger``,
``controller_trigger``, ``estimator``, ``controller``, ``link``) with a ``kind``, the name
of an entry point in its group (``wsn_ugv.<section>s``), and the plug-in's own
``params`` table. An
entry point names a class: ``PARAMS`` is the schema and the defaults of its ``params``
(checked by common.config like the rest of the file) and ``from_config`` builds the
instance (:class:`PluginClass`; a link's takes ``(params, direction, network)``, since
the proxy builds its links with no scenario). The paper's parts are registered the same
way, in the project's pyproject.toml, and are the defaults.

The registry only reads the installed packages' metadata and imports the object an
entry point names: no clock, no socket. It is in the floor so that a core can build its
own plug-in from its configuration (a caller may also hand one in).
"""

from __future__ import annotations

import functools
from importlib import metadata
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from common.errors import PluginError

if TYPE_CHECKING:
    import numpy as np

    from common.models import AugmentedModel, DisturbanceModel, MotorModel
    from common.path import Path


class System(Protocol):
    """What a plug-in may read of the scenario's :class:`common.system.System` (a frozen
    object; docs/plugins.md gives each attribute's unit). A protocol, not the class: the
    class needs common.config, which asks this registry for the plug-ins' schemas."""

    T: float  #: the fast period T, s
    T_ns: int  #: the same in ns
    N: int  #: sensing every NT
    h: int  #: the packet horizon, in sensing periods
    scenario: Any  #: the scenario (common.config.Scenario): its name and flags
    motor: MotorModel  #: one wheel's DC motor, eq. (44), and its ZOH at T, eq. (5)
    disturbance: DisturbanceModel  #: the input disturbance, eq. (7)
    model: AugmentedModel  #: the augmented model (8)-(10) of both wheels
    path: Path  #: the reference path, m

    @property
    def cfg(self) -> dict[str, Any]:
        """The scenario's effective configuration."""
        ...

    @property
    def pose0(self) -> tuple[float, float, float]:
        """The initial pose (x, y, theta), m and rad."""
        ...

__all__ = [
    "GROUPS",
    "PluginError",
    "SensorTrigger",
    "ControllerTrigger",
    "Estimator",
    "SilentAwareEstimator",
    "Controller",
    "LinkModel",
    "PluginClass",
    "installed",
    "load",
    "build",
]

#: Config section -> entry-point group.
GROUPS: dict[str, str] = {
    "sensor_trigger": "wsn_ugv.sensor_triggers",
    "controller_trigger": "wsn_ugv.controller_triggers",
    "estimator": "wsn_ugv.estimators",
    "controller": "wsn_ugv.controllers",
    "link": "wsn_ugv.links",
}


@runtime_checkable
class SensorTrigger(Protocol):
    """The sensor node's send decision, evaluated at every sensing instant kNT.

    The paper's (``kind = "petc"``, :class:`sensor_node.trigger.PeriodicOutputTrigger`) is the
    periodic event trigger (12)-(13) with a maximum silent interval.
    """

    def decide(self, k: int, y: np.ndarray, force: bool = False) -> bool:
        """beta_k of (13): whether sample ``k`` is sent.

        Parameters
        ----------
        k : int
            The sample index (time kNT).
        y : numpy.ndarray
            The measured wheel speeds y_k (2,), rad/s.
        force : bool
            The node needs this sample sent (no control packet yet, or the newest is
            ``trigger.refresh_age`` periods old, or the scenario is time-triggered); the
            trigger must return True and may update its state as for a send.

        Returns
        -------
        bool
            True to send the measurement.
        """
        ...


@runtime_checkable
class ControllerTrigger(Protocol):
    """The base station's send decision for a new control packet, evaluated each time a
    measurement is processed.

    The paper's (``kind = "petc"``, :class:`base_station.trigger.ControlSignalTrigger`) is
    (14)-(15) with a maximum packet age.

    Attributes
    ----------
    u_bar : numpy.ndarray or None
        The first action of the last packet sent, (14) (None before the first). The
        base station's checkpoint saves and restores it, so a resumed station decides
        as the one that stopped.
    """

    u_bar: np.ndarray | None

    def decide(self, u_first: np.ndarray, actuator_age: int | None) -> bool:
        """gamma_k of (15): whether the new packet is sent.

        Parameters
        ----------
        u_first : numpy.ndarray
            The new packet's first action (2,), V.
        actuator_age : int or None
            How many sensing periods old the packet the actuator plays is (None: it plays
            none yet; the paper's trigger then always sends).

        Returns
        -------
        bool
            True to send the packet. In a time-triggered scenario the station sends
            whatever this returns.
        """
        ...


@runtime_checkable
class Estimator(Protocol):
    """The base station's state estimator on the augmented model (10) at the fast period T.

    The paper's (``kind = "tvdrkf"``, :class:`base_station.tvdrkf.TVDRKF`) is the
    time-varying dual-rate Kalman filter (16)-(21). The station keeps the state and the
    history; the estimator is a function of its arguments (it may cache gains).

    Attributes
    ----------
    model : common.models.AugmentedModel
        The augmented model (10) the estimate lives on (``A``, ``B``, ``C``, ``Cbar``, ``n``).
    """

    model: AugmentedModel

    def gain(self, Nbar: int) -> np.ndarray:
        """The correction gain for a measurement N-bar fast periods after the last, K(N-bar)
        of (18). The station calls it once per N-bar at start-up (to warm a cache).

        Parameters
        ----------
        Nbar : int
            Fast periods since the last correction (N-bar of (16)), >= 1.

        Returns
        -------
        numpy.ndarray
            The gain K(N-bar), n x 2.
        """
        ...

    def correct(
        self, x_prior: np.ndarray, y: np.ndarray, Nbar: int, mask: np.ndarray | None = None
    ) -> np.ndarray:
        """The correction (17): the a-posteriori state from the prior ``x_prior`` (n,), the
        measurement ``y`` (2,) and N-bar (16); ``mask`` (0/1 per state) limits the update.

        Parameters
        ----------
        x_prior : numpy.ndarray
            The a-priori state (n,).
        y : numpy.ndarray
            The measured wheel speeds (2,), rad/s.
        Nbar : int
            Fast periods since the last correction, (16).
        mask : numpy.ndarray or None
            0/1 per state: which states the correction may change (None: all).

        Returns
        -------
        numpy.ndarray
            The a-posteriori state (n,).
        """
        ...

    def predict(
        self, x: np.ndarray, u: np.ndarray, d_scale: np.ndarray | None = None
    ) -> np.ndarray:
        """The prediction (20): states x(k+l|k), l = 0..L ((L+1) x n), for the fast inputs
        ``u`` (L x 2); ``d_scale`` scales the disturbance's effect per step (the watchdog).

        Parameters
        ----------
        x : numpy.ndarray
            The state at the start (n,).
        u : numpy.ndarray
            The L fast-rate inputs (L x 2), V.
        d_scale : numpy.ndarray or None
            Per step, the factor on the disturbance's effect (None: 1).

        Returns
        -------
        numpy.ndarray
            The states x(k+l|k), l = 0..L, (L+1) x n.
        """
        ...

    def output(self, x: np.ndarray) -> np.ndarray:
        """(21), first line: the estimated wheel speeds C x.

        Parameters
        ----------
        x : numpy.ndarray
            States, (n,) or (m x n).

        Returns
        -------
        numpy.ndarray
            The wheel speeds C x, rad/s, (2,) or (m x 2).
        """
        ...

    def disturbance(self, x: np.ndarray) -> np.ndarray:
        """(21), second line: the estimated disturbance C-bar x, V (one per row of ``x``).

        Parameters
        ----------
        x : numpy.ndarray
            States, (n,) or (m x n).

        Returns
        -------
        numpy.ndarray
            The disturbance C-bar x, V, one per row of ``x``.
        """
        ...


@runtime_checkable
class SilentAwareEstimator(Estimator, Protocol):
    """An :class:`Estimator` that also uses the samples the sensor did not send: the
    station hands it each interval between two measurements whole, with y-bar (12) when
    the sequence numbers show that the samples between were silent (none sent, so none
    lost). The shipped one is ``kind = "silent_kf"`` (:class:`base_station.silent_kf.SilentSlotKF`).
    """

    def correct_gap(
        self,
        x0: np.ndarray,
        u: np.ndarray,
        d_scale: np.ndarray | None,
        y: np.ndarray,
        N: int,
        y_bar: np.ndarray | None,
        mask: np.ndarray | None = None,
    ) -> np.ndarray:
        """The states over the interval ((L+1) x n for the L = len(u) fast inputs ``u``,
        ``d_scale`` as for :meth:`Estimator.predict`), from the last commit ``x0`` to the
        corrected state at the arriving measurement ``y`` (the last row). ``y_bar``: the
        last sent measurement, which every sample at N, 2N, ... before the end was within
        the trigger's set (13) of; None when nothing is known of them (a loss); ``mask``
        as for :meth:`Estimator.correct`.

        Parameters
        ----------
        x0 : numpy.ndarray
            The state of the last commit (n,).
        u : numpy.ndarray
            The L fast-rate inputs over the interval (L x 2), V.
        d_scale : numpy.ndarray or None
            As for :meth:`Estimator.predict`.
        y : numpy.ndarray
            The measurement that ends the interval (2,), rad/s.
        N : int
            Fast slots per sensing period.
        y_bar : numpy.ndarray or None
            The last measurement sent before it (the trigger's y-bar of (12)), None if unknown.
        mask : numpy.ndarray or None
            As for :meth:`Estimator.correct`.

        Returns
        -------
        numpy.ndarray
            The states over the interval, (L+1) x n.
        """
        ...


@runtime_checkable
class Controller(Protocol):
    """The base station's feedback law from the wheel-speed error to the fast-rate actions,
    one sensing period NT at a time (Pure Pursuit (29)-(35) gives the reference).

    The paper's (``kind = "dual_rate_pi"``, :class:`base_station.controller_plugin.DualRatePI`) is
    the dual-rate PI of Fig. 5: G1 at NT, the hold (36), G2 at T, (37)-(39) (or the
    single-rate G_r of (46)-(47) in scenarios a and b). Its state is a
    :class:`base_station.dual_rate.ControllerState` (``g1``, ``g2``: two arrays of the
    shapes :meth:`initial_state` gives), which the station copies, replays and
    checkpoints; a plug-in keeps its state in the same two arrays.
    """

    def initial_state(self) -> Any:  # noqa: ANN401 - a ControllerState
        """The state at rest (a ``ControllerState``).

        Returns
        -------
        Any
            The controller's state at rest.
        """
        ...

    def step(self, state: Any, e: np.ndarray) -> tuple[np.ndarray, Any]:  # noqa: ANN401
        """One NT period: the error ``e`` (2,) (reference minus estimated wheel speeds,
        rad/s) in, the N fast-rate actions (N x 2, V, before the disturbance
        compensation) and the next state out; never changes ``state`` in place.

        Parameters
        ----------
        state : Any
            The controller's state at the period's start.
        e : numpy.ndarray
            The error (2,), reference minus estimated wheel speeds, rad/s.

        Returns
        -------
        tuple of (numpy.ndarray, Any)
            The N fast-rate actions (N x 2, V) and the state at the next period.
        """
        ...

    def track(self, state: Any, miss: np.ndarray) -> Any:  # noqa: ANN401
        """The state after a period whose N actions were changed by ``miss`` (N x 2: what
        the actuator played minus what :meth:`step` computed): anti-windup. Return
        ``state`` to ignore it.

        Parameters
        ----------
        state : Any
            The state :meth:`step` returned for the period.
        miss : numpy.ndarray
            What the actuator played minus what :meth:`step` computed (N x 2), V.

        Returns
        -------
        Any
            The state corrected for what was played.
        """
        ...


@runtime_checkable
class LinkModel(Protocol):
    """The delay and loss laws of one direction of the network, as inverse CDFs of
    uniform draws.

    The link (:class:`netem.link.Link`) draws one delay uniform and one loss uniform per
    datagram from its own seeded streams, dropped or not, and maps them through these, in
    blocks; so a model is a pure function of its uniforms, the same in virtual time and in
    the wall-clock proxy, and changing it never shifts the other streams. The impairments
    beyond the paper (Gilbert-Elliott, duplication, delay traces) stay the link's and
    apply on top.

    The paper's (``kind = "shifted_exp_bernoulli"``, :class:`netem.link_model.PaperLinkModel`)
    is the shifted exponential delay (2) (truncated at ``cap``) and the Bernoulli
    dropouts (3)-(4), with ``eta``, ``phi``, ``cap`` and ``loss`` from ``[network.sc]`` /
    ``[network.ca]`` (or the proxy's ``--sc-*`` / ``--ca-*`` flags).

    A link plug-in class's constructor is ``from_config(params, direction, network)``:
    ``params`` its validated ``[link.params]``, ``direction`` ``"sc"`` or ``"ca"`` (or
    the proxy's single link's name), ``network`` the direction's ``eta``, ``phi``,
    ``cap`` (None: no cap) and ``loss``.
    """

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Delays in seconds (>= 0, finite) for the delay uniforms ``u`` in [0, 1): the
        inverse CDF of the delay law, (2) for the paper's.

        Parameters
        ----------
        u : numpy.ndarray
            Uniforms in [0, 1), one per datagram.

        Returns
        -------
        numpy.ndarray
            The delays, s (>= 0, finite), of the same shape.
        """
        ...

    def drops(self, u: np.ndarray) -> np.ndarray:
        """True where dropped, for the loss uniforms ``u`` in [0, 1): (3)-(4) for the
        paper's (u > 1 - p).

        Parameters
        ----------
        u : numpy.ndarray
            Uniforms in [0, 1), one per datagram.

        Returns
        -------
        numpy.ndarray
            Booleans of the same shape: True where the datagram is lost.
        """
        ...


#: The contract each section's instances meet.
CONTRACTS: dict[str, type] = {
    "sensor_trigger": SensorTrigger,
    "controller_trigger": ControllerTrigger,
    "estimator": Estimator,
    "controller": Controller,
    "link": LinkModel,
}


class PluginClass(Protocol):
    """What an entry point names: the schema of its parameters and a constructor."""

    PARAMS: ClassVar[dict[str, Any]]

    @classmethod
    def from_config(cls, system: System, params: dict[str, Any]) -> Any:  # noqa: ANN401
        """The instance for ``system`` (the scenario's configuration and models, with
        ``system.cfg`` and ``system.scenario``) and the validated ``params`` table.

        Parameters
        ----------
        system : common.system.System
            The scenario's configuration and models.
        params : dict
            The section's ``params`` table, validated against :attr:`PARAMS`.

        Returns
        -------
        Any
            The plug-in's instance (a :data:`CONTRACTS` protocol's).
        """
        ...


@functools.cache
def _entry_points(group: str) -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=group)}


def installed() -> list[dict[str, str]]:
    """Every installed plug-in: section, group, name, ``module:object``, distribution and
    version, sorted (for ``wsn-ugv plugins``).

    Returns
    -------
    list of dict
        One dict per plug-in (keys section, group, name, value, dist, version).
    """
    rows = []
    for section, group in GROUPS.items():
        for name, ep in sorted(_entry_points(group).items()):
            dist = ep.dist
            rows.append({
                "section": section,
                "group": group,
                "name": name,
                "object": ep.value,
                "distribution": dist.metadata["Name"] if dist is not None else "",
                "version": dist.version if dist is not None else "",
            })
    return rows


def _where(section: str, kind: str, ep: metadata.EntryPoint | None = None) -> str:
    at = f" ({ep.value})" if ep is not None else ""
    return f"{section}.kind = {kind!r}{at}"


def load(section: str, kind: str) -> type:
    """The plug-in class registered as ``kind`` for ``section``; :class:`PluginError` if
    it is not installed, fails to import, or lacks ``PARAMS`` / ``from_config``.

    Parameters
    ----------
    section : str
        The config section (a key of :data:`GROUPS`).
    kind : str
        The entry-point name (``petc``, ``tvdrkf`` ...).

    Returns
    -------
    type
        The plug-in class.
    """
    if section not in GROUPS:
        raise PluginError(f"unknown plug-in point {section!r} (known: {', '.join(GROUPS)})")
    eps = _entry_points(GROUPS[section])
    ep = eps.get(kind)
    if ep is None:
        known = ", ".join(sorted(eps)) or "none"
        raise PluginError(
            f"{_where(section, kind)}: no such plug-in in entry-point group "
            f"{GROUPS[section]!r} (installed: {known}; `wsn-ugv plugins` lists them)"
        )
    try:
        obj = ep.load()
    except Exception as e:  # noqa: BLE001 - any import failure is the plug-in's, said once
        raise PluginError(
            f"{_where(section, kind, ep)}: failed to load: {type(e).__name__}: {e}"
        ) from None
    params = getattr(obj, "PARAMS", None)
    if not isinstance(params, dict) or not all(isinstance(k, str) for k in params):
        raise PluginError(f"{_where(section, kind, ep)}: has no PARAMS dict (the schema "
                          "and defaults of its parameter table)")
    if not callable(getattr(obj, "from_config", None)):
        raise PluginError(f"{_where(section, kind, ep)}: has no from_config(system, params)")
    return obj


def build(section: str, system: System) -> Any:  # noqa: ANN401 - the section's contract
    """The instance of the plug-in ``system.cfg[section]`` selects, built with its params
    and checked against the section's contract (:data:`CONTRACTS`).

    Parameters
    ----------
    section : str
        The config section (a key of :data:`GROUPS`).
    system : common.system.System
        The scenario's system; ``system.cfg[section]`` names the kind and its params.

    Returns
    -------
    Any
        The plug-in's instance, satisfying the section's protocol.
    """
    spec = system.cfg[section]
    return _build(section, spec["kind"], (system, dict(spec["params"])))


def build_link(
    kind: str, params: dict[str, Any], direction: str, network: dict[str, Any]
) -> LinkModel:
    """The :class:`LinkModel` ``kind`` for one direction (see there for the arguments),
    checked against the contract; the simulator and the proxy both build theirs here."""
    return _build("link", kind, (dict(params), direction, dict(network)))


def _build(section: str, kind: str, args: tuple) -> Any:  # noqa: ANN401
    cls = load(section, kind)
    ep = _entry_points(GROUPS[section])[kind]
    try:
        obj = cls.from_config(*args)
    except PluginError:
        raise
    except Exception as e:  # noqa: BLE001 - a plug-in's own failure, named
        raise PluginError(
            f"{_where(section, kind, ep)}: from_config failed: {type(e).__name__}: {e}"
        ) from None
    contract = CONTRACTS[section]
    if not isinstance(obj, contract):
        missing = [
            m for m in sorted(_members(contract)) if not hasattr(obj, m)
        ]
        raise PluginError(
            f"{_where(section, kind, ep)}: {type(obj).__name__} does not satisfy "
            f"common.plugins.{contract.__name__} (missing: {', '.join(missing)})"
        )
    return obj


def _members(proto: type) -> set[str]:
    names = {n for n in vars(proto) if not n.startswith("_")}
    names |= set(getattr(proto, "__annotations__", {}))
    return names
