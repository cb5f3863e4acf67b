"""Analytic C-space obstacles of the planar arm: exact colliding angle intervals.

The upper arm collides on a set of theta1 that does not depend on theta2 (the paper's second
case: for theta1 in [theta_1lc, theta_1uc] every theta2 in [-pi, pi] is blocked, eqs. 16-18).
For any other theta1 the forearm collides on a set of theta2 bounded by the critical collision
angles theta_2lc / theta_2uc (eqs. 1-3 and 7-21), computed in closed form by
:func:`planner.sweep.swept_arcs`. Points and segments of any position and orientation are
handled by the same formula (the paper's polar rotation, eqs. 4-6, and rotation by theta_OH,
Fig. 10, are built in: the formula works from the foot of the perpendicular onto the line).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planner.arm import PlanarArm
from planner.intervals import FULL, wrapped_union
from planner.obstacles import Obstacle, obstacle_arrays
from planner.sweep import SweptArcs, swept_arcs


def _arcs_to_intervals(arcs: SweptArcs, offset: float = 0.0) -> np.ndarray:
    """Union of the arcs of many obstacles, shifted by -offset, as intervals in [-pi, pi]."""
    if np.any(arcs.full):
        return FULL.copy()
    act = arcs.active
    lo = np.concatenate([arcs.upper_lo[act], arcs.lower_lo[act]]) - offset
    hi = np.concatenate([arcs.upper_hi[act], arcs.lower_hi[act]]) - offset
    return wrapped_union(lo, hi)


def upper_arm_arcs(
    arm: PlanarArm, obstacles: Sequence[Obstacle], clearance: float = 0.0
) -> SweptArcs:
    """Swept arcs of theta1 [rad] at which the upper arm (a stadium) meets each obstacle.

    Returns:
        SweptArcs with arrays of shape (M,), one entry per obstacle.
    """
    a, b, r = obstacle_arrays(obstacles)
    return swept_arcs(a, b, arm.l1, 0.0, arm.h1 + r + clearance)


def upper_arm_intervals(
    arm: PlanarArm, obstacles: Sequence[Obstacle], clearance: float = 0.0
) -> np.ndarray:
    """theta1 values [rad] at which the upper arm collides, whatever theta2 is.

    Args:
        arm: The planar arm.
        obstacles: Points and segments in the arm frame.
        clearance: Extra margin added to every obstacle radius [m].

    Returns:
        (k, 2) sorted disjoint closed intervals inside [-pi, pi] (not clipped to the limits).
    """
    if not obstacles:
        return np.empty((0, 2))
    return _arcs_to_intervals(upper_arm_arcs(arm, obstacles, clearance))


def elbow(arm: PlanarArm, theta1: np.ndarray | float) -> np.ndarray:
    """Elbow axis position(s) [m], shape (..., 2), for theta1 of shape (...) [rad]."""
    t = np.asarray(theta1, dtype=float)
    return np.stack([arm.l1 * np.cos(t), arm.l1 * np.sin(t)], axis=-1)


def forearm_arcs(
    arm: PlanarArm,
    obstacles: Sequence[Obstacle],
    theta1: np.ndarray | float,
    inflation: np.ndarray | float = 0.0,
) -> SweptArcs:
    """Swept arcs of the forearm angle phi = theta1 + theta2 [rad] for each (theta1, obstacle).

    Args:
        theta1: (N,) or scalar upper-arm angles [rad].
        inflation: Margin added to every obstacle radius [m]: scalar or broadcastable to (N, M).

    Returns:
        SweptArcs with arrays of shape (N, M) (or (M,) for a scalar theta1).
    """
    a, b, r = obstacle_arrays(obstacles)
    e = elbow(arm, theta1)[..., None, :]
    return swept_arcs(a - e, b - e, arm.l2, arm.h2, r + inflation)


def forearm_intervals(
    arm: PlanarArm, obstacles: Sequence[Obstacle], theta1: float, clearance: float = 0.0
) -> np.ndarray:
    """theta2 values [rad] at which the forearm collides for this theta1 [rad].

    Returns:
        (k, 2) sorted disjoint closed intervals inside [-pi, pi] (not clipped to the limits).
    """
    if not obstacles:
        return np.empty((0, 2))
    arcs = forearm_arcs(arm, obstacles, float(theta1), clearance)
    return _arcs_to_intervals(arcs, offset=float(theta1))


def colliding_theta2(
    arm: PlanarArm, obstacles: Sequence[Obstacle], theta1: float, clearance: float = 0.0
) -> np.ndarray:
    """theta2 values [rad] at which the arm collides for this theta1 [rad] (either link).

    Returns:
        [[-pi, pi]] when the upper arm collides at theta1, else :func:`forearm_intervals`.
    """
    upper = upper_arm_intervals(arm, obstacles, clearance)
    t = math.remainder(float(theta1), 2.0 * math.pi)
    if np.any((upper[:, 0] <= t) & (t <= upper[:, 1])):
        return FULL.copy()
    return forearm_intervals(arm, obstacles, theta1, clearance)
