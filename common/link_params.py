"""The parameters of one direction of the emulated network, declared once.

:class:`LinkParams` is the single definition of what an impairment is: each field carries its
unit, its range and its meaning (:class:`Param`), and one validator (:meth:`LinkParams.check`)
gives one error text for a bad value, whichever door it came through. Every surface derives
from it:

* the flags of ``netem`` (``--eta``, ``--sc-eta`` ...) and of ``netem-ctl``
  (:meth:`LinkParams.add_arguments`, :meth:`LinkParams.from_args`);
* the ``[network.sc]``/``[network.ca]`` tables of the configuration
  (:meth:`LinkParams.from_toml`, the keys of ``common/defaults.toml``);
* the fields of ``netem-ctl``'s ``set`` request and the engine's checks of them
  (:meth:`LinkParams.changes_from_json`, :data:`SET_FIELDS`);
* the proxy flags the demo re-emits from a configuration (:meth:`LinkParams.to_argv`);
* the simulator's links (``netem.link.link_from_params``).

A new impairment is one field here (plus the stage of :mod:`netem.stages` that declares it and
its default in ``defaults.toml``), with the same error text everywhere (docs/modules.md).
Standard library only: ``netem-ctl`` imports it and must start fast.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar

from common.errors import ConfigError
from common.limits import MAX_SECONDS

__all__ = [
    "LinkParams", "LinkParamError", "Param", "param", "OFF", "MODES", "SET_FIELDS", "DIRECTIONS",
]

#: What a flag takes to turn an optional part off (``--cap none``); ``null`` in JSON.
OFF = "none"
#: The delay-trace modes (:mod:`netem.delay_trace`).
MODES = ("replay", "sample")
#: The two directions of the paper's loop: sensor -> controller, controller -> actuator.
DIRECTIONS = ("sc", "ca")
_OFF_WORDS = ("none", "off", "")


class LinkParamError(ConfigError):
    """A bad link parameter; ``name`` is the :class:`LinkParams` field, ``key`` the TOML key
    the value came from (``ge_p`` for the first value of ``gemodel``)."""

    def __init__(self, name: str, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.name = name
        self.key = key or name


# -- the one validator of each kind of value ---------------------------------------------------


def _number(name: str, label: str, v: Any) -> float:  # noqa: ANN401 - any decoded value
    # The value is shown as a float in range errors (1 and 1.0 alike), so JSON's 1, TOML's
    # 1.0 and the flag's "1" give the same text.
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise LinkParamError(name, f"{label} must be a number, got {v!r}")
    return float(v)


def _seconds(name: str) -> Callable[[Any], float]:
    def check(v: Any) -> float:  # noqa: ANN401
        f = _number(name, name, v)
        if not (math.isfinite(f) and 0.0 <= f <= MAX_SECONDS):
            raise LinkParamError(name, f"{name} must be in [0, {MAX_SECONDS:g}] s (eq. (2)), "
                                       f"got {f!r}")
        return f
    return check


def _check_cap(v: Any) -> float | None:  # noqa: ANN401
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise LinkParamError("cap", f"cap must be a number or null ({OFF} on the command "
                                    f"line), got {v!r}")
    f = float(v)
    if not (math.isfinite(f) and 0.0 < f <= MAX_SECONDS):
        raise LinkParamError("cap", f"cap must be in (0, {MAX_SECONDS:g}] s (eq. (2), "
                                    f"truncated) or null, got {f!r}")
    return f


def _check_loss(v: Any) -> float:  # noqa: ANN401
    f = _number("loss", "loss probability", v)
    # p = 1 is excluded by eqs. (3)-(4): a link that never delivers is no network.
    if not (math.isfinite(f) and 0.0 <= f < 1.0):
        raise LinkParamError("loss", f"loss probability must be in [0, 1) (eqs. (3)-(4)), "
                                     f"got {f!r}")
    return f


def _check_duplicate(v: Any) -> float:  # noqa: ANN401
    f = _number("duplicate", "duplication probability", v)
    if not (math.isfinite(f) and 0.0 <= f <= 1.0):
        raise LinkParamError("duplicate", f"duplication probability must be in [0, 1], "
                                          f"got {f!r}")
    return f


_GE_NAMES = ("p", "r", "1-h", "1-k")
_GE_KEYS = ("ge_p", "ge_r", "ge_1h", "ge_1k")


def _check_gemodel(v: Any) -> tuple[float, float, float, float] | None:  # noqa: ANN401
    """tc netem's ``loss gemodel p r 1-h 1-k`` as probabilities; 1 to 4 values with tc's
    defaults (r = 1-p, 1-h = 1, 1-k = 0); None: off."""
    if v is None:
        return None
    if isinstance(v, str | bytes) or not isinstance(v, Sequence) or not 1 <= len(v) <= 4:
        raise LinkParamError("gemodel", "gemodel must be a list of 1 to 4 probabilities "
                                        f"(p, r, 1-h, 1-k) or null, got {v!r}")
    vals: list[float] = []
    for x, n, key in zip(v, _GE_NAMES, _GE_KEYS, strict=False):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise LinkParamError("gemodel", f"gemodel {n} must be a number, got {x!r}", key)
        if not (math.isfinite(x) and 0.0 <= x <= 1.0):
            raise LinkParamError("gemodel", f"gemodel {n} must be a probability in [0, 1], "
                                            f"got {float(x)!r}", key)
        vals.append(float(x))
    p = vals[0]
    r = vals[1] if len(vals) > 1 else 1.0 - p
    h = vals[2] if len(vals) > 2 else 1.0
    k = vals[3] if len(vals) > 3 else 0.0
    if p > 0 and r == 0 and h == 1.0:
        # Like p = 1 for eqs. (3)-(4): a link that ends up never delivering is no network.
        raise LinkParamError("gemodel", "gemodel r = 0 with 1-h = 1: the bad state would lose "
                                        "everything forever (use r > 0)", "ge_r")
    if k == 1.0 and (p == 0 or h == 1.0):
        raise LinkParamError("gemodel", "gemodel 1-k = 1: the link would never deliver",
                             "ge_1k")
    return (p, r, h, k)


#: The largest rate of the rate stage, kbit/s (100 Gbit/s: beyond any link this emulates).
MAX_RATE_KBIT = 1e8
#: The largest queue of the rate stage, datagrams.
MAX_QUEUE_PACKETS = 1_000_000


def _check_rate(v: Any) -> float | None:  # noqa: ANN401
    if v is None:
        return None
    f = _number("rate_kbit", "rate_kbit", v)
    if not (math.isfinite(f) and 0.0 < f <= MAX_RATE_KBIT):
        raise LinkParamError("rate_kbit", f"rate_kbit must be in (0, {MAX_RATE_KBIT:g}] kbit/s "
                                          f"or null ({OFF} on the command line), got {f!r}")
    return f


def _check_queue(v: Any) -> int | None:  # noqa: ANN401
    if v is None:
        return None
    # A whole number of datagrams: 10 and 10.0 alike (TOML and JSON may spell it either way).
    if isinstance(v, bool) or not isinstance(v, int | float) or not float(v).is_integer():
        raise LinkParamError("queue_packets", f"queue_packets must be a whole number of "
                                              f"datagrams or null, got {v!r}")
    n = int(v)
    if not 1 <= n <= MAX_QUEUE_PACKETS:
        raise LinkParamError("queue_packets", f"queue_packets must be in [1, "
                                              f"{MAX_QUEUE_PACKETS}] datagrams or null, got {n}")
    return n


def _check_delay_trace(v: Any) -> str | None:  # noqa: ANN401
    if v is not None and (not isinstance(v, str) or not v):
        raise LinkParamError("delay_trace", f"delay_trace must be a file name or null, "
                                            f"got {v!r}")
    return v


def _check_mode(v: Any) -> str:  # noqa: ANN401
    if v not in MODES:
        raise LinkParamError("delay_trace_mode", f"delay_trace_mode must be one of "
                                                 f"{', '.join(MODES)}, got {v!r}")
    return v


# -- the command line's spelling of each kind of value ------------------------------------------


def _float_text(label: str, name: str, text: str, percent: bool = False) -> float:
    t = text.strip()
    scale = 1.0
    if percent and t.endswith("%"):
        t, scale = t[:-1], 0.01
    try:
        return float(t) * scale
    except ValueError:
        raise LinkParamError(name, f"{label} must be a number, got {text!r}") from None


def _parse_cap(text: str) -> float | str:
    return OFF if text.strip().lower() in _OFF_WORDS else _float_text("cap", "cap", text)


def _parse_off_or(label: str, name: str) -> Callable[[str], float | str]:
    def parse(text: str) -> float | str:
        return OFF if text.strip().lower() in _OFF_WORDS else _float_text(label, name, text)
    return parse


def _parse_gemodel(text: str) -> list[float] | str:
    if text.strip().lower() in ("none", "off"):
        return OFF
    parts = [x for x in text.replace(" ", ",").split(",") if x]
    if not 1 <= len(parts) <= 4:
        raise LinkParamError("gemodel", "gemodel must be a list of 1 to 4 probabilities "
                                        f"(p, r, 1-h, 1-k) or null, got {text!r}")
    return [_float_text(f"gemodel {n}", "gemodel", x, percent=True)
            for x, n in zip(parts, _GE_NAMES, strict=False)]


def _parse_delay_trace(text: str) -> str:
    # The path is the caller's: made absolute here, where its working directory is.
    if text.strip().lower() in ("none", "off"):
        return OFF
    path = os.path.abspath(text)
    if not os.path.isfile(path):
        raise LinkParamError("delay_trace", f"delay_trace: no such file {text!r}")
    return path


@dataclass(frozen=True)
class Param:
    """How one :class:`LinkParams` field is checked, spelled and documented."""

    unit: str
    """The unit of the value ("s", "probability", "file", ...)."""
    range: str
    """The values it takes, in words (as the help and the docs show them)."""
    meaning: str
    """What it does, for the help of the flags."""
    check: Callable[[Any], Any]
    """The one validator: the decoded value (JSON/TOML/parsed flag) -> the field's value,
    or :class:`LinkParamError` with the one error text."""
    parse: Callable[[str], Any]
    """The command line's text -> a decoded value (or :data:`OFF`), for :attr:`check`."""
    metavar: str
    """The flags' metavar."""
    paper: bool = False
    """One of the paper's parameters (eqs. (2)-(4)): in the flags' first group, and always
    re-emitted by :meth:`LinkParams.to_argv`."""
    emit_with: str | None = None
    """Re-emit only while this other field is on (the trace's mode with the trace)."""
    toml_off: Any = None
    """The TOML value that means None (TOML has no null): ``""`` for a file, 0 for a rate."""


