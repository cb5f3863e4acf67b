"""Start-up of one CiA 402 drive over SDO: identity and device type, heartbeat producer time,
cyclic synchronous position mode, quick-stop behaviour, and the PDO layout of the bridge.

PDO layout (both synchronous, transmission type 1: RPDOs take effect at the next SYNC, TPDOs
are sent on every SYNC):

* RPDO1 (0x200 + node id, 6 bytes): controlword 0x6040 (u16), target position 0x607A (i32).
* TPDO1 (0x180 + node id, 8 bytes): statusword 0x6041 (u16), position actual 0x6064 (i32),
  error code 0x603F (u16).

Drive-side protection (from drives.toml, every value read back): following-error window and
time-out (0x6065/0x6066), software position limits (0x607D), abort connection option (0x6007),
fault reaction (0x605E), interpolation time period (0x60C2), communication cycle period (0x1006),
the RPDO deadline (0x1400:5, event timer), the home offset (0x607C) and the brake control.

Home offset: the drives have absolute encoders and are not homed; ``home_offset_counts`` is the
calibration found at installation, written to 0x607C at every start-up and read back, so that
0x6064 (encoder reading plus offset, as drives with absolute encoders apply it) is the joint
position. A drive that applies 0x607C only in a homing run would show the raw reading: the
installation's calibration check (and the persisted last known position, positions.py) is
what catches that.

Brake control (0x2100, manufacturer-specific in drive.eds): CiA 402 drives switch their
holding-brake output themselves, in step with their power stage: on every transition that
switches the power stage off (disable voltage, shutdown, disable operation, the end of a quick
stop or fault reaction) the drive sets the brake output and keeps the power stage on, holding
the axis in position, for its brake engage delay, and only then switches it off; on enabling
it releases the brake. CiA 402 leaves the timing objects to the manufacturer (drives name them
e.g. "brake engage delay" / "brake close time"), so they are vendor objects; 0x2100 stands for
them here and is the object to map per vendor. This is chosen over the host switching the
brake (0x60FE:1 bit 0 "set brake" by SDO or in a PDO) because the drive sequences brake and
power stage on its own clock in every case, also when the host is gone (abort connection,
fault reaction), and the RPDO stays 6 bytes. The bridge writes 0x2100:1 (on for joints with
``brake = true``) and 0x2100:2 (``brake_engage_ms``), reads both back, and after "disable
voltage" waits for the drives to report the power stage off (their engage delay) before it
leaves the bus. Identity (0x1000, 0x1018), polarity (0x607E) and
the factor group (0x608F, 0x6091, 0x6092) are checked against drives.toml.

Every other PDO the object dictionary has is disabled, and so is every RPDO/TPDO 1-4 the drive
has beyond the EDS, so nothing else loads the bus.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import Any

import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError, SdoVariable

from app.bridge.canopen import cia402
from app.bridge.canopen.config import BusSettings, JointDrive
from app.bridge.canopen.errors import CanopenStartupError
from app.bridge.canopen.positions import JointCheck

SYNCHRONOUS = 1  # PDO transmission type: acyclic synchronous / every SYNC
_PREDEFINED_PDOS = 4  # RPDO/TPDO 1-4: the CiA 301/402 predefined connection set
_PDO_INVALID = 1 << 31  # COB-ID bit 31: PDO not valid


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


@dataclass(frozen=True)
class ObjectCheck:
    """One object of a drive's commissioning: written (or only checked) and read back.

    Attributes:
        index, subindex: The object.
        name: What it is, e.g. ``"following error window [counts]"``.
        value: The value the bridge wrote, or the one it expects (checked only).
        read_back: What the drive reported afterwards.
        written: True when the bridge wrote it, False when it only checked it.
    """

    index: int
    subindex: int
    name: str
    value: int
    read_back: int
    written: bool


@dataclass(frozen=True)
class DriveCommissioning:
    """What start-up established for one drive: its identity, every object written or
    checked with the value read back, and its error history (0x1003, newest first)."""

    node_id: int
    joint: str
    identity: DriveIdentity
    objects: tuple[ObjectCheck, ...]
    error_history: tuple[int, ...] = ()

    def log_line(self) -> str:
        """Identity, then every object as index:sub, value and read-back, then the history."""
        i = self.identity
        objs = ", ".join(
            f"0x{c.index:04X}:{c.subindex} {c.name} {'written' if c.written else 'expected'}"
            f" {c.value} read {c.read_back}" for c in self.objects)
        history = ", ".join(f"0x{c:04X}" for c in self.error_history) or "empty"
        return (f"node {self.node_id} ({self.joint}): device type 0x{i.device_type:08X} "
                f"vendor 0x{i.vendor_id:08X} product 0x{i.product_code:08X} revision "
                f"0x{i.revision:08X} serial {i.serial}; {objs}; error history {history}")


def read_error_history(node: canopen.RemoteNode, drive: JointDrive) -> tuple[int, ...]:
    """0x1003, the pre-defined error field: the error codes the drive recorded, newest first
    (the low 16 bits of each entry); empty when it has none or no 0x1003 (optional object).

    Raises:
        CanopenStartupError: the drive stopped answering.
    """
    try:
        count = _read(node, cia402.ERROR_HISTORY, 0)
        return tuple(_read(node, cia402.ERROR_HISTORY, k) & 0xFFFF
                     for k in range(1, min(count, 254) + 1))
    except (SdoAbortedError, KeyError):
        return ()
    except SdoCommunicationError as exc:
        raise CanopenStartupError(f"{_who(drive)}: reading the error history 0x1003 failed "
                                  f"({exc})") from exc


def _where(drive: JointDrive) -> str:
    return f"drives.toml [joints.{drive.joint}]"


def read_identity(node: canopen.RemoteNode, drive: JointDrive) -> DriveIdentity:
    """Read 0x1000 and 0x1018 and check that the node is the CiA 402 drive with CSP mode that
    drives.toml pins for this joint (vendor id, product code and, where given, serial).

    Raises:
        CanopenStartupError: no SDO answer, another device profile, no CSP mode, or another
            identity; the message names the node, the joint and the object.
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
            f"{_who(drive)}: device type 0x1000 is 0x{device_type:08X}, profile "
            f"{device_type & 0xFFFF}: not a CiA 402 drive")
    vendor, product, _revision, serial = values
    for sub, name, got, want in ((1, "vendor id", vendor, drive.vendor_id),
                                 (2, "product code", product, drive.product_code),
                                 (4, "serial number", serial, drive.serial)):
        if want is not None and got != want:
            raise CanopenStartupError(
                f"{_who(drive)}: identity 0x1018:{sub} {name} is 0x{got:08X} ({got}), "
                f"{_where(drive)} expects 0x{want:08X} ({want}); another drive on this node "
                "id?")
    if not modes & cia402.SUPPORTED_CSP_BIT:
        raise CanopenStartupError(f"{_who(drive)}: supported drive modes 0x{modes:08X} lack "
                                  "cyclic synchronous position mode")
    return DriveIdentity(drive.node_id, drive.joint, device_type, *values)


