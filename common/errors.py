"""The operator's errors: one base class, :class:`WsnUgvError`, and one subclass per thing an
operator can get wrong (in the manner of h11's one ``ProtocolError`` family).

Each message says what is wrong and names the fix (the flag, key or file to change, the
command to run). Each command reports any :class:`WsnUgvError` as one line on stderr, never a
traceback: ``wsn-ugv`` exits 2 (1 for an :class:`ExecutionError`, a batch that could not run
where it was sent); a process refuses its arguments with 2 as argparse does.

The classes that stand for a bad value also inherit :class:`ValueError` (and the execution
error :class:`RuntimeError`, as before), so that every ``except ValueError`` written before
this family still catches them. Programming errors (a core called out of order, an
impossible state) are not in the family: they stay asserts, ``RuntimeError`` or
``TypeError``, and a traceback is what they should give. A malformed datagram is not an
operator error either: it is counted and refused (``common.wire.WireError``).

Standard library only: ``netem-ctl`` and the argument parsers import it before NumPy.
"""

from __future__ import annotations

__all__ = [
    "CheckpointError",
    "ConfigError",
    "ExecutionError",
    "KeyFileError",
    "PluginError",
    "UsageError",
    "WsnUgvError",
]


class WsnUgvError(Exception):
    """An error the operator can fix; the message says what is wrong and what to do.

    The base of every operator error of wsn-ugv: catching it catches them all (the CLI maps
    it to one line on stderr and exit status 2).
    """


class ConfigError(WsnUgvError, ValueError):
    """A configuration file or value is invalid (a TOML key, a scenario, a link parameter, a
    delay trace); the message says where (file, section, key) and why."""


class PluginError(WsnUgvError, ValueError):
    """A plug-in is not installed, fails to load, or does not meet its contract; the
    message names the section, the kind and the entry point (``wsn-ugv plugins`` lists the
    installed ones)."""


class KeyFileError(WsnUgvError, ValueError):
    """A key or token file cannot be read or is not a key (missing, not a regular file,
    readable by others, too short, not hex); the message names the file and how to make a
    good one (``wsn-ugv keygen FILE``, ``chmod 600``)."""


class UsageError(WsnUgvError, ValueError):
    """Command-line arguments that do not go together or do not parse (flags, ``--fault``,
    ``--rerun``, an address); reported like argparse's own errors (exit status 2)."""


class CheckpointError(WsnUgvError, ValueError):
    """A checkpoint, or another file a process keeps across restarts (the boot epoch), that
    cannot be loaded or written (unreadable, not authenticated with this key, of another
    version or robot); the message names the file and what to do (start without it, or
    with the key that wrote it)."""


class ExecutionError(WsnUgvError, RuntimeError):
    """A batch of runs cannot run or go on where it was sent (the scheduler is unreachable,
    a worker differs from this process, workers were lost); the message says why and what
    to do. ``wsn-ugv`` exits 1 for it."""