def param(default: Any, **kw: Any) -> Any:  # noqa: ANN401 - a dataclass field
    """A :class:`LinkParams` field: its ``default`` and its :class:`Param` (``kw``). A new
    impairment is one more ``name: type = param(...)`` (in a subclass, or here).

    Parameters
    ----------
    default : Any
        The field's default value.
    **kw : Any
        The :class:`Param` attributes (unit, range, check, parse, meaning ...).

    Returns
    -------
    dataclasses.Field
        The dataclass field, its :class:`Param` in the metadata.
    """
    return field(default=default, metadata={"param": Param(**kw)})


@dataclass(frozen=True)
class LinkParams:
    """The parameters of one direction of the emulated network (section 2.1 of the paper,
    and the impairments beyond it of docs/design.md, "Impairments").

    Constructing one validates it (:meth:`check` for each field, then the checks between
    fields); a bad value raises :class:`LinkParamError`. The defaults are an ideal link: no
    delay, no cap, no loss, no impairment.

    Attributes
    ----------
    eta : float
        Minimum delay eta of the shifted exponential, eq. (2); seconds in [0, 3600].
    phi : float
        Exponential scale phi of eq. (2) (mean delay eta + phi, variance phi^2); seconds in
        [0, 3600].
    cap : float or None
        Truncation of eq. (2) (conditioned on tau <= cap, not clamped); seconds in
        (eta, 3600], None for no cap.
    loss : float
        Bernoulli dropout probability p of eqs. (3)-(4); in [0, 1).
    gemodel : tuple of 4 floats or None
        Gilbert-Elliott burst loss on top of ``loss``, tc netem's ``loss gemodel p r 1-h
        1-k`` as probabilities, each in [0, 1] (r > 0 when 1-h = 1; 1-k < 1 unless the bad
        state delivers); None: off.
    duplicate : float
        Probability that a delivered datagram is delivered a second time, after a delay of
        its own; in [0, 1].
    delay_trace : str or None
        CSV of one-way delays replacing eq. (2) (:mod:`netem.delay_trace`); None: eq. (2).
    delay_trace_mode : str
        ``replay`` the trace in order (wrapping) or ``sample`` it uniformly (seeded).
    rate_kbit : float or None
        The rate stage's serialisation rate, tc netem's ``rate``: a datagram of ``size``
        bytes occupies the link ``size * 8 / rate`` after its delay, in arrival order
        (:class:`netem.stages.RateStage`); kbit/s in (0, 1e8], None: no rate limit.
    queue_packets : int or None
        tc netem's ``limit``: a datagram arriving while the rate stage holds this many is
        tail-dropped; datagrams in [1, 1e6], None: unbounded.
    """

    eta: float = param(0.0, unit="s", range=f"[0, {MAX_SECONDS:g}]", check=_seconds("eta"),
                       parse=lambda t: _float_text("eta", "eta", t), metavar="S", paper=True,
                       meaning="minimum delay eta of eq. (2), seconds")
    phi: float = param(0.0, unit="s", range=f"[0, {MAX_SECONDS:g}]", check=_seconds("phi"),
                       parse=lambda t: _float_text("phi", "phi", t), metavar="S", paper=True,
                       meaning="exponential scale phi of eq. (2), seconds (mean delay "
                               "eta+phi)")
    cap: float | None = param(None, unit="s", range=f"(eta, {MAX_SECONDS:g}] or none",
                              check=_check_cap, parse=_parse_cap, metavar="S", paper=True,
                              meaning="truncate the delay of eq. (2) at S seconds "
                                      "(conditioned, not clamped), or 'none'")
    loss: float = param(0.0, unit="probability", range="[0, 1)", check=_check_loss,
                        parse=lambda t: _float_text("loss probability", "loss", t),
                        metavar="P", paper=True,
                        meaning="dropout probability of eqs. (3)-(4), in [0, 1)")
    gemodel: tuple[float, float, float, float] | None = param(
        None, unit="probabilities", range="each in [0, 1], or none", check=_check_gemodel,
        parse=_parse_gemodel, metavar="P[,R[,1-H[,1-K]]]",
        meaning="Gilbert-Elliott burst loss, tc netem's 'loss gemodel p r 1-h 1-k' as "
                "probabilities (or N%%): p good->bad, r bad->good (default 1-p), 1-h loss in "
                "bad (default 1), 1-k loss in good (default 0); mean burst 1/r; on top of "
                "--loss; 'none' turns it off")
    duplicate: float = param(
        0.0, unit="probability", range="[0, 1]", check=_check_duplicate,
        parse=lambda t: _float_text("duplication probability", "duplicate", t, percent=True),
        metavar="P",
        meaning="duplicate each delivered datagram with probability P (or N%%); the copy has "
                "its own delay; 0 turns it off")
    delay_trace: str | None = param(
        None, unit="file", range="a CSV file, or none", check=_check_delay_trace,
        parse=_parse_delay_trace, metavar="FILE", toml_off="",
        meaning="replace eq. (2) by the one-way delays of a CSV (delay_ns, delay_ms or "
                "delay_s column; a netem.csv of an earlier run works: dropped rows skipped, "
                "seq order), or 'none' to go back to eq. (2)")
    delay_trace_mode: str = param(
        "replay", unit="", range="|".join(MODES), check=_check_mode, parse=str.strip,
        metavar="|".join(MODES), emit_with="delay_trace",
        meaning="replay the trace in order, wrapping (default), or sample it uniformly "
                "(seeded)")
    rate_kbit: float | None = param(
        None, unit="kbit/s", range=f"(0, {MAX_RATE_KBIT:g}] or none", check=_check_rate,
        parse=_parse_off_or("rate_kbit", "rate_kbit"), metavar="KBIT", toml_off=0.0,
        meaning="limit the link to KBIT kbit/s, tc netem's 'rate': each datagram then takes "
                "size*8/rate after its delay, in arrival order (no reordering); 'none' (or "
                "0 in the config) turns it off")
    queue_packets: int | None = param(
        None, unit="datagrams", range=f"[1, {MAX_QUEUE_PACKETS}] or none", check=_check_queue,
        parse=_parse_off_or("queue_packets", "queue_packets"), metavar="N", toml_off=0,
        meaning="tc netem's 'limit': tail-drop a datagram that arrives while the link holds N "
                "(delayed or queued for the rate); 'none' (or 0 in the config) is unbounded")

    #: TOML keys that are not the field's name (one field, several keys).
    TOML_KEYS: ClassVar[dict[str, tuple[str, ...]]] = {"gemodel": _GE_KEYS}

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, self.check(f.name, getattr(self, f.name)))
        if self.cap is not None and not self.cap > self.eta:
            raise LinkParamError("cap", "cap must be greater than eta (the support of eq. (2) "
                                        f"starts at eta), got cap={self.cap!r} <= "
                                        f"eta={self.eta!r}")

    # -- the schema ------------------------------------------------------------------------

    @classmethod
    def params(cls) -> dict[str, Param]:
        """Each field's :class:`Param`, in declaration order.

        Returns
        -------
        dict of str to Param
            Field name -> its declaration.
        """
        return {f.name: f.metadata["param"] for f in fields(cls)}

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The field names: also the JSON keys of ``set`` and of a link's config.

        Returns
        -------
        tuple of str
            The field names, in declaration order.
        """
        return tuple(f.name for f in fields(cls))

    @classmethod
    def check(cls, name: str, value: Any) -> Any:  # noqa: ANN401
        """The one validator of field ``name``: its value, or :class:`LinkParamError`.

        Parameters
        ----------
        name : str
            A field name.
        value : Any
            The value to check.

        Returns
        -------
        Any
            The value, normalized (a float for a number ...).
        """
        return cls.params()[name].check(value)

    def changed(self, **changes: Any) -> LinkParams:  # noqa: ANN401
        """A copy with ``changes``, validated as a whole (cap > eta ...).

        Parameters
        ----------
        **changes : Any
            Field names and their new values.

        Returns
        -------
        LinkParams
            The new parameters (this object is frozen and unchanged).
        """
        return replace(self, **changes)

    # -- TOML ([network.sc], [network.ca]) --------------------------------------------------

    @classmethod
    def toml_keys(cls, name: str) -> tuple[str, ...]:
        """The TOML keys of field ``name``.

        Parameters
        ----------
        name : str
            A field name.

        Returns
        -------
        tuple of str
            Its keys in a ``[network.<d>]`` table (several for ``gemodel``).
        """
        return cls.TOML_KEYS.get(name, (name,))

    @classmethod
    def from_toml(cls, table: dict[str, Any]) -> LinkParams:
        """From a ``[network.<d>]`` table (types already checked against the defaults):
        ``cap`` a number, ``ge_p`` ... ``ge_1k`` for ``gemodel`` (off while ge_p = 0 and
        ge_1k = 0), a field's :attr:`Param.toml_off` for None (``delay_trace = ""``,
        ``rate_kbit = 0``). Keys that are not link parameters are
        ignored.

        Parameters
        ----------
        table : dict
            A ``[network.<d>]`` table.

        Returns
        -------
        LinkParams
            The direction's parameters, validated (:class:`LinkParamError` names the key).
        """
        kw: dict[str, Any] = {}
        for name in cls.names():
            keys = cls.toml_keys(name)
            if not all(k in table for k in keys):
                continue
            if name == "gemodel":
                ge = [table[k] for k in keys]
                kw[name] = ge
                cls.check(name, ge)  # the error names its key (ge_r ...) before "off" hides it
                if ge[0] == 0 and ge[3] == 0:
                    kw[name] = None
            else:
                off = cls.params()[name].toml_off
                v = table[name]
                kw[name] = None if off is not None and v == off else v
        return cls(**kw)

    def to_toml(self) -> dict[str, Any]:
        """The ``[network.<d>]`` keys of these parameters (inverse of :meth:`from_toml`).

        Returns
        -------
        dict
            The ``[network.<d>]`` keys and values.
        """
        out: dict[str, Any] = {}
        for name in self.names():
            v = getattr(self, name)
            if name == "gemodel":
                out.update(zip(_GE_KEYS, v if v is not None else (0.0, 1.0, 1.0, 0.0),
                               strict=True))
            else:
                off = self.params()[name].toml_off
                out[name] = off if v is None and off is not None else v
        return out

    # -- JSON (netem-ctl's set request, a link's config) -------------------------------------

    @classmethod
    def changes_from_json(cls, req: dict[str, Any]) -> dict[str, Any]:
        """The fields ``req`` sets, each checked alone (:meth:`check`); the request's other
        keys are the caller's. ``null`` turns an optional part off.

        Parameters
        ----------
        req : dict
            A control request (``set`` of ``netem-ctl``).

        Returns
        -------
        dict
            The checked field values it sets.
        """
        out: dict[str, Any] = {}
        for name in cls.names():
            if name in req:
                out[name] = cls.check(name, req[name])
        return out

    @classmethod
    def from_json(cls, config: dict[str, Any]) -> LinkParams:
        """From a link's config (``netem.link.Link.config``; keys it lacks take defaults).

        Parameters
        ----------
        config : dict
            A link's config as JSON.

        Returns
        -------
        LinkParams
            The parameters, validated.
        """
        kw = {n: config[n] for n in cls.names() if n in config}
        if kw.get("delay_trace_mode") is None:
            kw.pop("delay_trace_mode", None)
        return cls(**kw)

    # -- the command line ------------------------------------------------------------------

    @classmethod
    def flag(cls, name: str, prefix: str | None = None) -> str:
        """The flag of field ``name`` (``--delay-trace``; ``--sc-delay-trace`` with a
        prefix).

        Parameters
        ----------
        name : str
            A field name.
        prefix : str or None
            The direction's flag prefix (``sc``, ``ca``), or None.

        Returns
        -------
        str
            The flag, with its dashes.
        """
        return "--" + (f"{prefix}-" if prefix else "") + name.replace("_", "-")

    @classmethod
    def arg_type(cls, name: str) -> Callable[[str], Any]:
        """The argparse type of field ``name``: its text, checked by :meth:`check` (the
        error is argparse's, exit status 2); :data:`OFF` for 'none'.

        Parameters
        ----------
        name : str
            A field name.

        Returns
        -------
        callable
            The ``type=`` of its argparse argument.
        """
        p = cls.params()[name]

        def parse(text: str) -> Any:  # noqa: ANN401
            try:
                v = p.parse(text)
                if v != OFF:
                    v = p.check(v)
            except LinkParamError as e:
                raise argparse.ArgumentTypeError(str(e)) from None
            return list(v) if isinstance(v, tuple) else v

        parse.__name__ = name  # argparse names the type in some messages
        return parse

    @classmethod
    def add_arguments(
        cls,
        group: Any,  # noqa: ANN401 - an ArgumentParser or argument group
        names: Sequence[str] | None = None,
        prefixes: Sequence[str] = (),
        help_prefix: str = "",
    ) -> None:
        """Add the flags of ``names`` (default all fields) to ``group``: ``--<name>`` with
        the field's meaning as help, then ``--<prefix>-<name>`` for each of ``prefixes``.
        Every flag defaults to None (not given).

        Parameters
        ----------
        group : argparse._ArgumentGroup or argparse.ArgumentParser
            Where the flags go.
        names : sequence of str or None
            The fields (None: all of them).
        prefixes : sequence of str
            The direction prefixes of the per-direction flags.
        help_prefix : str
            Text before each prefixed flag's help.
        """
        for name in names if names is not None else cls.names():
            p = cls.params()[name]
            group.add_argument(cls.flag(name), type=cls.arg_type(name), metavar=p.metavar,
                               help=help_prefix + p.meaning)
        for d in prefixes:
            for name in names if names is not None else cls.names():
                p = cls.params()[name]
                group.add_argument(cls.flag(name, d), type=cls.arg_type(name),
                                   metavar=p.metavar, help=f"{name} for {d}")

    @classmethod
    def given(cls, args: argparse.Namespace, prefix: str | None = None) -> dict[str, Any]:
        """The fields whose flags were given (``--<prefix>-<name>`` before ``--<name>``),
        :data:`OFF` as None.

        Parameters
        ----------
        args : argparse.Namespace
            The parsed flags.
        prefix : str or None
            The direction's prefix, or None for the plain flags alone.

        Returns
        -------
        dict
            The given fields and their values.
        """
        out: dict[str, Any] = {}
        for name in cls.names():
            v = getattr(args, f"{prefix}_{name}", None) if prefix else None
            if v is None:
                v = getattr(args, name, None)
            if v is not None:
                out[name] = None if v == OFF else v
        return out

    @classmethod
    def from_args(cls, args: argparse.Namespace, prefix: str | None = None) -> LinkParams:
        """One direction's parameters from the flags: the ``--<prefix>-*`` ones, else the
        plain ones, else the defaults.

        Parameters
        ----------
        args : argparse.Namespace
            The parsed flags.
        prefix : str or None
            The direction's prefix (``sc``, ``ca``), or None.

        Returns
        -------
        LinkParams
            The direction's parameters, validated as a whole.
        """
        return cls(**cls.given(args, prefix))

    def to_argv(self, prefix: str | None = None) -> list[str]:
        """The flags that give these parameters to ``netem`` (:meth:`from_args` inverts it):
        the paper's always, the others only when they differ from the default (so a run
        without impairments has the command line it had before they existed).

        Parameters
        ----------
        prefix : str or None
            The direction's prefix (``sc``, ``ca``), or None for the plain flags.

        Returns
        -------
        list of str
            The flags and their values.
        """
        out: list[str] = []
        defaults = type(self)()
        for name, p in self.params().items():
            v = getattr(self, name)
            if p.emit_with is not None:
                on = getattr(self, p.emit_with) != getattr(defaults, p.emit_with)
            else:
                on = p.paper or v != getattr(defaults, name)
            if not on:
                continue
            if v is None:
                text = OFF
            elif isinstance(v, tuple):
                text = ",".join(map(repr, v))
            elif isinstance(v, float):
                text = repr(v)
            else:
                text = str(v)
            out += [self.flag(name, prefix), text]
        return out


#: The fields a ``set`` request of ``netem-ctl`` may carry (besides ``cmd`` and
#: ``direction``): every :class:`LinkParams` field, under its name.
SET_FIELDS = LinkParams.names()