def identity_checks(identity: DriveIdentity, drive: JointDrive) -> tuple[ObjectCheck, ...]:
    """The identity objects read_identity() checked, for the commissioning report."""
    out = [ObjectCheck(cia402.DEVICE_TYPE, 0, "device profile (low 16 bits)",
                       cia402.PROFILE_402, identity.device_type & 0xFFFF, False),
           ObjectCheck(cia402.IDENTITY, 1, "vendor id", drive.vendor_id, identity.vendor_id,
                       False),
           ObjectCheck(cia402.IDENTITY, 2, "product code", drive.product_code,
                       identity.product_code, False)]
    if drive.serial is not None:
        out.append(ObjectCheck(cia402.IDENTITY, 4, "serial number", drive.serial,
                               identity.serial, False))
    return tuple(out)


def _variable(node: canopen.RemoteNode, index: int, subindex: int) -> Any:
    entry = node.sdo[index]
    return entry if isinstance(entry, SdoVariable) else entry[subindex]


def _read(node: canopen.RemoteNode, index: int, subindex: int) -> int:
    return int(_variable(node, index, subindex).raw)


def _write(node: canopen.RemoteNode, index: int, subindex: int, value: int) -> None:
    _variable(node, index, subindex).raw = value


def check_units(node: canopen.RemoteNode, drive: JointDrive) -> tuple[ObjectCheck, ...]:
    """Check polarity (0x607E) and the factor group: the drive's position unit must be one
    encoder increment (the bridge's counts), its gear ratio (0x6091) drives.toml's, and for a
    revolute joint its encoder resolution (0x608F) ``counts_per_unit * 2 pi`` increments per
    motor revolution.

    Raises:
        CanopenStartupError: an SDO failed or a value differs; the message names the object.
    """
    try:
        polarity = _read(node, cia402.POLARITY, 0)
        inc, mrev = (_read(node, cia402.ENCODER_RESOLUTION, k) for k in (1, 2))
        gm, gs = (_read(node, cia402.GEAR_RATIO, k) for k in (1, 2))
        feed, srev = (_read(node, cia402.FEED_CONSTANT, k) for k in (1, 2))
    except (SdoCommunicationError, SdoAbortedError) as exc:
        raise CanopenStartupError(f"{_who(drive)}: reading polarity and units (0x607E, "
                                  f"0x608F, 0x6091, 0x6092) failed ({exc})") from exc
    if polarity != drive.polarity:
        raise CanopenStartupError(
            f"{_who(drive)}: polarity 0x607E is 0x{polarity:02X}, {_where(drive)} expects "
            f"0x{drive.polarity:02X} (the bridge applies sign = {drive.sign} itself)")
    if 0 in (mrev, gs, feed):
        raise CanopenStartupError(f"{_who(drive)}: 0x608F/0x6091/0x6092 hold a zero "
                                  f"({inc}/{mrev}, {gm}/{gs}, {feed}/{srev})")
    if inc * gm * srev != mrev * gs * feed:
        raise CanopenStartupError(
            f"{_who(drive)}: position factor (0x608F {inc}/{mrev} x 0x6091 {gm}/{gs} / 0x6092 "
            f"{feed}/{srev}) is not 1: the drive's position unit is not one encoder "
            "increment, as the bridge's counts are")
    if not math.isclose(gm / gs, drive.gear_ratio, rel_tol=1e-6):
        raise CanopenStartupError(
            f"{_who(drive)}: gear ratio 0x6091 is {gm}/{gs} = {gm / gs:.6g}, {_where(drive)} "
            f"gear_ratio is {drive.gear_ratio:.6g}")
    out = [ObjectCheck(cia402.POLARITY, 0, "polarity", drive.polarity, polarity, False),
           ObjectCheck(cia402.GEAR_RATIO, 1, "gear: motor revolutions", gm, gm, False),
           ObjectCheck(cia402.GEAR_RATIO, 2, "gear: shaft revolutions", gs, gs, False)]
    if drive.kind == "revolute":
        per_rev = drive.counts_per_unit * 2.0 * math.pi
        if not math.isclose(inc / mrev, per_rev, rel_tol=1e-6):
            raise CanopenStartupError(
                f"{_who(drive)}: encoder resolution 0x608F is {inc}/{mrev} increments per "
                f"motor revolution, {_where(drive)} counts_per_unit gives {per_rev:.6g}")
        out.append(ObjectCheck(cia402.ENCODER_RESOLUTION, 1, "encoder increments per "
                               f"{mrev} motor revolution(s)", round(per_rev * mrev), inc, False))
    return tuple(out)


