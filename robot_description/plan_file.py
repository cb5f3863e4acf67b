"""The surgical plan file: target tool poses per procedure step and arm, in image coordinates.

A plan is a JSON document (schema below; validated with pydantic, every error names its
field). Its fiducials, measured in both the image (planning CT) frame and the robot frame, are
registered by robot_description.registration; the loader refuses a plan whose fiducial
registration error is above the caller's RegistrationLimits, and returns every target as a
(4, 4) pose [m] of the arm's ``"<arm>_tool"`` link in the robot frame.

JSON (units in the key names: millimetres, degrees)::

    {
      "format": "mandible-surgical-plan",
      "version": 1,
      "name": "...",
      "image_frame": "...",                       # optional free text, e.g. the CT series
      "fiducials": [
        {"name": "F1", "image_mm": [x, y, z], "robot_mm": [x, y, z]}, ...  # >= 3
      ],
      "steps": [                                  # >= 1, in procedure order, unique names
        {"name": "...", "description": "...",     # description optional
         "targets": {"<arm>": {"position_mm": [x, y, z], "rpy_deg": [roll, pitch, yaw]}}}
      ]
    }

A target is the pose of the arm's tool frame (tool point; its x axis is the tool axis) in the
image frame: ``position_mm`` its origin, ``rpy_deg`` its orientation as fixed-axis roll about
X, then pitch about Y, then yaw about Z, ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (the URDF
convention, as the service's pose goals). Arms are ``middle``, ``left``, ``right``; a step
names the arms it moves (at least one). Duplicate keys, unknown keys, NaN/Infinity and
non-numbers are errors.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, ValidationError

from robot_description.errors import PlanError, UnknownName
from robot_description.kinematics import IKCandidates, rpy_matrix, solve_ik_all
from robot_description.parameters import ARM_NAMES, RobotParams
from robot_description.registration import (
    MM,
    Registration,
    RegistrationLimits,
    register_fiducials,
)

PLAN_FORMAT = "mandible-surgical-plan"
PLAN_VERSION = 1

_Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
_Name = Annotated[str, Field(min_length=1)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class _Fiducial(_Model):
    name: _Name
    image_mm: _Vec3
    robot_mm: _Vec3


class _Target(_Model):
    position_mm: _Vec3
    rpy_deg: _Vec3


class _Step(_Model):
    name: _Name
    description: str = ""
    targets: Annotated[dict[_Name, _Target], Field(min_length=1)]


class _Plan(_Model):
    format: Literal["mandible-surgical-plan"]
    version: Literal[1]
    name: _Name
    image_frame: str = ""
    fiducials: list[_Fiducial]
    steps: Annotated[list[_Step], Field(min_length=1)]


@dataclass(frozen=True)
class FiducialPair:
    """One fiducial measured in both frames [m]."""

    name: str
    image_m: tuple[float, float, float]
    robot_m: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class PlanTarget:
    """One arm's target in one step.

    Attributes:
        arm: Arm name.
        pose: (4, 4) robot frame <- the arm's tool frame [m] (after registration; read-only).
        image_pose: (4, 4) the same target in the image frame [m], as planned (read-only).
    """

    arm: str
    pose: np.ndarray
    image_pose: np.ndarray


@dataclass(frozen=True)
class PlanStep:
    """One procedure step: its targets, in ARM_NAMES order."""

    name: str
    description: str
    targets: tuple[PlanTarget, ...]

    @property
    def arms(self) -> tuple[str, ...]:
        """The arms this step moves."""
        return tuple(t.arm for t in self.targets)

    def target(self, arm: str) -> PlanTarget:
        """The target of ``arm``; UnknownName when the step has none for it."""
        for t in self.targets:
            if t.arm == arm:
                return t
        raise UnknownName(f"step {self.name!r} has no target for arm {arm!r}; it has "
                          f"{self.arms}")


@dataclass(frozen=True, eq=False)
class SurgicalPlan:
    """A loaded, registered plan (SI units, robot frame)."""

    name: str
    image_frame: str
    fiducials: tuple[FiducialPair, ...]
    registration: Registration
    steps: tuple[PlanStep, ...]

    def step(self, name: str) -> PlanStep:
        """The step called ``name``; UnknownName listing the steps otherwise."""
        for s in self.steps:
            if s.name == name:
                return s
        raise UnknownName(f"plan {self.name!r} has no step {name!r}; steps: "
                          f"{tuple(s.name for s in self.steps)}")


def _loc(loc: Sequence[int | str]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(plan)"


def _vec3_m(v_mm: Sequence[float]) -> tuple[float, float, float]:
    """A validated 3-vector [mm] (a ``_Vec3``) in [m]."""
    x, y, z = v_mm
    return (x * MM, y * MM, z * MM)


def _pose_m(position_mm: Sequence[float], rpy_deg: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    roll, pitch, yaw = rpy_deg
    T[:3, :3] = rpy_matrix((math.radians(roll), math.radians(pitch), math.radians(yaw)))
    T[:3, 3] = np.asarray(position_mm, dtype=float) * MM
    return T


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def parse_plan(data: Mapping[str, Any], limits: RegistrationLimits | None = None) -> SurgicalPlan:
    """Validate a parsed plan document and register it.

    Args:
        data: The JSON document as Python objects.
        limits: When to refuse the registration (default RegistrationLimits()).

    Raises:
        PlanError: the document does not follow the schema (the message names the fields).
        RegistrationError: the fiducials cannot be registered or their error is too large.
    """
    try:
        plan = _Plan.model_validate(data)
    except ValidationError as exc:
        lines = [f"{_loc(e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise PlanError("invalid surgical plan: " + "; ".join(lines)) from None
    for k, s in enumerate(plan.steps):
        bad = sorted(set(s.targets) - set(ARM_NAMES))
        if bad:
            raise PlanError(f"invalid surgical plan: steps[{k}].targets: unknown arm(s) {bad}; "
                            f"valid: {ARM_NAMES}")
    names = [s.name for s in plan.steps]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PlanError(f"invalid surgical plan: steps: duplicate step names {dup}")
    fids = tuple(FiducialPair(f.name, _vec3_m(f.image_mm), _vec3_m(f.robot_mm))
                 for f in plan.fiducials)
    reg = register_fiducials([f.image_m for f in fids], [f.robot_m for f in fids],
                             [f.name for f in fids], limits)
    steps = []
    for s in plan.steps:
        targets = []
        for arm in ARM_NAMES:
            t = s.targets.get(arm)
            if t is None:
                continue
            image = _pose_m(t.position_mm, t.rpy_deg)
            targets.append(PlanTarget(arm, _read_only(reg.pose_to_robot(image)),
                                      _read_only(image)))
        steps.append(PlanStep(s.name, s.description, tuple(targets)))
    return SurgicalPlan(plan.name, plan.image_frame, fids, reg, tuple(steps))


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise PlanError(f"invalid surgical plan: duplicate key {k!r}")
        out[k] = v
    return out


def _no_constant(name: str) -> float:
    raise PlanError(f"invalid surgical plan: {name} is not a number")


def read_plan_json(text: str) -> dict[str, Any]:
    """Parse plan JSON text strictly (no duplicate keys, no NaN/Infinity); PlanError if bad."""
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicate_keys, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise PlanError(f"surgical plan is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise PlanError("invalid surgical plan: the document must be a JSON object")
    return data


def load_plan(path: str | Path, limits: RegistrationLimits | None = None) -> SurgicalPlan:
    """Read, validate and register the plan file at ``path`` (see the module for the schema).

    Raises:
        PlanError: unreadable file, invalid JSON, or a schema violation (named).
        RegistrationError: the fiducials are refused (message with the FRE and worst fiducial).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanError(f"cannot read surgical plan {p}: {exc}") from None
    return parse_plan(read_plan_json(text), limits)


def plan_ik(
    params: RobotParams,
    plan: SurgicalPlan,
    passive: Mapping[str, float] | None = None,
) -> dict[tuple[str, str], IKCandidates]:
    """Every IK candidate of every target: (step name, arm) -> kinematics.solve_ik_all.

    Args:
        passive: Passive joint values by full joint name [m or rad] (each arm takes its own;
            missing ones are 0).
    """
    out: dict[tuple[str, str], IKCandidates] = {}
    for step in plan.steps:
        for t in step.targets:
            own = {k: v for k, v in (passive or {}).items() if k.startswith(f"{t.arm}_")}
            out[(step.name, t.arm)] = solve_ik_all(params, t.arm, t.pose, own)
    return out
