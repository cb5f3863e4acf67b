"""Exact distances between the arm's links and capsule obstacles, vectorised over configurations.

Used where the planner must prove a motion free (start/goal connections, shortcuts): the
clearance at a configuration plus a bound on how far any arm point moves certifies a whole
stretch of a joint-space segment.
"""

from __future__ import annotations

import numpy as np

from planner.arm import PlanarArm


def point_segment_distance(
    px: np.ndarray, py: np.ndarray, ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray
) -> np.ndarray:
    """Distance [m] from points P to segments AB; all arguments broadcast together."""
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    # A zero-length segment has a zero numerator too, so the floor on len2 gives t = 0 there.
    t = ((px - ax) * dx + (py - ay) * dy) / np.maximum(len2, 1e-300)
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    return np.hypot(px - (ax + t * dx), py - (ay + t * dy))


def _cross(ox, oy, ax, ay, bx, by):
    return (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)


def segment_segment_distance(
    ax: np.ndarray,
    ay: np.ndarray,
    bx: np.ndarray,
    by: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
) -> np.ndarray:
    """Distance [m] between segments AB and CD (0 where they cross); arguments broadcast."""
    dist = np.minimum(
        np.minimum(
            point_segment_distance(ax, ay, cx, cy, dx, dy),
            point_segment_distance(bx, by, cx, cy, dx, dy),
        ),
        np.minimum(
            point_segment_distance(cx, cy, ax, ay, bx, by),
            point_segment_distance(dx, dy, ax, ay, bx, by),
        ),
    )
    d1 = _cross(ax, ay, bx, by, cx, cy)
    d2 = _cross(ax, ay, bx, by, dx, dy)
    d3 = _cross(cx, cy, dx, dy, ax, ay)
    d4 = _cross(cx, cy, dx, dy, bx, by)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.where(crossing, 0.0, dist)


def segment_box_distance(
    ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray, length: float, half: float
) -> np.ndarray:
    """Distance [m] from segments AB to the box [0, length] x [-half, half] (0 if they meet)."""
    # End points to the box.
    qx = np.maximum(np.maximum(-ax, ax - length), 0.0)
    qy = np.maximum(np.abs(ay) - half, 0.0)
    da = np.hypot(qx, qy)
    qx = np.maximum(np.maximum(-bx, bx - length), 0.0)
    qy = np.maximum(np.abs(by) - half, 0.0)
    db = np.hypot(qx, qy)
    dist = np.minimum(da, db)
    for cx, cy in ((0.0, -half), (0.0, half), (length, -half), (length, half)):
        dist = np.minimum(dist, point_segment_distance(cx, cy, ax, ay, bx, by))
    # Liang-Barsky clip: does the segment pass through the box?
    ux, uy = bx - ax, by - ay
    t0 = np.zeros(np.broadcast(ax, bx).shape)
    t1 = np.ones_like(t0)
    ok = np.ones(t0.shape, dtype=bool)
    for u, lo, hi, start in ((ux, 0.0, length, ax), (uy, -half, half, ay)):
        moving = u != 0
        safe_u = np.where(moving, u, 1.0)
        ta = (lo - start) / safe_u
        tb = (hi - start) / safe_u
        tmin = np.minimum(ta, tb)
        tmax = np.maximum(ta, tb)
        t0 = np.where(moving, np.maximum(t0, tmin), t0)
        t1 = np.where(moving, np.minimum(t1, tmax), t1)
        ok &= np.where(moving, True, (start >= lo) & (start <= hi))
    meets = ok & (t0 <= t1)
    return np.where(meets, 0.0, dist)


def link_distances(
    arm: PlanarArm, a: np.ndarray, b: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distances from each link to each obstacle segment, ignoring obstacle radii.

    Args:
        arm: The planar arm.
        a, b: (M, 2) obstacle segment end points [m].
        q: (N, 2) configurations (theta1, theta2) [rad].

    Returns:
        upper: (N, M) distance [m] from the upper-arm stadium (negative inside it).
        forearm: (N, M) distance [m] from the forearm (rectangle + elbow disk; negative only
            inside the elbow disk).
    """
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    t1 = q[:, 0:1]
    phi = t1 + q[:, 1:2]
    ex, ey = arm.l1 * np.cos(t1), arm.l1 * np.sin(t1)
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    upper = segment_segment_distance(0.0, 0.0, ex, ey, ax, ay, bx, by) - arm.h1
    elbow_disk = point_segment_distance(ex, ey, ax, ay, bx, by) - arm.h2
    c, s = np.cos(phi), np.sin(phi)
    # Obstacle end points in the forearm frame (origin at the elbow, x along the forearm).
    lax = (ax - ex) * c + (ay - ey) * s
    lay = -(ax - ex) * s + (ay - ey) * c
    lbx = (bx - ex) * c + (by - ey) * s
    lby = -(bx - ex) * s + (by - ey) * c
    box = segment_box_distance(lax, lay, lbx, lby, arm.l2, arm.h2)
    return upper, np.minimum(elbow_disk, box)


def clearance(
    arm: PlanarArm, a: np.ndarray, b: np.ndarray, r: np.ndarray, q: np.ndarray, margin: float = 0.0
) -> np.ndarray:
    """Signed clearance [m] of configurations: min over obstacles of distance - radius - margin.

    A configuration collides where the result is <= 0; where it is > 0 it is the exact gap.

    Args:
        a, b: (M, 2) obstacle end points [m]; r: (M,) obstacle radii [m].
        q: (N, 2) configurations [rad].
        margin: Global clearance margin [m].

    Returns:
        (N,) clearance [m]; +inf when there are no obstacles.
    """
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    if len(a) == 0:
        return np.full(len(q), np.inf)
    upper, forearm = link_distances(arm, a, b, q)
    return np.min(np.minimum(upper, forearm) - r - margin, axis=1)
