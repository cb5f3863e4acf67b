"""Planar obstacles: points and line segments, each optionally thickened by a radius."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.errors import InvalidInput


def _finite_pair(name: str, value: Sequence[float]) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a pair of numbers [x, y], got {value!r}") from exc
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidInput(f"{name} must be finite, got [{x}, {y}]")
    return (x, y)


def _radius(value: float) -> float:
    r = float(value)
    if not math.isfinite(r) or r < 0:
        raise InvalidInput(f"obstacle radius must be finite and >= 0, got {value!r}")
    return r


@dataclass(frozen=True)
class PointObstacle:
    """A point (a disk when ``radius`` > 0) in the arm's plane.

    Attributes:
        p: (x, y) [m] in the arm frame (shoulder axis at the origin).
        radius: Thickness [m], >= 0.
        tag: Free label of what causes it (e.g. "left arm"), for display.
    """

    p: tuple[float, float]
    radius: float = 0.0
    tag: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "p", _finite_pair("point obstacle p", self.p))
        object.__setattr__(self, "radius", _radius(self.radius))


@dataclass(frozen=True)
class SegmentObstacle:
    """A line segment (a capsule when ``radius`` > 0) in the arm's plane.

    Attributes:
        a, b: End points (x, y) [m] in the arm frame.
        radius: Thickness [m], >= 0.
        tag: Free label of what causes it (e.g. "left arm"), for display.
    """

    a: tuple[float, float]
    b: tuple[float, float]
    radius: float = 0.0
    tag: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", _finite_pair("segment obstacle a", self.a))
        object.__setattr__(self, "b", _finite_pair("segment obstacle b", self.b))
        object.__setattr__(self, "radius", _radius(self.radius))


Obstacle = PointObstacle | SegmentObstacle


def obstacle_arrays(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pack obstacles as capsules (a point is a segment of zero length).

    Returns:
        a: (M, 2) first end points [m]; b: (M, 2) second end points [m]; r: (M,) radii [m].
    """
    m = len(obstacles)
    a = np.empty((m, 2))
    b = np.empty((m, 2))
    r = np.empty(m)
    for k, obs in enumerate(obstacles):
        if isinstance(obs, PointObstacle):
            a[k] = obs.p
            b[k] = obs.p
        elif isinstance(obs, SegmentObstacle):
            a[k] = obs.a
            b[k] = obs.b
        else:
            raise InvalidInput(f"unknown obstacle type {type(obs).__name__}")
        r[k] = obs.radius
    return a, b, r
