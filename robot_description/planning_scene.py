"""The planning scene of one arm: its planar model and every obstacle the planner must avoid.

The obstacles are the other arms (:func:`robot_description.extraction.planar_scene`) and the
keep-out zones that meet the moving arm's height band over the motion
(:func:`robot_description.zones.planar_zone_obstacles`), all in the moving arm's planar C-space
frame at its start lift. This is the one place that builds them: the service plans with it,
the console maps and judges goals with it, and the tests check against it, so the console's
map cannot drift from what the service plans with.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from planner.arm import PlanarArm
from planner.obstacles import Obstacle
from robot_description.extraction import planar_scene_and_band
from robot_description.kinematics import cspace_frame
from robot_description.parameters import RobotParams
from robot_description.zones import Zone, planar_zone_obstacles

__all__ = ["PlanningScene", "planning_scene"]


@dataclass(frozen=True)
class PlanningScene:
    """The planner's input for one arm.

    Attributes:
        arm: The moving arm's PlanarArm (links grown to cover its wrist and end).
        obstacles: The other arms' obstacles, then the zones' [m, planar frame].
        start: (2,) the moving arm's (J2, J3) at the joint state [rad].
        band: (z_bottom, z_top) [m] of the moving arm in its planar frame, over the motion.
        to_planar: (4, 4) planar frame <- robot frame (inverse of ``cspace_frame`` at the
            start lift).
        n_arm_obstacles: How many of ``obstacles`` come from the other arms (the rest are
            zones').
    """

    arm: PlanarArm
    obstacles: tuple[Obstacle, ...]
    start: np.ndarray
    band: tuple[float, float]
    to_planar: np.ndarray
    n_arm_obstacles: int


def planning_scene(params: RobotParams, joint_state: Mapping[str, float], moving_arm: str,
                   zones: Sequence[Zone] = (),
                   goal: Mapping[str, float] | None = None) -> PlanningScene:
    """The planning scene of ``moving_arm`` at ``joint_state``.

    Args:
        params: The robot.
        joint_state: Every joint [m or rad] by full name.
        moving_arm: ``"left"``, ``"middle"`` or ``"right"``.
        zones: Keep-out zones (robot frame).
        goal: The goal's J1 [m] and J4-J6 [rad] by full name when the motion moves them: the
            band and the arm's model then cover the lift and wrist motion (None: held).

    Raises:
        The errors of :func:`robot_description.extraction.planar_scene`.
    """
    arm, arm_obstacles, start, band = planar_scene_and_band(params, joint_state, moving_arm,
                                                            goal=goal)
    lift = float(joint_state[f"{moving_arm}_j1_lift"])
    to_planar = np.linalg.inv(cspace_frame(params, moving_arm, lift))
    zone_obstacles = planar_zone_obstacles(zones, to_planar, band) if zones else ()
    return PlanningScene(arm=arm, obstacles=tuple(arm_obstacles) + tuple(zone_obstacles),
                         start=np.asarray(start, dtype=float), band=band,
                         to_planar=to_planar, n_arm_obstacles=len(arm_obstacles))
