"""The planar two-link model of a SCARA arm (the paper's Fig. 3)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.errors import InvalidInput


@dataclass(frozen=True)
class PlanarArm:
    """Planar two-link arm: shoulder at the origin, theta1 from +X (CCW), theta2 relative.

    Upper arm: every point within ``w1 / 2`` of the segment shoulder -> elbow (a stadium:
    rectangle ``l1 x w1`` with a semicircle at both ends). Forearm: rectangle ``l2 x w2`` from
    the elbow along the forearm direction, plus a semicircle of radius ``w2 / 2`` at the elbow
    end (a "D" shape). Lengths in metres, limits in radians.

    Attributes:
        l1: Upper-arm length, shoulder axis to elbow axis [m], > 0.
        w1: Upper-arm width [m], >= 0.
        l2: Forearm length from the elbow axis to its far end [m], > 0, and >= w2 / 2.
        w2: Forearm width [m], >= 0.
        limits: ((theta1_lo, theta1_hi), (theta2_lo, theta2_hi)) [rad], each inside [-pi, pi].
    """

    l1: float
    w1: float
    l2: float
    w2: float
    limits: tuple[tuple[float, float], tuple[float, float]] = (
        (-math.radians(170.0), math.radians(170.0)),
        (-math.radians(170.0), math.radians(170.0)),
    )

    def __post_init__(self) -> None:
        for name in ("l1", "w1", "l2", "w2"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InvalidInput(f"arm.{name} must be a finite number, got {value!r}")
        if self.l1 <= 0 or self.l2 <= 0:
            raise InvalidInput(f"arm lengths must be > 0, got l1={self.l1}, l2={self.l2}")
        if self.w1 < 0 or self.w2 < 0:
            raise InvalidInput(f"arm widths must be >= 0, got w1={self.w1}, w2={self.w2}")
        if self.l2 < self.w2 / 2:
            raise InvalidInput(f"forearm length l2={self.l2} must be >= w2/2={self.w2 / 2}")
        if len(self.limits) != 2 or any(len(pair) != 2 for pair in self.limits):
            raise InvalidInput("arm.limits must be ((lo1, hi1), (lo2, hi2))")
        for k, (lo, hi) in enumerate(self.limits, start=1):
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise InvalidInput(f"joint {k} limits must be finite, got [{lo}, {hi}]")
            if lo >= hi:
                raise InvalidInput(f"joint {k} limits reversed or empty: lo={lo} >= hi={hi}")
            if lo < -math.pi - 1e-12 or hi > math.pi + 1e-12:
                raise InvalidInput(
                    f"joint {k} limits [{math.degrees(lo):.3f}, {math.degrees(hi):.3f}] deg "
                    "must lie inside [-180, 180] deg"
                )

    @property
    def h1(self) -> float:
        """Upper-arm half-width w1 / 2 [m]."""
        return self.w1 / 2.0

    @property
    def h2(self) -> float:
        """Forearm half-width w2 / 2 [m]."""
        return self.w2 / 2.0

    @property
    def forearm_reach(self) -> float:
        """Largest distance of a forearm point from the elbow axis, sqrt(l2^2 + w2^2/4) [m]."""
        return math.hypot(self.l2, self.h2)

    @property
    def upper_arm_reach(self) -> float:
        """Largest distance of an upper-arm point from the shoulder axis, l1 + w1/2 [m]."""
        return self.l1 + self.h1

    @property
    def reach(self) -> float:
        """Largest distance of any arm point from the shoulder axis [m] (radius of O_max)."""
        return max(self.l1 + self.forearm_reach, self.upper_arm_reach)

    def within_limits(self, theta1: float, theta2: float, tol: float = 1e-12) -> bool:
        """True when (theta1, theta2) [rad] lies inside the joint limits (closed, +- tol)."""
        (lo1, hi1), (lo2, hi2) = self.limits
        return lo1 - tol <= theta1 <= hi1 + tol and lo2 - tol <= theta2 <= hi2 + tol