def software_limits_counts(drive: JointDrive) -> tuple[int, int]:
    """0x607D: (min, max) [counts] of the joint's limits; for sign -1 the joint's upper limit
    is the drive's minimum."""
    a, b = drive.to_counts(drive.lower), drive.to_counts(drive.upper)
    return min(a, b), max(a, b)


def interpolation_period(bus: BusSettings) -> tuple[int, int]:
    """0x60C2: (value, index) with value * 10**index = the control period [s]."""
    for index in (-3, -4, -5, -6):
        value = bus.period * 10.0 ** -index
        if abs(value - round(value)) < 1e-6 and round(value) <= 255:
            return round(value), index
    raise CanopenStartupError(f"control period {bus.period} s cannot be written to 0x60C2")


def protection_objects(drive: JointDrive, bus: BusSettings
                       ) -> tuple[tuple[int, int, str, int], ...]:
    """(index, subindex, name, value) of every object configure() writes before the PDOs."""
    lo, hi = software_limits_counts(drive)
    ip_value, ip_index = interpolation_period(bus)
    return (
        (cia402.HEARTBEAT_PRODUCER, 0, "heartbeat producer time [ms]",
         round(bus.heartbeat_period * 1000)),
        (cia402.HEARTBEAT_CONSUMER, 1, "consumer of the bridge's heartbeat (id << 16 | ms)",
         consumer_entry(bus)),
        (cia402.QUICK_STOP_OPTION, 0, "quick stop option code", cia402.QUICK_STOP_OPTION_HOLD),
        (cia402.QUICK_STOP_DECELERATION, 0, "quick stop deceleration [counts/s^2]",
         round(drive.acceleration * abs(drive.scale))),
        (cia402.FOLLOWING_ERROR_WINDOW, 0, "following error window [counts]",
         following_error_counts(drive)),
        (cia402.FOLLOWING_ERROR_TIMEOUT, 0, "following error time-out [ms]",
         following_error_timeout_ms(bus)),
        (cia402.SOFTWARE_POSITION_LIMIT, 1, "software position limit min [counts]", lo),
        (cia402.SOFTWARE_POSITION_LIMIT, 2, "software position limit max [counts]", hi),
        (cia402.ABORT_CONNECTION_OPTION, 0, "abort connection option code",
         bus.abort_connection_option),
        (cia402.FAULT_REACTION_OPTION, 0, "fault reaction option code",
         bus.fault_reaction_option),
        (cia402.INTERPOLATION_PERIOD, 1, "interpolation time period value", ip_value),
        (cia402.INTERPOLATION_PERIOD, 2, "interpolation time index", ip_index),
        (cia402.COMM_CYCLE_PERIOD, 0, "communication cycle period [us]",
         round(bus.period * 1e6)),
        # Before the position is read (read_position): 0x6064 includes it.
        (cia402.HOME_OFFSET, 0, "home offset [counts]", drive.home_offset),
        (cia402.BRAKE_CONTROL, 1, "automatic brake control (1 on)", int(drive.brake)),
        (cia402.BRAKE_CONTROL, 2, "brake engage delay [ms]",
         round(drive.brake_engage_time * 1000)),
    )


