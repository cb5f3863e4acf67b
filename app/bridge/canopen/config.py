"""The drive configuration: which CANopen node drives which joint, and how counts map to SI.

A TOML file (default: ``drives.toml`` next to this module) has a ``[bus]`` table with the
timing of the bus and one ``[joints.<full joint name>]`` table per active joint::

    [joints.middle_j2_shoulder]
    node_id = 22                        # CANopen node id, 1..127, unique
    counts_per_unit = 20860.7567        # encoder counts per motor-side unit (rad, or m)
    gear_ratio = 100.0                  # motor-side motion per joint motion
    sign = 1                            # +1 or -1: drive direction vs. the joint's axis
    lower_deg = -165.0                  # position limits (lower/upper [m] for the lift);
    upper_deg = 165.0                   #   must lie inside robot.toml's limits
    following_error_deg = 1.0           # |commanded - actual| window ([m] for the lift)
    in_position_deg = 0.01              # "at the goal" window ([m] for the lift)
    vendor_id = 0x00000E11              # expected 0x1018:1 (identity pinning)
    product_code = 0x00000402           # expected 0x1018:2
    serial = 1001                       # expected 0x1018:4 (optional)
    polarity = 0                        # expected 0x607E (optional, default 0)
    home_offset_counts = 0              # written to 0x607C, read back (optional, default 0)
    start_tolerance_deg = 0.1           # start-up plausibility ([m]: start_tolerance; optional)
    brake = false                       # a holding brake the drive controls (optional)
    brake_engage_ms = 150               # the drive's brake engage delay (with brake = true)

Counts: ``counts = round(sign * q * counts_per_unit * gear_ratio)`` with q in [m] or [rad].
Every problem is a :class:`CanopenConfigError` naming the file and the entry.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from app.bridge.canopen.busload import BusLoad, bus_load
from app.bridge.canopen.errors import CanopenConfigError
from robot_description.parameters import ARM_NAMES, RobotParams, load_parameters

INT32_MAX = 2**31 - 1
_LIMIT_TOL = 1e-9  # [m or rad] round-off slack when comparing with the robot model's limits

_BUS_KEYS = {"rate_hz", "heartbeat_period_ms", "heartbeat_timeout_factor", "pdo_timeout_ms",
             "sdo_timeout_s", "enable_timeout_s", "following_error_cycles",
             "fault_reset_at_startup", "eds", "master_node_id", "rpdo_timeout_ms",
             "abort_connection_option", "fault_reaction_option", "bitrate",
             "bus_load_budget"}
_BITRATES = (10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)  # CiA 301
_COMMON_KEYS = {"node_id", "counts_per_unit", "gear_ratio", "sign", "vendor_id",
                "product_code"}
_OPTIONAL_KEYS = {"serial", "polarity", "home_offset_counts", "brake", "brake_engage_ms"}
_ABORT_OPTIONS = (1, 2, 3)  # 0x6007: fault, disable voltage, quick stop (0 = ignore: refused)
_FAULT_REACTIONS = (0, 1, 2, 3, 4)  # 0x605E (CiA 402)
_PRISMATIC_KEYS = {"lower", "upper", "following_error", "in_position"}
_REVOLUTE_KEYS = {"lower_deg", "upper_deg", "following_error_deg", "in_position_deg"}
_PRISMATIC_OPTIONAL = {"start_tolerance"}
_REVOLUTE_OPTIONAL = {"start_tolerance_deg"}


def default_config_path() -> Path:
    """The shipped configuration (``app/bridge/canopen/drives.toml``)."""
    return Path(str(resources.files("app.bridge.canopen") / "drives.toml"))


def default_eds_path() -> Path:
    """The shipped object dictionary of the drives (``app/bridge/canopen/drive.eds``)."""
    return Path(str(resources.files("app.bridge.canopen") / "drive.eds"))


@dataclass(frozen=True)
class JointDrive:
    """One joint's drive.

    Attributes:
        joint: Full joint name, e.g. ``"left_j3_elbow"``.
        kind: ``"prismatic"`` (positions in [m]) or ``"revolute"`` ([rad]).
        node_id: CANopen node id, 1..127.
        counts_per_unit: Encoder counts per motor-side unit [counts/rad or counts/m], > 0.
        gear_ratio: Motor-side motion per joint motion, > 0 (dimensionless).
        sign: +1 or -1.
        lower, upper: Position limits [m or rad], inside the robot model's limits.
        velocity, acceleration: The robot model's limits [m/s, m/s^2 or rad/s, rad/s^2].
        following_error: Largest allowed |commanded - actual| [m or rad].
        in_position: Largest |goal - actual| at which a trajectory counts as done [m or rad].
        vendor_id, product_code: The identity the node must report (0x1018:1, 0x1018:2).
        serial: The serial number it must report (0x1018:4), or None: not pinned.
        polarity: The expected 0x607E (0: the drive does not invert; ``sign`` does it).
        home_offset: The home offset 0x607C [counts], written at commissioning and read
            back: the drive's absolute encoder reading plus it is 0x6064, the joint position
            ``to_si`` converts (the calibration at installation; no homing run).
        start_tolerance: Largest move of the joint between the last known position (persisted
            by the bridge) and the one its drive reports at the next start-up [m or rad];
            default: the following-error window.
        brake: The joint has a holding brake that its drive controls (the lifts: vertical).
        brake_engage_time: The drive's brake engage delay [s]: on every transition that
            switches the power stage off it sets its brake output and holds the axis this long
            first (0.0 without a brake).
    """

    joint: str
    kind: Literal["prismatic", "revolute"]
    node_id: int
    counts_per_unit: float
    gear_ratio: float
    sign: int
    lower: float
    upper: float
    velocity: float
    acceleration: float
    following_error: float
    in_position: float
    vendor_id: int = 0
    product_code: int = 0
    serial: int | None = None
    polarity: int = 0
    home_offset: int = 0
    start_tolerance: float = 0.0
    brake: bool = False
    brake_engage_time: float = 0.0

    @property
    def scale(self) -> float:
        """Signed counts per joint unit [counts/m or counts/rad]."""
        return self.sign * self.counts_per_unit * self.gear_ratio

    def to_counts(self, q: float) -> int:
        """Joint position [m or rad] -> drive position [counts] (int32)."""
        return round(q * self.scale)

    def to_si(self, counts: int) -> float:
        """Drive position [counts] -> joint position [m or rad]."""
        return counts / self.scale


@dataclass(frozen=True)
class BusSettings:
    """Timing of the bus and of the supervision.

    Attributes:
        rate_hz: Control rate [Hz]: one RPDO per drive and one SYNC per period.
        heartbeat_period: Heartbeat producer time written to every drive (0x1017) [s].
        heartbeat_timeout: A drive whose last heartbeat is older than this is lost [s].
        pdo_timeout: A drive whose last TPDO is older than this is lost [s].
        sdo_timeout: SDO response timeout [s].
        enable_timeout: Time the drives get to reach Operation Enabled [s].
        following_error_cycles: Consecutive periods over the window before a following error
            trips (filters a single late TPDO on a loaded host).
        fault_reset_at_startup: Try a fault reset on drives found in FAULT at start-up.
        eds: The drives' object dictionary (EDS file).
        master_node_id: Node id of the bridge's own heartbeat, sent by the control loop
            every ``heartbeat_period``; each drive consumes it (0x1016, timeout
            ``heartbeat_timeout``) and faults when the host goes silent.
        rpdo_timeout: RPDO deadline written to every drive (0x1400:5, event timer) [s]: a
            drive that gets no RPDO for this long reacts (EMCY 0x8250) as ``abort_connection``.
        abort_connection_option: 0x6007: 1 fault, 2 disable voltage, 3 quick stop.
        fault_reaction_option: 0x605E: 0 disable drive, 1 slow-down ramp, 2 quick-stop ramp,
            3 current limit, 4 voltage limit.
        bitrate: The bus's bit rate [bit/s] (set on the interface, e.g. ``ip link``).
        bus_load_budget: Largest worst-case bus load (fraction of the bit rate) the PDO layout
            may need; above it start-up is refused.
    """

    rate_hz: float
    heartbeat_period: float
    heartbeat_timeout: float
    pdo_timeout: float
    sdo_timeout: float
    enable_timeout: float
    following_error_cycles: int
    fault_reset_at_startup: bool
    eds: Path
    master_node_id: int
    rpdo_timeout: float = 0.1
    abort_connection_option: int = 1
    fault_reaction_option: int = 2
    bitrate: int = 1_000_000
    bus_load_budget: float = 0.6

    @property
    def period(self) -> float:
        """Control period [s]."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class CanopenConfig:
    """The validated configuration: bus settings and the 18 drives in the bridge's joint order.

    Attributes:
        bus: Timing and supervision settings.
        drives: One entry per active joint, in robot order (arms left, middle, right; J1-J6).
        source: The file it was read from.
    """

    bus: BusSettings
    drives: tuple[JointDrive, ...]
    source: Path

    @property
    def bus_load(self) -> BusLoad:
        """The PDO layout's load of the bus at the configured rate and bit rate."""
        return bus_load(len(self.drives), self.bus.rate_hz, self.bus.heartbeat_period,
                        self.bus.bitrate)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Full names of the driven joints, in order."""
        return tuple(d.joint for d in self.drives)

    def drive(self, joint: str) -> JointDrive:
        """The drive of a joint (full name)."""
        for d in self.drives:
            if d.joint == joint:
                return d
        raise KeyError(joint)


# -- loading -----------------------------------------------------------------------------------
def _number(entry: Mapping[str, Any], key: str, where: str, *, positive: bool = True) -> float:
    value = entry.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CanopenConfigError(f"{where}: {key} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0):
        raise CanopenConfigError(
            f"{where}: {key} must be {'> 0 and ' if positive else ''}finite, got {value!r}")
    return value


def _integer(entry: Mapping[str, Any], key: str, where: str, lo: int, hi: int) -> int:
    value = entry.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise CanopenConfigError(
            f"{where}: {key} must be an integer in [{lo}, {hi}], got {value!r}")
    return value


def _bus(raw: Any, source: Path) -> BusSettings:
    where = f"{source} [bus]"
    if not isinstance(raw, dict):
        raise CanopenConfigError(f"{source}: missing [bus] table")
    unknown = set(raw) - _BUS_KEYS
    if unknown:
        raise CanopenConfigError(f"{where}: unknown keys {sorted(unknown)}; valid: "
                                 f"{sorted(_BUS_KEYS)}")
    rate = _number(raw, "rate_hz", where)
    if not 10.0 <= rate <= 1000.0:
        raise CanopenConfigError(f"{where}: rate_hz must lie in [10, 1000], got {rate}")
    hb = _integer(raw, "heartbeat_period_ms", where, 10, 10_000) / 1000.0
    factor = _number(raw, "heartbeat_timeout_factor", where)
    if factor < 1.5:
        raise CanopenConfigError(
            f"{where}: heartbeat_timeout_factor must be >= 1.5 (one late heartbeat must not "
            f"trip), got {factor}")
    pdo = _integer(raw, "pdo_timeout_ms", where, 1, 60_000) / 1000.0
    if pdo < 2.0 / rate:
        raise CanopenConfigError(
            f"{where}: pdo_timeout_ms must cover at least 2 control periods "
            f"({2000.0 / rate:.0f} ms), got {pdo * 1000:.0f} ms")
    fault_reset = raw.get("fault_reset_at_startup")
    if not isinstance(fault_reset, bool):
        raise CanopenConfigError(f"{where}: fault_reset_at_startup must be true or false")
    eds_name = raw.get("eds")
    if not isinstance(eds_name, str) or not eds_name:
        raise CanopenConfigError(f"{where}: eds must name an EDS file")
    eds = Path(eds_name) if Path(eds_name).is_absolute() else source.parent / eds_name
    if not eds.is_file():
        raise CanopenConfigError(f"{where}: EDS file {eds} does not exist")
    rpdo = _integer(raw, "rpdo_timeout_ms", where, 1, 65_535) / 1000.0
    if rpdo < 2.0 / rate:
        raise CanopenConfigError(
            f"{where}: rpdo_timeout_ms must cover at least 2 control periods "
            f"({2000.0 / rate:.0f} ms), got {rpdo * 1000:.0f} ms")
    abort = raw.get("abort_connection_option")
    if isinstance(abort, bool) or abort not in _ABORT_OPTIONS:
        raise CanopenConfigError(
            f"{where}: abort_connection_option (0x6007) must be 1 (fault), 2 (disable "
            f"voltage) or 3 (quick stop), got {abort!r}; 0 would let a drive keep moving "
            "after it lost the host")
    reaction = raw.get("fault_reaction_option")
    if isinstance(reaction, bool) or reaction not in _FAULT_REACTIONS:
        raise CanopenConfigError(
            f"{where}: fault_reaction_option (0x605E) must be one of {_FAULT_REACTIONS}, "
            f"got {reaction!r}")
    bitrate = raw.get("bitrate")
    if isinstance(bitrate, bool) or bitrate not in _BITRATES:
        raise CanopenConfigError(f"{where}: bitrate must be one of {_BITRATES} bit/s, got "
                                 f"{bitrate!r}")
    budget = _number(raw, "bus_load_budget", where)
    if budget > 1.0:
        raise CanopenConfigError(f"{where}: bus_load_budget must lie in (0, 1], got {budget}")
    return BusSettings(
        rate_hz=rate, heartbeat_period=hb, heartbeat_timeout=hb * factor, pdo_timeout=pdo,
        sdo_timeout=_number(raw, "sdo_timeout_s", where),
        enable_timeout=_number(raw, "enable_timeout_s", where),
        following_error_cycles=_integer(raw, "following_error_cycles", where, 1, 1000),
        fault_reset_at_startup=fault_reset, eds=eds,
        master_node_id=_integer(raw, "master_node_id", where, 1, 127),
        rpdo_timeout=rpdo, abort_connection_option=int(abort),
        fault_reaction_option=int(reaction), bitrate=int(bitrate), bus_load_budget=budget)


def _drive(name: str, raw: Any, params: RobotParams, source: Path) -> JointDrive:
    where = f"{source} [joints.{name}]"
    if not isinstance(raw, dict):
        raise CanopenConfigError(f"{where}: must be a table")
    arm = name.split("_", 1)[0]
    lim = params.arm(arm).joint(name)
    extra = _PRISMATIC_KEYS if lim.kind == "prismatic" else _REVOLUTE_KEYS
    optional = _OPTIONAL_KEYS | (_PRISMATIC_OPTIONAL if lim.kind == "prismatic"
                                 else _REVOLUTE_OPTIONAL)
    keys = set(raw)
    if keys - _COMMON_KEYS - optional - extra:
        raise CanopenConfigError(
            f"{where}: unknown keys {sorted(keys - _COMMON_KEYS - optional - extra)} "
            f"for a {lim.kind} joint; valid: {sorted(_COMMON_KEYS | optional | extra)}")
    missing = (_COMMON_KEYS | extra) - keys
    if missing:
        raise CanopenConfigError(f"{where}: missing keys {sorted(missing)}")
    node_id = _integer(raw, "node_id", where, 1, 127)
    cpu = _number(raw, "counts_per_unit", where)
    gear = _number(raw, "gear_ratio", where)
    sign = raw.get("sign")
    if sign not in (1, -1) or isinstance(sign, bool):
        raise CanopenConfigError(f"{where}: sign must be 1 or -1, got {sign!r}")
    k = 1.0 if lim.kind == "prismatic" else math.pi / 180.0
    sfx = "" if lim.kind == "prismatic" else "_deg"
    lower = _number(raw, f"lower{sfx}", where, positive=False) * k
    upper = _number(raw, f"upper{sfx}", where, positive=False) * k
    ferr = _number(raw, f"following_error{sfx}", where) * k
    inpos = _number(raw, f"in_position{sfx}", where) * k
    if not lower < upper:
        raise CanopenConfigError(f"{where}: lower{sfx} must be < upper{sfx}")
    if lower < lim.lower - _LIMIT_TOL or upper > lim.upper + _LIMIT_TOL:
        unit = "m" if lim.kind == "prismatic" else "deg"
        raise CanopenConfigError(
            f"{where}: limits [{lower / k:.6g}, {upper / k:.6g}] {unit} leave the robot "
            f"model's limits [{lim.lower / k:.6g}, {lim.upper / k:.6g}] {unit}")
    if not inpos < ferr:
        raise CanopenConfigError(f"{where}: in_position{sfx} must be < following_error{sfx}")
    u32 = 2**32 - 1
    serial = (_integer(raw, "serial", where, 0, u32) if "serial" in raw else None)
    polarity = _integer(raw, "polarity", where, 0, 255) if "polarity" in raw else 0
    home = (_integer(raw, "home_offset_counts", where, -(2**31), INT32_MAX)
            if "home_offset_counts" in raw else 0)
    tol = (_number(raw, f"start_tolerance{sfx}", where) * k if f"start_tolerance{sfx}" in raw
           else ferr)
    brake = raw.get("brake", False)
    if not isinstance(brake, bool):
        raise CanopenConfigError(f"{where}: brake must be true or false, got {brake!r}")
    if lim.kind == "prismatic" and not brake:
        # J1 is a vertical lift: with the power stage off and no brake it drops under gravity.
        raise CanopenConfigError(f"{where}: a vertical lift needs its holding brake "
                                 "(brake = true, brake_engage_ms)")
    if brake and "brake_engage_ms" not in raw:
        raise CanopenConfigError(f"{where}: brake = true needs brake_engage_ms (the time the "
                                 "drive holds the axis after setting its brake output)")
    if not brake and "brake_engage_ms" in raw:
        raise CanopenConfigError(f"{where}: brake_engage_ms is given but brake is not true")
    engage = _integer(raw, "brake_engage_ms", where, 1, 65_535) / 1000.0 if brake else 0.0
    drive = JointDrive(name, lim.kind, node_id, cpu, gear, int(sign), lower, upper,
                       lim.velocity, lim.acceleration, ferr, inpos,
                       vendor_id=_integer(raw, "vendor_id", where, 0, u32),
                       product_code=_integer(raw, "product_code", where, 0, u32),
                       serial=serial, polarity=polarity, home_offset=home,
                       start_tolerance=tol, brake=brake, brake_engage_time=engage)
    if max(abs(lower), abs(upper)) * abs(drive.scale) > INT32_MAX:
        raise CanopenConfigError(
            f"{where}: the limits are out of the int32 position range at "
            f"{abs(drive.scale):.6g} counts per unit; lower counts_per_unit or gear_ratio")
    if inpos * abs(drive.scale) < 1.0:
        raise CanopenConfigError(
            f"{where}: resolution too coarse: the in-position window is "
            f"{inpos * abs(drive.scale):.3g} counts (< 1)")
    if tol * abs(drive.scale) < 1.0:
        raise CanopenConfigError(f"{where}: start_tolerance{sfx} is below one count")
    return drive


def parse_config(data: Mapping[str, Any], source: Path,
                 params: RobotParams | None = None) -> CanopenConfig:
    """Validate parsed TOML ``data`` (read from ``source``) against the robot model.

    Raises:
        CanopenConfigError: naming the entry and the problem.
    """
    params = params if params is not None else load_parameters()
    unknown = set(data) - {"bus", "joints"}
    if unknown:
        raise CanopenConfigError(f"{source}: unknown tables {sorted(unknown)}; valid: bus, joints")
    bus = _bus(data.get("bus"), source)
    joints = data.get("joints")
    if not isinstance(joints, dict):
        raise CanopenConfigError(f"{source}: missing [joints.<name>] tables")
    active = [j.name for a in ARM_NAMES for j in params.arm(a).joints if not j.passive]
    passive = {j.name for a in ARM_NAMES for j in params.arm(a).joints if j.passive}
    for name in joints:
        if name in passive:
            raise CanopenConfigError(f"{source} [joints.{name}]: {name} is a passive joint "
                                     "(moved by hand, no drive)")
        if name not in active:
            raise CanopenConfigError(f"{source} [joints.{name}]: no such active joint; valid: "
                                     f"{', '.join(active)}")
    missing = [n for n in active if n not in joints]
    if missing:
        raise CanopenConfigError(f"{source}: no drive configured for {', '.join(missing)}")
    drives = tuple(_drive(n, joints[n], params, source) for n in active)
    owners: dict[int, str] = {}
    for d in drives:
        if d.node_id in owners:
            raise CanopenConfigError(
                f"{source} [joints.{d.joint}]: node_id {d.node_id} is already used by "
                f"{owners[d.node_id]}")
        owners[d.node_id] = d.joint
    if bus.master_node_id in owners:
        raise CanopenConfigError(
            f"{source} [bus]: master_node_id {bus.master_node_id} is the node id of "
            f"{owners[bus.master_node_id]}")
    config = CanopenConfig(bus, drives, source)
    load = config.bus_load
    if load.worst > bus.bus_load_budget:
        raise CanopenConfigError(
            f"{source} [bus]: {len(drives)} drives at {bus.rate_hz:g} Hz need "
            f"{load.worst:.1%} of {bus.bitrate} bit/s with worst-case bit stuffing (nominal "
            f"{load.nominal:.1%}), over bus_load_budget {bus.bus_load_budget:.0%}: lower "
            "rate_hz, raise the bit rate or split the drives over more buses")
    return config


def load_config(path: str | Path | None = None,
                params: RobotParams | None = None) -> CanopenConfig:
    """Read and validate a drive configuration file (default: the shipped drives.toml).

    Raises:
        CanopenConfigError: unreadable file, TOML syntax error (e.g. a joint twice), or any
            inconsistency; the message names the file and the entry.
    """
    source = Path(path) if path is not None else default_config_path()
    try:
        text = source.read_text(encoding="utf-8")
    except OSError as exc:
        raise CanopenConfigError(f"cannot read drive configuration {source}: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CanopenConfigError(f"{source}: not valid TOML ({exc})") from exc
    return parse_config(data, source, params)
