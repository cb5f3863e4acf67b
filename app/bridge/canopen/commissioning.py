"""Start-up of one CiA 402 drive over SDO: identity and device type, heartbeat producer time,
cyclic synchronous position mode, quick-stop behaviour, and the PDO layout of the bridge.

PDO layout (both synchronous, transmission type 1: RPDOs take effect at the next SYNC, TPDOs
are sent on every SYNC):

* RPDO1 (0x200 + node id, 6 bytes): controlword 0x6040 (u16), target position 0x607A (i32).
* TPDO1 (0x180 + node id, 8 bytes): statusword 0x6041 (u16), position actual 0x6064 (i32),
  error code 0x603F (u16).

Every other PDO the object dictionary has is disabled, so nothing else loads the bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from app.bridge.canopen import cia402
from app.bridge.canopen.config import BusSettings, JointDrive
from app.bridge.canopen.errors import CanopenStartupError

SYNCHRONOUS = 1  # PDO transmission type: acyclic synchronous / every SYNC


@dataclass(frozen=True)
class DriveIdentity:
    """Identity of a drive as read over SDO at start-up.

    Attributes:
        node_id: CANopen node id.
        joint: Full joint name.
        device_type: 0x1000 (low 16 bits: device profile, 402).
        vendor_id, product_code, revision, serial: 0x1018 sub-indices 1-4.
    """

    node_id: int
    joint: str
    device_type: int
    vendor_id: int
    product_code: int
    revision: int
    serial: int


def _who(drive: JointDrive) -> str:
    return f"node {drive.node_id} ({drive.joint})"


def read_identity(node: canopen.RemoteNode, drive: JointDrive) -> DriveIdentity:
    """Read 0x1000 and 0x1018 and check that the node is a CiA 402 drive with CSP mode.

    Raises:
        CanopenStartupError: no SDO answer, another device profile, or no CSP mode.
    """
    try:
        device_type = int(node.sdo[cia402.DEVICE_TYPE].raw)
        ident = node.sdo[cia402.IDENTITY]
        values = [int(ident[k].raw) for k in (1, 2, 3, 4)]
        modes = int(node.sdo[cia402.SUPPORTED_DRIVE_MODES].raw)
    except SdoCommunicationError as exc:
        raise CanopenStartupError(f"{_who(drive)} does not answer SDO requests ({exc}); "
                                  "is it powered and is the node id right?") from exc
    except SdoAbortedError as exc:
        raise CanopenStartupError(f"{_who(drive)}: reading its identity was refused "
                                  f"({exc})") from exc
    if device_type & 0xFFFF != cia402.PROFILE_402:
        raise CanopenStartupError(
            f"{_who(drive)}: device type 0x{device_type:08X} is not a CiA 402 drive")
    if not modes & cia402.SUPPORTED_CSP_BIT:
        raise CanopenStartupError(f"{_who(drive)}: supported drive modes 0x{modes:08X} lack "
                                  "cyclic synchronous position mode")
    return DriveIdentity(drive.node_id, drive.joint, device_type, *values)


def configure(node: canopen.RemoteNode, drive: JointDrive, bus: BusSettings) -> None:
    """Write the heartbeat producer time and the consumer of the bridge's heartbeat, the
    following-error window and time-out (read back), CSP mode, quick-stop behaviour and the
    PDO layout.

    The quick-stop deceleration (0x6085) is the joint's acceleration limit in counts/s^2, so
    a quick stop (stop or e-stop) stays within the robot's limits.

    Raises:
        CanopenStartupError: an SDO failed or the drive did not take CSP mode.
    """
    try:
        node.sdo[cia402.HEARTBEAT_PRODUCER].raw = round(bus.heartbeat_period * 1000)
        node.sdo[cia402.HEARTBEAT_CONSUMER][1].raw = consumer_entry(bus)
        node.sdo[cia402.QUICK_STOP_OPTION].raw = cia402.QUICK_STOP_OPTION_HOLD
        node.sdo[cia402.QUICK_STOP_DECELERATION].raw = round(
            drive.acceleration * abs(drive.scale))
        # The drive's own following-error supervision uses the same window and the bridge's
        # trip delay, read back: the tracking envelope of every plan is computed from them.
        window = following_error_counts(drive)
        timeout_ms = following_error_timeout_ms(bus)
        node.sdo[cia402.FOLLOWING_ERROR_WINDOW].raw = window
        node.sdo[cia402.FOLLOWING_ERROR_TIMEOUT].raw = timeout_ms
        got = (int(node.sdo[cia402.FOLLOWING_ERROR_WINDOW].raw),
               int(node.sdo[cia402.FOLLOWING_ERROR_TIMEOUT].raw))
        node.sdo[cia402.MODES_OF_OPERATION].raw = cia402.MODE_CSP
        mode = int(node.sdo[cia402.MODES_DISPLAY].raw)
        _configure_pdos(node)
    except (SdoCommunicationError, SdoAbortedError) as exc:
        raise CanopenStartupError(f"{_who(drive)}: configuration failed ({exc})") from exc
    if got != (window, timeout_ms):
        raise CanopenStartupError(
            f"{_who(drive)}: following-error window/time-out read back as {got}, written "
            f"({window} counts, {timeout_ms} ms)")
    if mode != cia402.MODE_CSP:
        raise CanopenStartupError(f"{_who(drive)}: mode of operation display is {mode}, "
                                  f"expected {cia402.MODE_CSP} (cyclic synchronous position)")


def following_error_counts(drive: JointDrive) -> int:
    """0x6065: the joint's following-error window in encoder counts (at least 1)."""
    return max(1, round(drive.following_error * abs(drive.scale)))


def following_error_timeout_ms(bus: BusSettings) -> int:
    """0x6066: the time over the window before a following error [ms] (the bridge's cycles)."""
    return max(1, round(bus.following_error_cycles * bus.period * 1000))


def consumer_entry(bus: BusSettings) -> int:
    """0x1016 sub-index 1: consume the bridge's heartbeat (node id << 16 | timeout [ms])."""
    return bus.master_node_id << 16 | round(bus.heartbeat_timeout * 1000)


def _configure_pdos(node: canopen.RemoteNode) -> None:
    for maps, cob_base, objects in (
            (node.rpdo.map, 0x200, (cia402.CONTROLWORD, cia402.TARGET_POSITION)),
            (node.tpdo.map, 0x180, (cia402.STATUSWORD, cia402.POSITION_ACTUAL,
                                    cia402.ERROR_CODE))):
        for number, pdo in maps.items():
            pdo.clear()
            pdo.cob_id = pdo.predefined_cob_id or (cob_base + node.id)
            pdo.enabled = number == 1
            if number == 1:
                for index in objects:
                    pdo.add_variable(index)
                pdo.trans_type = SYNCHRONOUS
            pdo.save()


def read_position(node: canopen.RemoteNode, drive: JointDrive) -> tuple[int, int]:
    """The drive's statusword and actual position [counts], by SDO.

    Raises:
        CanopenStartupError: the SDO failed.
    """
    try:
        return int(node.sdo[cia402.STATUSWORD].raw), int(node.sdo[cia402.POSITION_ACTUAL].raw)
    except (SdoCommunicationError, SdoAbortedError) as exc:
        raise CanopenStartupError(f"{_who(drive)}: reading status and position failed "
                                  f"({exc})") from exc
