"""Exact distances between the arm's links and capsule obstacles, vectorised over configurations.

Used where the planner must prove a motion free (start/goal connections, shortcuts): the
clearance at a configuration plus a bound on how far any arm point moves certifies a whole
stretch of a joint-space segment.
"""

from __future__ import annotations

import numpy as np

from planner.arm import PlanarArm


def point_segment_distance(
    px: np.ndarray | float,
    py: np.ndarray | float,
    ax: np.ndarray | float,
    ay: np.ndarray | float,
    bx: np.ndarray | float,
    by: np.ndarray | float,
) -> np.ndarray:
    """Distance [m] from points P to segments AB; all arguments broadcast together."""
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    # A zero-length segment has a zero numerator too, so the floor on len2 gives t = 0 there.
    t = ((px - ax) * dx + (py - ay) * dy) / np.maximum(len2, 1e-300)
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    return np.hypot(px - (ax + t * dx), py - (ay + t * dy))


def _cross(
    ox: np.ndarray | float,
    oy: np.ndarray | float,
    ax: np.ndarray | float,
    ay: np.ndarray | float,
    bx: np.ndarray | float,
    by: np.ndarray | float,
) -> np.ndarray | float:
    """z of (A - O) x (B - O): > 0 when O, A, B turn counter-clockwise."""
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
    corners = ((0.0, -half), (0.0, half), (length, -half), (length, half))
    for cx, cy in corners if half > 0 else corners[::2]:
        dist = np.minimum(dist, point_segment_distance(cx, cy, ax, ay, bx, by))
    # Liang-Barsky clip: does the segment pass through the box?
    ux, uy = bx - ax, by - ay
    t0 = np.zeros(np.broadcast(ax, bx).shape)
    t1 = np.ones_like(t0)
    ok = np.ones(t0.shape, dtype=bool)
    for u, lo, hi, start in ((ux, 0.0, length, ax), (uy, -half, half, ay)):
        moving = u != 0
        safe_u = np.where(moving, u, 1.0)
        # A nearly parallel segment (tiny u) gives +-inf here, which the clip handles correctly.
        with np.errstate(over="ignore"):
            ta = (lo - start) / safe_u
            tb = (hi - start) / safe_u
        tmin = np.minimum(ta, tb)
        tmax = np.maximum(ta, tb)
        t0 = np.where(moving, np.maximum(t0, tmin), t0)
        t1 = np.where(moving, np.minimum(t1, tmax), t1)
        ok &= np.where(moving, True, (start >= lo) & (start <= hi))
    meets = ok & (t0 <= t1)
    return np.where(meets, 0.0, dist)


def _stacked_box_distance(
    ax: np.ndarray,
    ay: np.ndarray,
    bx: np.ndarray,
    by: np.ndarray,
    length: np.ndarray,
    half: np.ndarray,
) -> np.ndarray:
    """Distance [m] from segments AB to boxes [0, length] x [-half, half] (0 where they meet).

    The same function as :func:`segment_box_distance`, for several boxes at once along a
    leading axis (``length`` and ``half`` broadcast against the end points, e.g. (2, 1, 1)
    for the two links) and with fewer array passes: overlap by the separating-axis test
    (the boxes' two axes and the segment's normal), else the nearest of the end points to the
    box and the box corners to the segment.
    """
    # Squared distances first, one square root at the end. End points to the box:
    ex = np.maximum(np.maximum(-ax, ax - length), 0.0)
    ey = np.maximum(np.abs(ay) - half, 0.0)
    d2 = ex * ex + ey * ey
    ex = np.maximum(np.maximum(-bx, bx - length), 0.0)
    ey = np.maximum(np.abs(by) - half, 0.0)
    d2 = np.minimum(d2, ex * ex + ey * ey)
    # The four corners to the segment.
    ux, uy = bx - ax, by - ay
    inv = 1.0 / np.maximum(ux * ux + uy * uy, 1e-300)
    for cx, cy in ((0.0, -half), (0.0, half), (length, -half), (length, half)):
        px, py = cx - ax, cy - ay
        t = np.minimum(np.maximum((px * ux + py * uy) * inv, 0.0), 1.0)
        ex, ey = px - t * ux, py - t * uy
        d2 = np.minimum(d2, ex * ex + ey * ey)
    dist = np.sqrt(d2)
    # Separating axes. x and y: the boxes' own; n = (-uy, ux): the segment's normal, along
    # which the box spans centre . n +- (|n_x| length / 2 + |n_y| half) and the segment is
    # the single value A . n. Touching counts as meeting (strict separation only).
    apart_x = (np.maximum(ax, bx) < 0.0) | (np.minimum(ax, bx) > length)
    apart_y = (np.maximum(ay, by) < -half) | (np.minimum(ay, by) > half)
    apart_n = np.abs(uy * (ax - 0.5 * length) - ux * ay) > np.abs(uy) * (0.5 * length) + np.abs(
        ux
    ) * half
    return np.where(apart_x | apart_y | apart_n, dist, 0.0)


def _link_distances(
    arm: PlanarArm, a: np.ndarray, b: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`link_distances` for (N, 2) configurations q, both links in one pass."""
    t1 = q[:, 0][None, :, None]  # (1, N, 1)
    c1, s1 = np.cos(t1), np.sin(t1)
    phi = np.concatenate([t1, t1 + q[:, 1][None, :, None]])  # (2, N, 1): link angles
    cp, sp = np.cos(phi), np.sin(phi)
    # Link origins: the shoulder and the elbow.
    ox = np.concatenate([np.zeros_like(t1), arm.l1 * c1])
    oy = np.concatenate([np.zeros_like(t1), arm.l1 * s1])
    pax, pay = a[:, 0] - ox, a[:, 1] - oy  # (2, N, M)
    pbx, pby = b[:, 0] - ox, b[:, 1] - oy
    fax, fay = pax * cp + pay * sp, pay * cp - pax * sp
    fbx, fby = pbx * cp + pby * sp, pby * cp - pbx * sp
    box = _stacked_box_distance(fax, fay, fbx, fby, _LENGTHS(arm), _HALVES(arm))
    elbow_disk = point_segment_distance(0.0, 0.0, pax[1], pay[1], pbx[1], pby[1]) - arm.h2
    return box[0] - arm.h1, np.minimum(elbow_disk, box[1])


def _LENGTHS(arm: PlanarArm) -> np.ndarray:  # noqa: N802
    return np.array([arm.l1, arm.l2]).reshape(2, 1, 1)


def _HALVES(arm: PlanarArm) -> np.ndarray:  # noqa: N802
    return np.array([0.0, arm.h2]).reshape(2, 1, 1)


def link_distances(
    arm: PlanarArm, a: np.ndarray, b: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distances from each link to each obstacle segment, ignoring obstacle radii.

    Each link is measured in its own frame, where it is an axis-aligned box from the pivot:
    the upper arm is the box [0, l1] x [0, 0] grown by w1/2, the forearm the box
    [0, l2] x [-w2/2, w2/2] plus the disk of radius w2/2 about the elbow.

    Args:
        arm: The planar arm.
        a, b: (M, 2) obstacle segment end points [m].
        q: (N, 2) configurations (theta1, theta2) [rad].

    Returns:
        upper: (N, M) distance [m] from the upper-arm stadium (negative inside it).
        forearm: (N, M) distance [m] from the forearm (negative only inside the elbow disk).
    """
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    return _link_distances(arm, np.asarray(a, dtype=float), np.asarray(b, dtype=float), q)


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
    upper, forearm = _link_distances(arm, a, b, q)
    return np.min(np.minimum(upper, forearm) - (r + margin), axis=1)
