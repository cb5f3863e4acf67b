"""Brute-force workspace geometry oracle for the planar two-link arm (independent of planner/).

Everything here works in the WORKSPACE: for one configuration (theta1, theta2) it places the arm's
solid pieces in the plane and measures exact Euclidean distances to the obstacles with elementary
closed-form primitives (clamped projections, orientation tests, vertex/edge enumeration). No
critical-angle formulas and no sampling are used, so it is an independent check of the analytic
C-space intervals.

Units: lengths in metres [m], angles in radians [rad].

Signed distances: besides the plain Euclidean distance (0 when the sets touch or overlap) the
oracle offers a *signed* distance that is negative inside: ``-depth`` where depth is how far the
obstacle reaches into the arm piece (for zero-width links: how robustly the segments cross).
Tests need it to tell "deep inside" from "barely touching" when the collision threshold
(radius + clearance) is 0. Its sign is exact; inside, its size is a lower bound.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from planner.arm import PlanarArm
from planner.obstacles import PointObstacle, SegmentObstacle

Vec = tuple[float, float]
Obstacle = PointObstacle | SegmentObstacle


# --------------------------------------------------------------------------- vector helpers


def _sub(p: Vec, q: Vec) -> Vec:
    """p - q [m]."""
    return (p[0] - q[0], p[1] - q[1])


def _dot(p: Vec, q: Vec) -> float:
    """Dot product [m^2]."""
    return p[0] * q[0] + p[1] * q[1]


def _cross(p: Vec, q: Vec) -> float:
    """z-component of the 2-D cross product p x q [m^2]."""
    return p[0] * q[1] - p[1] * q[0]


def _norm(p: Vec) -> float:
    """Euclidean length [m]."""
    return math.hypot(p[0], p[1])


def _lerp(a: Vec, b: Vec, lam: float) -> Vec:
    """a + lam * (b - a)."""
    return (a[0] + lam * (b[0] - a[0]), a[1] + lam * (b[1] - a[1]))


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


# --------------------------------------------------------------------------- point / segment


def point_point_distance(p: Vec, q: Vec) -> float:
    """Distance between two points [m]."""
    return _norm(_sub(p, q))


def point_segment_distance(p: Vec, a: Vec, b: Vec) -> float:
    """Distance [m] from point p to the closed segment a-b (a == b allowed: a point).

    Projects p onto the supporting line, clamps the parameter to [0, 1], measures to that point.
    """
    ab = _sub(b, a)
    length2 = _dot(ab, ab)
    if length2 == 0.0:
        return point_point_distance(p, a)
    lam = _clamp(_dot(_sub(p, a), ab) / length2, 0.0, 1.0)
    return point_point_distance(p, _lerp(a, b, lam))


def orientation(a: Vec, b: Vec, c: Vec) -> float:
    """Twice the signed area of triangle a, b, c [m^2]: > 0 CCW, < 0 CW, 0 collinear."""
    return _cross(_sub(b, a), _sub(c, a))


def _on_segment_if_collinear(p: Vec, a: Vec, b: Vec) -> bool:
    """For p collinear with a-b: True when p lies inside the bounding box of a-b."""
    return min(a[0], b[0]) <= p[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])


def segments_intersect(a: Vec, b: Vec, c: Vec, d: Vec) -> bool:
    """True when closed segments a-b and c-d share at least one point (touching counts).

    Classic orientation test: proper crossing when each segment's end points lie strictly on
    opposite sides of the other; otherwise a collinear end point lying on the other segment.
    Degenerate (zero-length) segments are handled by the collinear branch.
    """
    o1 = orientation(a, b, c)
    o2 = orientation(a, b, d)
    o3 = orientation(c, d, a)
    o4 = orientation(c, d, b)
    if ((o1 > 0 and o2 < 0) or (o1 < 0 and o2 > 0)) and (
        (o3 > 0 and o4 < 0) or (o3 < 0 and o4 > 0)
    ):
        return True
    if o1 == 0 and _on_segment_if_collinear(c, a, b):
        return True
    if o2 == 0 and _on_segment_if_collinear(d, a, b):
        return True
    if o3 == 0 and _on_segment_if_collinear(a, c, d):
        return True
    if o4 == 0 and _on_segment_if_collinear(b, c, d):
        return True
    # Two zero-length or collinear-overlap cases are covered above; anything else is disjoint.
    return False


def segment_segment_distance(a: Vec, b: Vec, c: Vec, d: Vec) -> float:
    """Distance [m] between closed segments a-b and c-d; 0 when they intersect.

    For disjoint segments the minimum is attained at an end point of one of them, so it is the
    smallest of the four end-point-to-segment distances.
    """
    if segments_intersect(a, b, c, d):
        return 0.0
    return min(
        point_segment_distance(a, c, d),
        point_segment_distance(b, c, d),
        point_segment_distance(c, a, b),
        point_segment_distance(d, a, b),
    )


# --------------------------------------------------------------------------- rectangles


@dataclass(frozen=True)
class Rectangle:
    """Closed rectangle {origin + s*u + t*n : 0 <= s <= length, |t| <= half_width}.

    Attributes:
        origin: Middle of the short side at s = 0 [m].
        angle: Direction of u = (cos angle, sin angle) [rad]; n is u turned +90 deg.
        length: Extent along u [m], >= 0.
        half_width: Half of the extent along n [m], >= 0 (0: a segment).
    """

    origin: Vec
    angle: float
    length: float
    half_width: float

    @property
    def u(self) -> Vec:
        """Unit vector along the length."""
        return (math.cos(self.angle), math.sin(self.angle))

    @property
    def n(self) -> Vec:
        """Unit normal (u rotated +90 deg)."""
        return (-math.sin(self.angle), math.cos(self.angle))

    def local(self, p: Vec) -> Vec:
        """World point -> (s, t) rectangle coordinates [m]."""
        v = _sub(p, self.origin)
        return (_dot(v, self.u), _dot(v, self.n))

    def corners(self) -> list[Vec]:
        """The four corners, in order around the boundary [m]."""
        (ox, oy), (ux, uy), (nx, ny) = self.origin, self.u, self.n
        h, ell = self.half_width, self.length
        return [
            (ox - h * nx, oy - h * ny),
            (ox + ell * ux - h * nx, oy + ell * uy - h * ny),
            (ox + ell * ux + h * nx, oy + ell * uy + h * ny),
            (ox + h * nx, oy + h * ny),
        ]

    def edges(self) -> list[tuple[Vec, Vec]]:
        """The four boundary edges as (start, end) pairs."""
        c = self.corners()
        return [(c[k], c[(k + 1) % 4]) for k in range(4)]


def point_in_rectangle(p: Vec, rect: Rectangle) -> bool:
    """True when p lies in the closed rectangle (boundary included)."""
    s, t = rect.local(p)
    return 0.0 <= s <= rect.length and abs(t) <= rect.half_width


def point_rectangle_distance(p: Vec, rect: Rectangle) -> float:
    """Distance [m] from p to the closed rectangle; 0 inside.

    In rectangle coordinates the excess outside each slab is measured separately and combined
    with Pythagoras (the classic axis-aligned box distance).
    """
    s, t = rect.local(p)
    ds = max(-s, 0.0, s - rect.length)
    dt = max(abs(t) - rect.half_width, 0.0)
    return math.hypot(ds, dt)


def segment_rectangle_distance(a: Vec, b: Vec, rect: Rectangle) -> float:
    """Distance [m] between segment a-b and the closed rectangle; 0 when they intersect.

    Intersecting: an end point inside, or the segment crossing an edge. Otherwise (two disjoint
    convex sets) the minimum is between a vertex of one and the boundary of the other.
    """
    if point_in_rectangle(a, rect) or point_in_rectangle(b, rect):
        return 0.0
    edges = rect.edges()
    if any(segments_intersect(a, b, p, q) for p, q in edges):
        return 0.0
    best = min(point_rectangle_distance(a, rect), point_rectangle_distance(b, rect))
    for corner in rect.corners():
        best = min(best, point_segment_distance(corner, a, b))
    return best


def rectangle_depth(p: Vec, rect: Rectangle) -> float:
    """Depth [m] of p inside the rectangle: distance to the boundary (negative outside a slab).

    It is min(s, length - s, h - t, h + t), exact inside the rectangle.
    """
    s, t = rect.local(p)
    return min(s, rect.length - s, rect.half_width - t, rect.half_width + t)


def segment_rectangle_max_depth(a: Vec, b: Vec, rect: Rectangle) -> float:
    """Largest rectangle_depth [m] over the points of segment a-b.

    Along the segment each of the four slab terms is linear in the parameter lam in [0, 1], so
    the minimum of them is concave piecewise linear: its maximum is at lam = 0, lam = 1 or where
    two terms are equal. All those candidates are enumerated.
    """
    (sa, ta), (sb, tb) = rect.local(a), rect.local(b)
    h, ell = rect.half_width, rect.length
    # Each term as (value at lam=0, slope in lam).
    terms = [(sa, sb - sa), (ell - sa, sa - sb), (h - ta, ta - tb), (h + ta, tb - ta)]
    candidates = [0.0, 1.0]
    for i in range(4):
        for j in range(i + 1, 4):
            (vi, ki), (vj, kj) = terms[i], terms[j]
            if ki != kj:
                lam = (vj - vi) / (ki - kj)
                if 0.0 <= lam <= 1.0:
                    candidates.append(lam)
    return max(min(v + k * lam for v, k in terms) for lam in candidates)


# --------------------------------------------------------------------------- signed distances


def crossing_robustness(a: Vec, b: Vec, c: Vec, d: Vec) -> float:
    """How robustly segments a-b and c-d cross [m]; 0 unless they cross properly.

    For a proper crossing it is half the smallest end-point-to-other-segment distance: moving
    every point of both segments by less than that cannot undo the crossing (it can only end
    when an end point passes over the other segment). Gives zero-width links a penetration
    measure where depth is identically 0.
    """
    o1, o2 = orientation(a, b, c), orientation(a, b, d)
    o3, o4 = orientation(c, d, a), orientation(c, d, b)
    if not (o1 * o2 < 0.0 and o3 * o4 < 0.0):
        return 0.0
    return 0.5 * min(
        point_segment_distance(a, c, d),
        point_segment_distance(b, c, d),
        point_segment_distance(c, a, b),
        point_segment_distance(d, a, b),
    )


def signed_capsule_distance(a: Vec, b: Vec, p: Vec, q: Vec, half_width: float) -> float:
    """Signed distance [m] from segment a-b to the capsule of radius half_width around p-q.

    Capsule = all points within half_width of p-q; the distance to it is the spine distance
    minus half_width. Inside, the value is -max(penetration depth, crossing robustness of the
    spine), a lower bound on how far the configuration is from the collision boundary.
    """
    gap = segment_segment_distance(a, b, p, q) - half_width
    if gap > 0.0:
        return gap
    return min(gap, -crossing_robustness(a, b, p, q))


def signed_disk_distance(a: Vec, b: Vec, centre: Vec, radius: float) -> float:
    """Signed distance [m] from segment a-b to the closed disk (negative inside)."""
    return point_segment_distance(centre, a, b) - radius


def signed_rectangle_distance(a: Vec, b: Vec, rect: Rectangle) -> float:
    """Signed distance [m] from segment a-b to the rectangle.

    > 0: the distance. Otherwise -max(max depth, crossing robustness against the centre line),
    which stays informative for a zero-width rectangle.
    """
    d = segment_rectangle_distance(a, b, rect)
    if d > 0.0:
        return d
    (ox, oy), (ux, uy) = rect.origin, rect.u
    tip = (ox + rect.length * ux, oy + rect.length * uy)
    depth = segment_rectangle_max_depth(a, b, rect)
    return -max(0.0, depth, crossing_robustness(a, b, rect.origin, tip))


# --------------------------------------------------------------------------- the arm


def obstacle_segment(obstacle: Obstacle) -> tuple[Vec, Vec]:
    """An obstacle's core as a segment (a point is a zero-length segment) [m]."""
    if isinstance(obstacle, PointObstacle):
        return (obstacle.p, obstacle.p)
    return (obstacle.a, obstacle.b)


