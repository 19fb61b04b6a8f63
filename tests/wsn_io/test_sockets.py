"""wsn_io.sockets: the kernel's receive stamp as a datagram's arrival time."""

import socket
import struct

from wsn_io.sockets import SO_TIMESTAMPNS, kernel_time_ns

S = 1_000_000_000


def _anc(t_realtime_ns: int) -> list[tuple[int, int, bytes]]:
    return [(socket.SOL_SOCKET, SO_TIMESTAMPNS,
             struct.pack("@qq", t_realtime_ns // S, t_realtime_ns % S))]


def test_the_stamp_is_the_arrival_on_the_monotonic_clock():
    off = 1_700_000_000 * S  # realtime - monotonic
    now = 5_000 * S
    assert kernel_time_ns(_anc(off + now - 3_000_000), now, off) == now - 3_000_000
    assert kernel_time_ns(_anc(off + now), now, off) == now


def test_no_stamp_or_one_from_a_stepped_clock_is_the_read_s_own_time():
    off = 1_700_000_000 * S
    now = 5_000 * S
    assert kernel_time_ns([], now, off) == now
    # The realtime clock stepped (or the stamp is garbage): not in [now - 1 s, now].
    assert kernel_time_ns(_anc(off + now + 1), now, off) == now
    assert kernel_time_ns(_anc(off + now - S - 1), now, off) == now
    # Another control message, or a short one, is not a stamp.
    assert kernel_time_ns([(socket.SOL_SOCKET, SO_TIMESTAMPNS + 1, _anc(off + now)[0][2])],
                          now, off) == now
    assert kernel_time_ns([(socket.SOL_SOCKET, SO_TIMESTAMPNS, b"\0" * 8)], now, off) == now
