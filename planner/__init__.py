"""Planar C-space collision avoidance: analytic obstacle mapping, conservative grid, weighted A*.

Imports only numpy and scipy. Units: metres and radians throughout.
"""

from planner.arm import PlanarArm
from planner.cspace import colliding_theta2, forearm_intervals, upper_arm_intervals
from planner.errors import (
    GoalInCollision,
    InvalidInput,
    MandibleError,
    NoPath,
    PlannerError,
    PlanningFailed,
    StartInCollision,
)
from planner.footprint import SearchFootprint
from planner.grid import OccupancyGrid, build_grid
from planner.obstacles import Obstacle, PointObstacle, SegmentObstacle
from planner.planner import PlannerOptions, PlanResult, PlanTiming, plan

__all__ = [
    "GoalInCollision",
    "InvalidInput",
    "MandibleError",
    "NoPath",
    "Obstacle",
    "OccupancyGrid",
    "PlanResult",
    "PlanTiming",
    "PlanarArm",
    "PlannerError",
    "PlannerOptions",
    "PlanningFailed",
    "PointObstacle",
    "SearchFootprint",
    "SegmentObstacle",
    "StartInCollision",
    "build_grid",
    "colliding_theta2",
    "forearm_intervals",
    "plan",
    "upper_arm_intervals",
]
