"""Load and validate robot.toml into frozen dataclasses (SI units inside: metres, radians, s)."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from robot_description.errors import ParameterError

DEFAULT_PATH = Path(__file__).resolve().parent / "robot.toml"

ARM_NAMES: tuple[str, ...] = ("middle", "left", "right")
"""The three arms, in a fixed order (the middle arm carries the implant)."""

ACTIVE_JOINTS: tuple[str, ...] = (
    "j1_lift",
    "j2_shoulder",
    "j3_elbow",
    "j4_wrist_yaw",
    "j5_wrist_pitch",
    "j6_wrist_roll",
)
"""Active joint suffixes of every arm; the URDF joint name is ``f"{arm}_{suffix}"``."""

PassiveKind = Literal["prismatic", "spherical"]

PASSIVE_JOINTS: dict[PassiveKind, tuple[str, ...]] = {
    "prismatic": ("passive_slide",),
    "spherical": ("passive_rx", "passive_ry", "passive_rz"),
}
"""Passive joint suffixes per passive-joint kind (a spherical joint = three revolute joints)."""

PRISMATIC_SUFFIXES = frozenset({"j1_lift", "passive_slide"})


@dataclass(frozen=True)
class Mount:
    """Base pose of an arm in the robot frame: position [m] and yaw about +Z [rad]."""

    x: float
    y: float
    z: float
    yaw: float


@dataclass(frozen=True)
class Column:
    """Lift column: fixed outer column and moving carriage (shoulder housing) [m]."""

    radius: float
    height: float
    carriage_radius: float
    carriage_height: float


@dataclass(frozen=True)
class UpperArm:
    """Upper arm: stadium of length l1 [m] (axis to axis), width w1 [m], extruded by thickness."""

    length: float
    width: float
    thickness: float


@dataclass(frozen=True)
class Forearm:
    """Forearm: rectangle ``length x width`` plus a semicircle at the elbow [m].

    Attributes:
        elbow_gap: Vertical gap between the upper arm's top and the forearm's bottom [m].
        wrist_offset: Distance from the forearm's far end back to the J4 axis [m].
    """

    length: float
    width: float
    thickness: float
    elbow_gap: float
    wrist_offset: float

    @property
    def wrist_axis(self) -> float:
        """Distance from the J3 axis to the J4 axis along the forearm [m]."""
        return self.length - self.wrist_offset


@dataclass(frozen=True)
class Wrist:
    """Wrist: J4 housing under the forearm, J5/J6 meeting at the wrist centre [m]."""

    housing_radius: float
    drop: float
    pitch_radius: float
    pitch_length: float
    roll_radius: float
    roll_length: float


@dataclass(frozen=True)
class EndEffector:
    """End effector (bone clamp or implant holder) after the passive joint(s) [m].

    The implant dimensions are 0 when the arm carries no implant.
    """

    kind: str
    length: float
    width: float
    height: float
    implant_length: float = 0.0
    implant_width: float = 0.0
    implant_height: float = 0.0


@dataclass(frozen=True)
class JointLimits:
    """Limits of one joint, SI units.

    Attributes:
        name: Full joint name, e.g. ``"middle_j2_shoulder"``.
        kind: ``"prismatic"`` or ``"revolute"``.
        passive: True for joints moved by hand (not driven).
        lower, upper: Position limits [m] or [rad].
        velocity: Speed limit [m/s] or [rad/s], > 0.
        acceleration: Acceleration limit [m/s^2] or [rad/s^2], > 0.
        effort: Force [N] or torque [N m] limit, >= 0.
    """

    name: str
    kind: Literal["prismatic", "revolute"]
    passive: bool
    lower: float
    upper: float
    velocity: float
    acceleration: float
    effort: float

    def contains(self, value: float, tol: float = 1e-9) -> bool:
        """True when ``value`` [m or rad] lies in [lower - tol, upper + tol]."""
        return self.lower - tol <= value <= self.upper + tol


@dataclass(frozen=True)
class ArmParams:
    """All parameters of one arm; ``joints`` in chain order (active, then passive)."""

    name: str
    passive_kind: PassiveKind
    mount: Mount
    column: Column
    upper_arm: UpperArm
    forearm: Forearm
    wrist: Wrist
    end_effector: EndEffector
    joints: tuple[JointLimits, ...]

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Full joint names in chain order."""
        return tuple(j.name for j in self.joints)

    def joint(self, name: str) -> JointLimits:
        """The limits of the joint with full name or suffix ``name`` (e.g. ``"j3_elbow"``)."""
        for j in self.joints:
            if name in (j.name, j.name.removeprefix(f"{self.name}_")):
                return j
        from robot_description.errors import UnknownName

        raise UnknownName(f"arm {self.name!r} has no joint {name!r}; valid: {self.joint_names}")


