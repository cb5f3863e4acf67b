"""CanopenOptions: the CANopen bridge's tolerances and timeouts (not properties of the drives)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class CanopenOptions:
    """Options of the CANopen bridge that are not properties of the drives.

    Attributes:
        start_tolerance: Largest gap between a trajectory's first sample and the current
            joint positions [m or rad].
        velocity_tolerance: Relative slack on the velocity limits when a trajectory is checked.
        acceleration_tolerance: Relative slack on the acceleration limits (execute() checks
            the commands the loop will send, from rest and back to rest).
        settle_timeout: Time after the trajectory's end for every joint to get within its
            in-position window before it is a fault [s].
        stop_margin: Extra time over the computed stopping time before a stop that has not
            come to rest is a fault [s].
        stop_accel_fraction: Fraction (0, 1] of each joint's acceleration limit the controlled
            stop decelerates with where the path allows (SimOptions' default, 0.5); the limit
            itself is the hard bound.
    """

    start_tolerance: float = 1e-3
    velocity_tolerance: float = 1e-6
    acceleration_tolerance: float = 1e-3
    settle_timeout: float = 1.0
    stop_margin: float = 1.0
    stop_accel_fraction: float = 0.5

    def __post_init__(self) -> None:
        for name in ("start_tolerance", "velocity_tolerance", "acceleration_tolerance",
                     "settle_timeout", "stop_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not 0 < self.stop_accel_fraction <= 1:
            raise ValueError(
                f"stop_accel_fraction must lie in (0, 1], got {self.stop_accel_fraction}")