def elbow(arm: PlanarArm, theta1: float) -> Vec:
    """Elbow axis position E = l1 * (cos theta1, sin theta1) [m]."""
    return (arm.l1 * math.cos(theta1), arm.l1 * math.sin(theta1))


def forearm_rectangle(arm: PlanarArm, theta1: float, theta2: float) -> Rectangle:
    """The forearm's rectangle part at (theta1, theta2): from E along phi = theta1 + theta2."""
    return Rectangle(elbow(arm, theta1), theta1 + theta2, arm.l2, arm.w2 / 2.0)


def upper_arm_signed_distance(arm: PlanarArm, obstacle: Obstacle, theta1: float) -> float:
    """Signed distance [m] from the obstacle core (radius ignored) to the upper-arm stadium."""
    a, b = obstacle_segment(obstacle)
    return signed_capsule_distance(a, b, (0.0, 0.0), elbow(arm, theta1), arm.w1 / 2.0)


def forearm_signed_distance(
    arm: PlanarArm, obstacle: Obstacle, theta1: float, theta2: float
) -> float:
    """Signed distance [m] from the obstacle core to the forearm (rectangle U elbow disk).

    Positive values are the exact distance to the union; negative values are minus the larger
    of the two pieces' penetration depths (a lower bound of the union's depth, sign exact).
    """
    a, b = obstacle_segment(obstacle)
    rect = forearm_rectangle(arm, theta1, theta2)
    d_rect = signed_rectangle_distance(a, b, rect)
    d_disk = signed_disk_distance(a, b, rect.origin, arm.w2 / 2.0)
    return min(d_rect, d_disk)


