"""Scene files: the JSON contract of ``python -m planner plan`` (metres; degrees at the boundary).

```
{"arm": {"l1": 0.32, "w1": 0.07, "l2": 0.28, "w2": 0.06, "limits_deg": [[-170, 170], [-170, 170]]},
 "obstacles": [{"kind": "point", "p": [0.35, 0.10], "radius": 0.0},
               {"kind": "segment", "a": [0.20, 0.30], "b": [0.40, 0.10], "radius": 0.01}],
 "clearance": 0.0, "resolution_deg": 1.0, "weight": 0.7,
 "start_deg": [0.0, 0.0], "goal_deg": [-32.13, 130.18]}
```
radius, clearance, resolution_deg and weight are optional with those defaults.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.arm import PlanarArm
from planner.errors import InvalidInput
from planner.obstacles import Obstacle, PointObstacle, SegmentObstacle
from planner.planner import PlannerOptions


@dataclass(frozen=True)
class Scene:
    """A parsed, validated planning problem (SI units inside).

    Attributes:
        arm: The planar arm. obstacles: Its obstacles. options: Planner settings.
        start, goal: (2,) configurations [rad], inside the joint limits.
        start_deg, goal_deg: The same as given in the file [deg], echoed exactly.
    """

    arm: PlanarArm
    obstacles: tuple[Obstacle, ...]
    options: PlannerOptions
    start: np.ndarray
    goal: np.ndarray
    start_deg: tuple[float, float]
    goal_deg: tuple[float, float]


def _number(value: Any, where: str) -> float:
    # bool is an int in Python; a scene that says `true` for a length is malformed.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInput(f"{where} must be a number, got {json.dumps(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise InvalidInput(f"{where} must be finite, got {value}")
    return x


def _pair(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise InvalidInput(f"{where} must be a list of two numbers, got {json.dumps(value)}")
    return (_number(value[0], f"{where}[0]"), _number(value[1], f"{where}[1]"))


def _object(value: Any, where: str, required: set[str], optional: set[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise InvalidInput(f"{where} must be an object, got {json.dumps(value)[:60]}")
    missing = sorted(required - value.keys())
    if missing:
        raise InvalidInput(f"{where} is missing {', '.join(missing)}")
    unknown = sorted(value.keys() - required - optional)
    if unknown:
        raise InvalidInput(f"{where} has unknown field(s) {', '.join(unknown)}")
    return value


def _obstacle(value: Any, k: int) -> Obstacle:
    where = f"obstacles[{k}]"
    if not isinstance(value, dict):
        raise InvalidInput(f"{where} must be an object")
    kind = value.get("kind")
    if kind == "point":
        obj = _object(value, where, {"kind", "p"}, {"radius", "tag"})
        radius = _number(obj.get("radius", 0.0), f"{where}.radius")
        if radius < 0:
            raise InvalidInput(f"{where}.radius must be >= 0, got {radius}")
        return PointObstacle(_pair(obj["p"], f"{where}.p"), radius, str(obj.get("tag", "")))
    if kind == "segment":
        obj = _object(value, where, {"kind", "a", "b"}, {"radius", "tag"})
        radius = _number(obj.get("radius", 0.0), f"{where}.radius")
        if radius < 0:
            raise InvalidInput(f"{where}.radius must be >= 0, got {radius}")
        return SegmentObstacle(
            _pair(obj["a"], f"{where}.a"), _pair(obj["b"], f"{where}.b"), radius,
            str(obj.get("tag", "")),
        )
    raise InvalidInput(f"{where}.kind must be 'point' or 'segment', got {json.dumps(kind)}")


def _reject_constant(token: str) -> float:
    raise InvalidInput(f"scene contains {token}, which is not a finite number")


def parse_scene(text: str) -> Scene:
    """Parse and validate a scene from JSON text.

    Raises:
        InvalidInput: with one line naming the offending field.
    """
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"scene is not valid JSON: {exc.msg} at line {exc.lineno}") from exc
    return scene_from_dict(data)


def scene_from_dict(data: Any) -> Scene:
    """Validate a decoded scene object; see the module docstring for the fields."""
    top = _object(
        data, "scene", {"arm", "obstacles", "start_deg", "goal_deg"},
        {"clearance", "resolution_deg", "weight"},
    )
    arm_obj = _object(top["arm"], "arm", {"l1", "w1", "l2", "w2", "limits_deg"}, set())
    dims = {k: _number(arm_obj[k], f"arm.{k}") for k in ("l1", "w1", "l2", "w2")}
    for k, v in dims.items():
        if v < 0 or (k in ("l1", "l2") and v == 0):
            raise InvalidInput(f"arm.{k} must be {'> 0' if k in ('l1', 'l2') else '>= 0'}, got {v}")
    limits_deg = arm_obj["limits_deg"]
    if not isinstance(limits_deg, list) or len(limits_deg) != 2:
        raise InvalidInput("arm.limits_deg must be [[lo1, hi1], [lo2, hi2]]")
    (lo1, hi1), (lo2, hi2) = (_pair(pair, f"arm.limits_deg[{k}]")
                              for k, pair in enumerate(limits_deg))
    limits = ((math.radians(lo1), math.radians(hi1)), (math.radians(lo2), math.radians(hi2)))
    arm = PlanarArm(l1=dims["l1"], w1=dims["w1"], l2=dims["l2"], w2=dims["w2"], limits=limits)
    if not isinstance(top["obstacles"], list):
        raise InvalidInput("obstacles must be a list")
    obstacles = tuple(_obstacle(o, k) for k, o in enumerate(top["obstacles"]))
    clearance = _number(top.get("clearance", 0.0), "clearance")
    resolution_deg = _number(top.get("resolution_deg", 1.0), "resolution_deg")
    weight = _number(top.get("weight", 0.7), "weight")
    if resolution_deg <= 0:
        raise InvalidInput(f"resolution_deg must be > 0, got {resolution_deg}")
    if clearance < 0:
        raise InvalidInput(f"clearance must be >= 0 m, got {clearance}")
    if not 0.5 <= weight <= 0.9:
        raise InvalidInput(f"weight must be in [0.5, 0.9], got {weight}")
    options = PlannerOptions(math.radians(resolution_deg), weight, clearance)
    configs: list[np.ndarray] = []
    given: list[tuple[float, float]] = []
    for name in ("start_deg", "goal_deg"):
        q_deg = _pair(top[name], name)
        if not arm.within_limits(math.radians(q_deg[0]), math.radians(q_deg[1])):
            raise InvalidInput(
                f"{name} [{q_deg[0]}, {q_deg[1]}] is outside the joint limits {limits_deg}"
            )
        configs.append(np.radians(q_deg))
        given.append(q_deg)
    return Scene(arm, obstacles, options, configs[0], configs[1], given[0], given[1])
