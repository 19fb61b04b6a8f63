"""Radio and motor energy of a run: IEEE 802.15.4 framing, CSMA-CA and ACKs, CC2420 currents.

J4 (43) counts packets; a radio pays for bytes, frames, back-offs, acknowledgements and,
above all, for listening. This model turns the datagrams a node sent and received into
air time and charge, with the figures of ``[energy]`` in defaults.toml (each with its
source), so that a run reports mJ, bytes, battery life and the radio's share beside the
motors' electrical energy from the plant model (44).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

LISTEN_POLICIES = ("always_on", "duty_cycled")


@dataclass(frozen=True)
class Radio:
    """An IEEE 802.15.4 (2.4 GHz O-QPSK) transceiver and its framing, from ``[energy.radio]``."""

    voltage: float  # V
    i_tx: float  # A, transmit
    i_rx: float  # A, receive / listen
    i_idle: float  # A, crystal on, radio off
    i_sleep: float  # A, power-down
    bitrate: float  # bit/s
    symbol_s: float  # s per symbol
    phy_header: int  # preamble + SFD + PHR, bytes
    max_psdu: int  # aMaxPHYPacketSize, bytes
    mac_header: int  # MHR with short addresses and PAN ID compression, bytes
    fcs: int  # bytes
    ack_mpdu: int  # an ACK frame's MPDU (FC + seq + FCS), bytes
    ip_udp_header: int  # 6LoWPAN-compressed IPv6 + UDP header (first frame), bytes
    frag1_header: int  # 6LoWPAN FRAG1 header, bytes
    fragn_header: int  # 6LoWPAN FRAGN header, bytes
    turnaround_symbols: int  # aTurnaroundTime
    unit_backoff_symbols: int  # aUnitBackoffPeriod
    cca_symbols: int  # CCA detection time
    min_be: int  # macMinBE

    @classmethod
    def from_config(cls, cfg: dict[str, Any]) -> Radio:
        """The radio of ``cfg["energy"]["radio"]``."""
        r = cfg["energy"]["radio"]
        return cls(
            voltage=r["voltage"],
            i_tx=r["i_tx_mA"] * 1e-3,
            i_rx=r["i_rx_mA"] * 1e-3,
            i_idle=r["i_idle_mA"] * 1e-3,
            i_sleep=r["i_sleep_uA"] * 1e-6,
            bitrate=r["bitrate"],
            symbol_s=r["symbol_us"] * 1e-6,
            phy_header=r["phy_header"],
            max_psdu=r["max_psdu"],
            mac_header=r["mac_header"],
            fcs=r["fcs"],
            ack_mpdu=r["ack_mpdu"],
            ip_udp_header=r["ip_udp_header"],
            frag1_header=r["frag1_header"],
            fragn_header=r["fragn_header"],
            turnaround_symbols=r["turnaround_symbols"],
            unit_backoff_symbols=r["unit_backoff_symbols"],
            cca_symbols=r["cca_symbols"],
            min_be=r["min_be"],
        )

    def air_time(self, psdu: int) -> float:
        """Seconds on air of one PPDU carrying ``psdu`` bytes."""
        return (self.phy_header + psdu) * 8 / self.bitrate

    def frames(self, datagram: int) -> list[int]:
        """PSDU sizes of the frames that carry one UDP payload of ``datagram`` bytes.

        One frame if it fits (MHR + compressed IPv6/UDP + payload + FCS <= 127 bytes);
        otherwise 6LoWPAN fragments (RFC 4944 section 5.3): FRAG1 carries the compressed
        header, every fragment but the last carries a multiple of 8 payload bytes.
        """
        if datagram < 0:
            raise ValueError(f"a datagram has >= 0 bytes (got {datagram})")
        room = self.max_psdu - self.mac_header - self.fcs
        if self.ip_udp_header + datagram <= room:
            return [self.mac_header + self.ip_udp_header + datagram + self.fcs]
        out: list[int] = []
        first = (room - self.frag1_header - self.ip_udp_header) // 8 * 8
        if first <= 0:
            raise ValueError("the radio's frame cannot carry a fragment")
        out.append(self.mac_header + self.frag1_header + self.ip_udp_header + first + self.fcs)
        left = datagram - first
        step = (room - self.fragn_header) // 8 * 8
        while left > 0:
            n = min(step, left)
            out.append(self.mac_header + self.fragn_header + n + self.fcs)
            left -= n
        return out

    @property
    def csma_s(self) -> float:
        """Mean unslotted CSMA-CA time before a frame on an idle channel: the first back-off
        (uniform in 0..2^macMinBE - 1 unit periods, mean (2^BE - 1)/2), one CCA, and the
        RX-to-TX turnaround."""
        backoff = (2**self.min_be - 1) / 2 * self.unit_backoff_symbols
        return (backoff + self.cca_symbols + self.turnaround_symbols) * self.symbol_s

    @property
    def ack_s(self) -> float:
        """The TX-to-RX turnaround and the ACK frame on air."""
        return self.turnaround_symbols * self.symbol_s + self.air_time(self.ack_mpdu)


@dataclass(frozen=True)
class RadioEnergy:
    """One node's radio over a run: time in each state (s), charge (C) and energy (mJ)."""

    policy: str
    datagrams_sent: int
    datagrams_received: int
    bytes_sent: int  # UDP payload bytes, as the wire codec made them
    bytes_on_air_sent: int  # PHY + MAC + 6LoWPAN framing included, ACKs excluded
    frames_sent: int
    frames_received: int
    t_tx: float
    t_rx: float
    t_idle: float
    t_sleep: float
    charge_C: float
    energy_mJ: float
    average_mA: float

    def as_dict(self) -> dict[str, Any]:
        """The JSON of the ``energy`` summaries."""
        return asdict(self)