def configure(node: canopen.RemoteNode, drive: JointDrive, bus: BusSettings
              ) -> tuple[ObjectCheck, ...]:
    """Write the drive-side protection and timing (heartbeat producer and consumer, quick stop,
    following-error window and time-out, software limits, abort connection and fault reaction,
    interpolation and cycle period), CSP mode and the PDO layout with the RPDO deadline, and
    read every one back.

    The quick-stop deceleration (0x6085) is the joint's acceleration limit in counts/s^2, so
    a quick stop (stop or e-stop) stays within the robot's limits.

    Returns:
        Every object written, with the value read back.

    Raises:
        CanopenStartupError: an SDO failed, a value read back differs (naming the object), or
            the drive did not take CSP mode.
    """
    out: list[ObjectCheck] = []
    try:
        for index, sub, name, value in protection_objects(drive, bus):
            _write(node, index, sub, value)
            out.append(ObjectCheck(index, sub, name, value, _read(node, index, sub), True))
        node.sdo[cia402.MODES_OF_OPERATION].raw = cia402.MODE_CSP
        mode = _read(node, cia402.MODES_DISPLAY, 0)
        deadline = time.monotonic() + 0.2  # the display may follow a moment later
        while mode != cia402.MODE_CSP and time.monotonic() < deadline:
            time.sleep(0.01)
            mode = _read(node, cia402.MODES_DISPLAY, 0)
        out.append(ObjectCheck(cia402.MODES_OF_OPERATION, 0, "mode of operation (display)",
                               cia402.MODE_CSP, mode, True))
        deadline_ms = round(bus.rpdo_timeout * 1000)
        _configure_pdos(node, deadline_ms)
        out.append(ObjectCheck(cia402.RPDO1_COMM, 5, "RPDO1 deadline (event timer) [ms]",
                               deadline_ms, _read(node, cia402.RPDO1_COMM, 5), True))
        out += _disable_unlisted_pdos(node)
    except (SdoCommunicationError, SdoAbortedError) as exc:
        raise CanopenStartupError(f"{_who(drive)}: configuration failed ({exc})") from exc
    for c in out:
        if c.read_back != c.value:
            raise CanopenStartupError(
                f"{_who(drive)}: 0x{c.index:04X}:{c.subindex} ({c.name}) read back as "
                f"{c.read_back}, written {c.value}")
    return tuple(out)