@dataclass(frozen=True)
class RobotParams:
    """The whole robot: its name and the three arms (keyed by arm name)."""

    name: str
    arms: Mapping[str, ArmParams]

    def arm(self, name: str) -> ArmParams:
        """The arm called ``name``; raises UnknownName listing the valid arm names."""
        try:
            return self.arms[name]
        except KeyError:
            from robot_description.errors import UnknownName

            raise UnknownName(f"unknown arm {name!r}; valid: {tuple(self.arms)}") from None


class _Table:
    """A TOML table with its dotted path, for error messages naming the bad key."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, dict):
            raise ParameterError(f"{path} must be a table, got {type(data).__name__}")
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def raw(self, name: str) -> Any:
        if name not in self.data:
            raise ParameterError(f"missing key {self.key(name)}")
        self.used.add(name)
        return self.data[name]

    def table(self, name: str) -> _Table:
        return _Table(self.raw(name), self.key(name))

    def string(self, name: str, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(name)
        if not isinstance(value, str):
            raise ParameterError(f"{self.key(name)} must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise ParameterError(f"{self.key(name)} must be one of {choices}, got {value!r}")
        return value

    def number(self, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{self.key(name)} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(f"{self.key(name)} must be finite, got {value}")
        if positive and value <= 0:
            raise ParameterError(f"{self.key(name)} must be > 0, got {value}")
        if nonneg and value < 0:
            raise ParameterError(f"{self.key(name)} must be >= 0, got {value}")
        return value

    def done(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            names = ", ".join(self.key(k) for k in extra)
            raise ParameterError(f"unknown key(s) {names}; valid: {sorted(self.used)}")


def _fields(t: _Table, names: tuple[str, ...], **kw: bool) -> dict[str, float]:
    return {n: t.number(n, **kw) for n in names}


def _joint(t: _Table, arm: str, suffix: str, passive: bool) -> JointLimits:
    kind: Literal["prismatic", "revolute"]
    if suffix in PRISMATIC_SUFFIXES:
        kind = "prismatic"
        lo, hi = t.number("lower"), t.number("upper")
        vel, acc = t.number("velocity", positive=True), t.number("acceleration", positive=True)
        lo_key = t.key("lower")
    else:
        kind = "revolute"
        lo_deg, hi_deg = t.number("lower_deg"), t.number("upper_deg")
        for key, v in (("lower_deg", lo_deg), ("upper_deg", hi_deg)):
            if abs(v) > 360.0:
                raise ParameterError(f"{t.key(key)} must lie in [-360, 360] deg, got {v}")
        lo, hi = math.radians(lo_deg), math.radians(hi_deg)
        vel = math.radians(t.number("velocity_deg", positive=True))
        acc = math.radians(t.number("acceleration_deg", positive=True))
        lo_key = t.key("lower_deg")
    if lo >= hi:
        raise ParameterError(f"{lo_key} must be < the upper limit (empty or reversed range)")
    effort = t.number("effort", nonneg=True)
    t.done()
    return JointLimits(f"{arm}_{suffix}", kind, passive, lo, hi, vel, acc, effort)


def _arm(t: _Table, name: str) -> ArmParams:
    passive = t.string("passive", tuple(PASSIVE_JOINTS))
    passive_kind = next(k for k in PASSIVE_JOINTS if k == passive)  # the key: a PassiveKind
    m = t.table("mount")
    mount = Mount(m.number("x"), m.number("y"), m.number("z"), math.radians(m.number("yaw_deg")))
    m.done()
    c = t.table("column")
    column = Column(**_fields(c, ("radius", "height", "carriage_radius", "carriage_height"),
                              positive=True))
    c.done()
    u = t.table("upper_arm")
    upper = UpperArm(**_fields(u, ("length", "width", "thickness"), positive=True))
    u.done()
    f = t.table("forearm")
    fore = Forearm(
        **_fields(f, ("length", "width", "thickness"), positive=True),
        elbow_gap=f.number("elbow_gap", nonneg=True),
        wrist_offset=f.number("wrist_offset", nonneg=True),
    )
    w = t.table("wrist")
    wrist = Wrist(**_fields(w, ("housing_radius", "drop", "pitch_radius", "pitch_length",
                                "roll_radius", "roll_length"), positive=True))
    # The J4 housing footprint (disk at the J4 axis) must lie inside the forearm rectangle.
    if wrist.housing_radius > fore.width / 2:
        raise ParameterError(
            f"{w.key('housing_radius')}={wrist.housing_radius} must be <= "
            f"{f.key('width')}/2={fore.width / 2} (wrist footprint inside the forearm)"
        )
    if not wrist.housing_radius <= fore.wrist_offset <= fore.length - wrist.housing_radius:
        raise ParameterError(
            f"{f.key('wrist_offset')}={fore.wrist_offset} must lie in [housing_radius, "
            f"length - housing_radius] = [{wrist.housing_radius}, "
            f"{fore.length - wrist.housing_radius}] (wrist footprint inside the forearm)"
        )
    if fore.length < fore.width / 2:
        raise ParameterError(f"{f.key('length')} must be >= {f.key('width')}/2")
    f.done()
    w.done()
    e = t.table("end_effector")
    kind = e.string("kind", ("implant_holder", "bone_clamp"))
    dims = _fields(e, ("length", "width", "height"), positive=True)
    implant = {}
    if kind == "implant_holder":
        implant = _fields(e, ("implant_length", "implant_width", "implant_height"), positive=True)
    ee = EndEffector(kind, **dims, **implant)
    e.done()
    jt = t.table("joints")
    joints = [_joint(jt.table(s), name, s, False) for s in ACTIVE_JOINTS]
    joints += [_joint(jt.table(s), name, s, True) for s in PASSIVE_JOINTS[passive_kind]]
    jt.done()
    for j in joints[1:3]:  # J2, J3 are the planner's theta1, theta2: limits inside [-pi, pi]
        if j.lower < -math.pi - 1e-12 or j.upper > math.pi + 1e-12:
            raise ParameterError(
                f"arms.{name}.joints.{j.name.removeprefix(name + '_')} limits must lie inside "
                "[-180, 180] deg (planner C-space)"
            )
    t.done()
    return ArmParams(name, passive_kind, mount, column, upper, fore, wrist, ee,
                     tuple(joints))


def parse_parameters(data: Mapping[str, Any]) -> RobotParams:
    """Validate a parsed robot.toml (nested dicts) into RobotParams.

    Raises:
        ParameterError: naming the dotted key that is missing, unknown or invalid.
    """
    top = _Table(dict(data), "")
    robot = top.table("robot")
    name = robot.string("name")
    robot.done()
    arms_t = top.table("arms")
    arms = {}
    for arm in ARM_NAMES:
        arms[arm] = _arm(arms_t.table(arm), arm)
    arms_t.done()
    top.done()
    return RobotParams(name, arms)


def load_parameters(path: str | Path | None = None) -> RobotParams:
    """Load robot.toml (default: the one next to this module) into RobotParams.

    Raises:
        ParameterError: unreadable file, TOML syntax error, or an invalid key (named).
    """
    path = Path(path) if path is not None else DEFAULT_PATH
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ParameterError(f"cannot read {path}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path} is not valid TOML: {exc}") from exc
    return parse_parameters(data)
