"""Bus load of the bridge's PDO layout: the bits every control period puts on the CAN bus.

Classic CAN, 11-bit identifiers: a data frame of n bytes is ``47 + 8 n`` bits (start of frame,
identifier, RTR, IDE, r0, DLC, data, CRC and its delimiter, ACK, end of frame, interframe
space). Bit stuffing adds one bit after every five equal bits in the ``34 + 8 n`` bits from
the start of frame to the CRC: at worst ``floor((34 + 8 n - 1) / 4)`` bits.

Per control period: one SYNC (0 bytes), one RPDO per drive (6 bytes) and one TPDO per drive
(8 bytes); per heartbeat period: one heartbeat (1 byte) per drive and the bridge's. At 100 Hz
with 18 drives on 1 Mbit/s: about 39 % nominal and 47 % with worst-case stuffing.
"""

from __future__ import annotations

from dataclasses import dataclass

SYNC_BYTES = 0  # canopen's SyncProducer without a counter
RPDO_BYTES = 6  # controlword 0x6040 (u16) + target position 0x607A (i32)
TPDO_BYTES = 8  # statusword 0x6041 (u16) + position actual 0x6064 (i32) + 0x603F (u16)
HEARTBEAT_BYTES = 1


def frame_bits(n_bytes: int, worst_case: bool) -> int:
    """Bits of one classic CAN data frame with ``n_bytes`` of data (11-bit identifier),
    including the 3-bit interframe space; ``worst_case``: with the most stuff bits."""
    bits = 47 + 8 * n_bytes
    if worst_case:
        bits += (34 + 8 * n_bytes - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoad:
    """Share of the bit rate the bridge's traffic uses.

    Attributes:
        bits_per_second_nominal: Without stuff bits [bit/s].
        bits_per_second_worst: With worst-case bit stuffing [bit/s].
        nominal, worst: The same as fractions of the bit rate.
    """

    bits_per_second_nominal: float
    bits_per_second_worst: float
    nominal: float
    worst: float


def bus_load(n_drives: int, rate_hz: float, heartbeat_period: float, bitrate: int) -> BusLoad:
    """The load of ``n_drives`` drives at ``rate_hz`` [Hz], heartbeats every
    ``heartbeat_period`` [s], on a bus of ``bitrate`` [bit/s]."""
    def per_second(worst: bool) -> float:
        cycle = (frame_bits(SYNC_BYTES, worst)
                 + n_drives * (frame_bits(RPDO_BYTES, worst) + frame_bits(TPDO_BYTES, worst)))
        beats = (n_drives + 1) * frame_bits(HEARTBEAT_BYTES, worst)
        return cycle * rate_hz + beats / heartbeat_period

    nominal, worst = per_second(False), per_second(True)
    return BusLoad(nominal, worst, nominal / bitrate, worst / bitrate)