def following_error_counts(drive: JointDrive) -> int:
    """0x6065: the joint's following-error window in encoder counts (at least 1)."""
    return max(1, round(drive.following_error * abs(drive.scale)))


def following_error_timeout_ms(bus: BusSettings) -> int:
    """0x6066: the time over the window before a following error [ms] (the bridge's cycles)."""
    return max(1, round(bus.following_error_cycles * bus.period * 1000))


def consumer_entry(bus: BusSettings) -> int:
    """0x1016 sub-index 1: consume the bridge's heartbeat (node id << 16 | timeout [ms])."""
    return bus.master_node_id << 16 | round(bus.heartbeat_timeout * 1000)


def _configure_pdos(node: canopen.RemoteNode, deadline_ms: int) -> None:
    # canopen types a node's PDO maps and its id as optional; a RemoteNode built with a node
    # id, as the bridge builds every one, has all three.
    rpdo, tpdo, node_id = node.rpdo.map, node.tpdo.map, node.id
    assert rpdo is not None and tpdo is not None and node_id is not None
    for maps, cob_base, objects in (
            (rpdo, 0x200, (cia402.CONTROLWORD, cia402.TARGET_POSITION)),
            (tpdo, 0x180, (cia402.STATUSWORD, cia402.POSITION_ACTUAL, cia402.ERROR_CODE))):
        for number, pdo in maps.items():
            pdo.clear()
            pdo.cob_id = pdo.predefined_cob_id or (cob_base + node_id)
            pdo.enabled = number == 1
            if number == 1:
                for index in objects:
                    pdo.add_variable(index)
                pdo.trans_type = SYNCHRONOUS
                if maps is rpdo:
                    pdo.event_timer = deadline_ms  # RPDO deadline monitoring (CiA 301)
            pdo.save()


def _disable_unlisted_pdos(node: canopen.RemoteNode) -> list[ObjectCheck]:
    """Disable RPDO/TPDO 1-4 that the drive has but the EDS does not list (a real drive's
    TPDO2-4 are often valid by default and would load the bus): COB-ID bit 31 set, read back.
    The EDS's own PDOs are set up by _configure_pdos."""
    out: list[ObjectCheck] = []
    for base, kind in ((0x1400, "RPDO"), (0x1800, "TPDO")):
        for k in range(_PREDEFINED_PDOS):
            index = base + k
            if index in node.object_dictionary:
                continue
            try:
                cob = struct.unpack("<I", node.sdo.upload(index, 1)[:4].ljust(4, b"\0"))[0]
            except SdoAbortedError:
                continue  # the drive has no such PDO
            disabled = cob | _PDO_INVALID
            if cob != disabled:
                node.sdo.download(index, 1, struct.pack("<I", disabled))
            back = struct.unpack("<I", node.sdo.upload(index, 1)[:4].ljust(4, b"\0"))[0]
            out.append(ObjectCheck(index, 1, f"{kind}{k + 1} COB-ID, disabled (bit 31)",
                                   disabled, back, True))
    return out


def read_position(node: canopen.RemoteNode, drive: JointDrive) -> tuple[int, int]:
    """The drive's statusword and actual position [counts], by SDO, checked for plausibility:
    inside the joint's limits, give or take its following-error window.

    Raises:
        CanopenStartupError: the SDO failed, or the position lies outside the limits (an
            encoder or home offset lost, or the joint moved while off): the message names the
            node, 0x6064 and the figures.
    """
    try:
        sw, counts = (int(node.sdo[cia402.STATUSWORD].raw),
                      int(node.sdo[cia402.POSITION_ACTUAL].raw))
    except (SdoCommunicationError, SdoAbortedError) as exc:
        raise CanopenStartupError(f"{_who(drive)}: reading status and position failed "
                                  f"({exc})") from exc
    q = drive.to_si(counts)
    slack = drive.following_error
    if not drive.lower - slack <= q <= drive.upper + slack:
        k, unit = (1.0, "m") if drive.kind == "prismatic" else (180.0 / math.pi, "deg")
        raise CanopenStartupError(
            f"{_who(drive)}: actual position 0x6064 = {counts} counts = {q * k:.6g} {unit} lies "
            f"outside the joint's limits [{drive.lower * k:.6g}, {drive.upper * k:.6g}] {unit}: "
            "encoder or home offset lost, or the joint moved while off; not enabled")
    return sw, counts