def radio_energy(
    radio: Radio,
    sent: Sequence[int],
    received: Sequence[int],
    duration_s: float,
    policy: str = "always_on",
    listen_windows_s: float = 0.0,
) -> RadioEnergy:
    """Energy of one node that sent datagrams of sizes ``sent`` and received ``received``.

    Each sent frame costs CSMA-CA (in RX), its air time (TX) and the wait for its ACK (RX);
    each received frame costs its air time (RX), the turnaround and the ACK it sends (TX).
    The rest of the run is spent listening (``always_on``: RX) or, ``duty_cycled``, in RX
    only for ``listen_windows_s`` in all (the windows around the expected packets) and
    idle (crystal on, ready to wake in under 1 ms) otherwise.
    """
    if policy not in LISTEN_POLICIES:
        raise ValueError(f"listen policy must be one of {', '.join(LISTEN_POLICIES)}")
    if duration_s < 0:
        raise ValueError("duration must be >= 0")
    t_tx = t_rx = 0.0
    frames_tx = frames_rx = on_air = 0
    # The terms per frame size, worked out once per size (a run sends hundreds of
    # datagrams of a few sizes); the sums run in the same order over the same values.
    per_tx = radio.csma_s + radio.ack_s
    ack_tx = radio.air_time(radio.ack_mpdu)
    turn = radio.turnaround_symbols * radio.symbol_s
    frames: dict[int, list[tuple[int, float]]] = {}

    def framed(n: int) -> list[tuple[int, float]]:
        hit = frames.get(n)
        if hit is None:
            hit = frames[n] = [(psdu, radio.air_time(psdu)) for psdu in radio.frames(n)]
        return hit

    for n in sent:
        for psdu, air in framed(int(n)):
            frames_tx += 1
            on_air += radio.phy_header + psdu
            t_rx += per_tx
            t_tx += air
    for n in received:
        for _, air in framed(int(n)):
            frames_rx += 1
            t_rx += air + turn
            t_tx += ack_tx
    busy = t_tx + t_rx
    rest = max(0.0, duration_s - busy)
    if policy == "always_on":
        t_listen, t_idle = rest, 0.0
    else:
        t_listen = min(rest, max(0.0, listen_windows_s))
        t_idle = rest - t_listen
    t_rx += t_listen
    charge = radio.i_tx * t_tx + radio.i_rx * t_rx + radio.i_idle * t_idle
    return RadioEnergy(
        policy=policy,
        datagrams_sent=len(sent),
        datagrams_received=len(received),
        bytes_sent=int(sum(int(n) for n in sent)),
        bytes_on_air_sent=on_air,
        frames_sent=frames_tx,
        frames_received=frames_rx,
        t_tx=t_tx,
        t_rx=t_rx,
        t_idle=t_idle,
        t_sleep=0.0,
        charge_C=charge,
        energy_mJ=charge * radio.voltage * 1e3,
        average_mA=(charge / duration_s * 1e3) if duration_s > 0 else 0.0,
    )


def motor_energy_mJ(
    u: np.ndarray, w: np.ndarray, d: np.ndarray, T: float, K: float, R: float
) -> float:
    """Electrical energy the two wheel motors draw from the battery over a run, mJ.

    Per slot and wheel the armature current is i = (u + d - w/K)/R: the back-EMF
    constant 1/K is what the model (44) implies (its steady state is w = K (u + d)),
    the disturbance d acts as the equivalent load voltage (7), and R is the armature
    resistance. Power u i is summed over the slots, held over T; a negative power
    (braking) returns nothing to the battery.
    """
    u = np.asarray(u, dtype=float).reshape(-1, 2)
    w = np.asarray(w, dtype=float).reshape(-1, 2)
    d = np.asarray(d, dtype=float).reshape(-1, 1)
    if not (u.shape == w.shape and d.shape[0] == u.shape[0]):
        raise ValueError("u, w and d must cover the same slots")
    i = (u + d - w / K) / R
    p = np.clip(u * i, 0.0, None)
    return float(p.sum() * T * 1e3)