def arm_obstacle_distance(
    arm: PlanarArm, obstacle: Obstacle, theta1: float, theta2: float
) -> tuple[float, float]:
    """Euclidean distances [m] (upper_dist, forearm_dist) from the obstacle core to each piece.

    0 when the obstacle's point/segment touches or enters the piece. The obstacle radius is NOT
    subtracted: compare against radius + clearance.
    """
    upper = max(0.0, upper_arm_signed_distance(arm, obstacle, theta1))
    fore = max(0.0, forearm_signed_distance(arm, obstacle, theta1, theta2))
    return (upper, fore)


def upper_arm_margin(
    arm: PlanarArm, obstacles: Iterable[Obstacle], theta1: float, clearance: float = 0.0
) -> float:
    """min over obstacles of (signed upper-arm distance - radius - clearance) [m]; <= 0 collides."""
    return min(
        (upper_arm_signed_distance(arm, ob, theta1) - ob.radius - clearance for ob in obstacles),
        default=math.inf,
    )


def forearm_margin(
    arm: PlanarArm,
    obstacles: Iterable[Obstacle],
    theta1: float,
    theta2: float,
    clearance: float = 0.0,
) -> float:
    """min over obstacles of (signed forearm distance - radius - clearance) [m]; <= 0 collides."""
    return min(
        (
            forearm_signed_distance(arm, ob, theta1, theta2) - ob.radius - clearance
            for ob in obstacles
        ),
        default=math.inf,
    )


def collides(
    arm: PlanarArm,
    obstacles: Sequence[Obstacle],
    theta1: float,
    theta2: float,
    clearance: float = 0.0,
) -> bool:
    """True when some obstacle is within radius + clearance [m] of the upper arm or forearm."""
    for ob in obstacles:
        upper, fore = arm_obstacle_distance(arm, ob, theta1, theta2)
        if min(upper, fore) <= ob.radius + clearance:
            return True
    return False
