"""The limits every layer shares, each defined once: standard library only, so that even
``netem-ctl`` can import them without NumPy."""

from __future__ import annotations

import re
from typing import Final

from common.errors import UsageError

#: Largest datagram of the wire format (``common.wire``), and the receive buffer of every
#: shell that carries it; a longer datagram is rejected as ``oversize``.
MAX_DATAGRAM: Final[int] = 16384
#: Largest UDP payload over IPv4: the bound of the netem control channel's JSON replies.
MAX_UDP_PAYLOAD: Final[int] = 65507
#: Longest delay, cap or duration a netem flag or control request accepts, seconds.
MAX_SECONDS: Final[float] = 3600.0
#: Entries in the actuator switch log that a measurement carries (and the actuator keeps).
MAX_LOG: Final[int] = 64
#: Slots, samples and sensing periods a long run keeps in memory (the station's ``keep``, the
#: virtual runner's rings); the traces and the event sinks get every one.
RING: Final[int] = 64
#: The robot-id rule: 1-64 characters of [A-Za-z0-9_.-], starting with a letter or digit;
#: also a safe Zenoh key chunk (no ``*``, ``$``, ``/``, ``#``, ``?``, ``@`` or whitespace).
ROBOT_ID_RE: Final[re.Pattern[str]] = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def validate_robot_id(robot: str) -> str:
    """Return ``robot`` if it obeys :data:`ROBOT_ID_RE`, else raise UsageError.

    Parameters
    ----------
    robot : str
        The robot id (``--robot``).

    Returns
    -------
    str
        ``robot`` itself.
    """
    if not isinstance(robot, str) or ROBOT_ID_RE.fullmatch(robot) is None:
        raise UsageError(
            f"invalid robot id {robot!r}: use 1-64 characters of [A-Za-z0-9_.-], "
            "starting with a letter or digit"
        )
    return robot