def energy_summary(
    cfg: dict[str, Any],
    sensor_sent: Sequence[int],
    sensor_received: Sequence[int],
    base_sent: Sequence[int],
    base_received: Sequence[int],
    duration_s: float,
    measurements_sent: int,
    u: np.ndarray,
    w: np.ndarray,
    d: np.ndarray,
) -> dict[str, Any]:
    """The ``energy`` section of the simulate and demo summaries.

    The robot's radio under both listen policies (always-on, and duty-cycled around the
    expected packets: a control packet only ever answers a measurement, so the robot
    listens for ``energy.listen_window``, the largest round trip, after each one it sent),
    the base station's (always on, mains powered), the robot's battery life on the radio
    alone, and the motors' energy in the same run with the radio's share of the total.
    Network losses are end to end (after the MAC's retries), so retries are not counted.
    """
    e = cfg["energy"]
    radio = Radio.from_config(cfg)
    T = cfg["timing"]["T"]
    on = radio_energy(radio, sensor_sent, sensor_received, duration_s, "always_on")
    dc = radio_energy(
        radio, sensor_sent, sensor_received, duration_s, "duty_cycled",
        listen_windows_s=measurements_sent * e["listen_window"],
    )
    base = radio_energy(radio, base_sent, base_received, duration_s, "always_on")
    motors = motor_energy_mJ(u, w, d, T, cfg["plant"]["K"], e["motor_resistance"])
    battery_C = e["battery_mAh"] * 3.6

    def hours(r: RadioEnergy) -> float | None:
        return battery_C / (r.charge_C / duration_s) / 3600 if r.charge_C > 0 else None

    def share(r: RadioEnergy) -> float | None:
        total = r.energy_mJ + motors
        return r.energy_mJ / total if total > 0 else None

    return {
        "radio": "IEEE 802.15.4, " + e["radio"]["part"],
        "battery": e["battery"],
        "sensor": {
            "always_on": on.as_dict(),
            "duty_cycled": dc.as_dict(),
            "battery_hours_always_on": hours(on),
            "battery_hours_duty_cycled": hours(dc),
        },
        "base": base.as_dict(),
        "motors_mJ": motors,
        "radio_share_always_on": share(on),
        "radio_share_duty_cycled": share(dc),
        "bytes_sent": {"sc": on.bytes_sent, "ca": base.bytes_sent},
        "duration_s": duration_s,
    }


def energy_brief(e: dict[str, Any]) -> str:
    """The ``energy`` section of a summary in one line, as the CLIs print it."""
    on, dc = e["sensor"]["always_on"], e["sensor"]["duty_cycled"]

    def f(v: float | None, nd: int) -> str:
        return "n/a" if v is None else f"{v:.{nd}f}"

    share = e["radio_share_always_on"]
    return (
        f"robot radio energy: {on['energy_mJ']:.0f} mJ always-on, {dc['energy_mJ']:.0f} mJ "
        f"duty-cycled ({on['bytes_sent']} bytes sent, {on['frames_sent']} frames); battery "
        f"{f(e['sensor']['battery_hours_always_on'], 0)} h / "
        f"{f(e['sensor']['battery_hours_duty_cycled'], 0)} h on the radio alone; "
        f"motors {e['motors_mJ']:.0f} mJ, radio share "
        f"{'n/a' if share is None else f'{100 * share:.1f}'} %"
    )


def expand_sizes(sizes: Mapping[int, int] | Mapping[str, int]) -> list[int]:
    """A histogram of datagram sizes ({size: count}, the keys ints or, read back from a
    JSON summary, strings) as the list of sizes that :func:`energy_summary` takes."""
    out: list[int] = []
    for n, c in sorted((int(n), int(c)) for n, c in sizes.items()):
        if n < 0 or c < 0:
            raise ValueError(f"datagram sizes and counts must be >= 0, got {n}: {c}")
        out.extend([n] * c)
    return out


def frames_per_datagram(radio: Radio, datagram: int) -> int:
    """How many 802.15.4 frames one datagram needs (1 when it fits in 127 bytes)."""
    return len(radio.frames(datagram))


def check_energy_config(e: dict[str, Any], source: str) -> list[str]:
    """Range errors of ``[energy]`` (for common.config.validate)."""
    r = e["radio"]
    errs = []
    for k in ("voltage", "i_tx_mA", "i_rx_mA", "i_idle_mA", "bitrate", "symbol_us"):
        if not (isinstance(r[k], (int, float)) and r[k] > 0 and math.isfinite(r[k])):
            errs.append(f"{source}: energy.radio.{k} must be a finite number > 0")
    if r["i_sleep_uA"] < 0:
        errs.append(f"{source}: energy.radio.i_sleep_uA must be >= 0")
    if r["max_psdu"] - r["mac_header"] - r["fcs"] - r["frag1_header"] - r["ip_udp_header"] < 8:
        errs.append(f"{source}: energy.radio framing leaves no room for a fragment")
    for k in ("battery_mAh", "motor_resistance"):
        if not e[k] > 0:
            errs.append(f"{source}: energy.{k} must be > 0")
    if not e["listen_window"] >= 0:
        errs.append(f"{source}: energy.listen_window must be >= 0")
    return errs