@dataclass(frozen=True)
class CommissioningReport:
    """What start-up established on every drive (the log and ``GET /api/bridge`` show it).

    Attributes:
        started_at: Wall-clock time of the start-up, ISO 8601 UTC.
        interface, channel: The CAN bus.
        rate_hz: Control rate [Hz] (RPDOs, SYNC; the heartbeat every ``heartbeat_period_s``).
        heartbeat_period_s: The bridge's heartbeat, sent by its control loop [s].
        drives: One entry per drive, in the bridge's joint order.
        startup_faults: (node id, 0x603F error code) of every drive found in FAULT.
        startup_emcy: (node id, error code, error register) of every EMCY received before
            the bridge supervised (during start-up).
        bitrate: The configured bit rate [bit/s].
        bus_load_nominal, bus_load_worst: The PDO layout's load of the bus (fraction of the
            bit rate), without and with worst-case bit stuffing.
        position_check: Every drive's reported position against the last known one
            (positions.py); empty when the bridge keeps no positions (simulated drives).
        positions_file: The file of the last known positions, or None.
    """

    started_at: str
    interface: str
    channel: str
    rate_hz: float
    heartbeat_period_s: float
    drives: tuple[DriveCommissioning, ...]
    startup_faults: tuple[tuple[int, int], ...] = ()
    startup_emcy: tuple[tuple[int, int, int], ...] = ()
    bitrate: int = 0
    bus_load_nominal: float = 0.0
    bus_load_worst: float = 0.0
    position_check: tuple[JointCheck, ...] = ()
    positions_file: str | None = None

    def as_dict(self) -> dict[str, object]:
        """Plain data (JSON types only)."""
        return {
            "started_at": self.started_at, "interface": self.interface,
            "channel": self.channel, "rate_hz": self.rate_hz,
            "heartbeat_period_s": self.heartbeat_period_s, "bitrate": self.bitrate,
            "bus_load_nominal": self.bus_load_nominal, "bus_load_worst": self.bus_load_worst,
            "drives": [{
                "node_id": d.node_id, "joint": d.joint,
                "identity": {"device_type": d.identity.device_type,
                             "vendor_id": d.identity.vendor_id,
                             "product_code": d.identity.product_code,
                             "revision": d.identity.revision, "serial": d.identity.serial},
                "objects": [{"index": f"0x{c.index:04X}", "subindex": c.subindex,
                             "name": c.name, "value": c.value, "read_back": c.read_back,
                             "written": c.written} for c in d.objects],
                "error_history": list(d.error_history)}
                for d in self.drives],
            "startup_faults": [{"node_id": n, "error_code": code,
                                "description": cia402.describe_error(code)}
                               for n, code in self.startup_faults],
            "startup_emcy": [{"node_id": n, "error_code": code, "error_register": reg,
                              "description": cia402.describe_error(code)}
                             for n, code, reg in self.startup_emcy],
            "positions_file": self.positions_file,
            "position_check": [c.as_dict() for c in self.position_check]}

    def summary(self) -> str:
        """One line: the bus, the drives, the faults and EMCYs seen during start-up."""
        faults = "; ".join(f"node {n} 0x{c:04X}" for n, c in self.startup_faults) or "none"
        emcy = "; ".join(f"node {n} 0x{c:04X}" for n, c, _ in self.startup_emcy) or "none"
        accepted = "; ".join(f"node {c.node_id} by {c.accepted_by}" for c in self.position_check
                             if c.accepted_by is not None) or "none"
        check = (f"; start position checked against {self.positions_file}, accepted by an "
                 f"operator: {accepted}" if self.positions_file else
                 "; start position not checked against a last known one")
        return (f"commissioning on {self.interface}/{self.channel} at {self.rate_hz:g} Hz: "
                f"{len(self.drives)} drives, bus load {self.bus_load_nominal:.1%} nominal, "
                f"{self.bus_load_worst:.1%} worst case of {self.bitrate} bit/s; found in "
                f"FAULT: {faults}; EMCY during start-up: {emcy}{check}")
