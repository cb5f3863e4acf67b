"""Certified, adaptive 3D check of a joint-space polyline of one arm's six active joints.

``RobotCollisionChecker.check_trajectory`` tests the samples it is given and nothing in between.
This module certifies the *continuous* motion along straight segments in the arm's active joints
(J1 lift [m], J2 shoulder, J3 elbow, J4 wrist yaw, J5 wrist pitch, J6 wrist roll [rad]), all of
which may move together; everything else (the other arms, the moving arm's passive joints, the
environment objects) is held still. A (J2, J3) path is the special case with J1 and J4-J6 held.

Motion groups. A link's group is the last *moving* joint between the arm's base and the link
(0: none, the link is static); a joint whose column is constant along the whole path is held,
and its links join the group above it (held joints fix the links' shapes relative to that
group's frame). Two links move relative to each other exactly when some joint between them
moves, i.e. when their groups differ. J2 and J3 always count as moving.

Displacement bound. Let the moving joints be ``m_1 < m_2 < ...`` in chain order, ``o_m`` the
origin of joint m's child frame (on joint m's axis for a revolute joint: the child turns about
its own origin; fixed in the links of the group above m, so constant relative to them) and
``u_m`` its axis. Along a straight step ``dq`` the velocity of any point p is
``sum_k J_k(p) dq_k/dt`` with ``|J_k(p)| = dist(p, axis_k)`` for a revolute joint k carrying p
and ``|J_k(p)| = 1`` for the prismatic J1 (every point it carries moves by |dq1|). So with
``R_k`` an upper bound on ``dist(p, axis_k)`` over every point p carried by k that holds for
*every* value of the joints after k, every carried point moves by at most::

    B(dq) = sum_k R_k |dq_k|                                            [m]

(path length, hence also straight-line displacement). R_k is derived from the last moving joint
backwards, with the triangle inequality through the downstream origins (no assumption that the
axes are parallel: J5 is horizontal). For joint m with next moving joint n:

* ``D_m`` = max |p - o_m| over the points m carries: the points of m's own group directly
  (constant), the rest through ``|p - o_m| <= |o_n - o_m| + |p - o_n| <= |o_n - o_m| + D_n``;
* ``R_m`` = max of ``dist(p, axis_m)`` over m's own group directly, and for the points n carries
  ``dist(p, axis_m) <= dist(o_n, axis_m) + |p - o_n| <= dist(o_n, axis_m) + D_n`` (distance to
  a line is 1-Lipschitz); when axis n is parallel to axis m, also
  ``dist(p, axis_m) <= dist(axis_n, axis_m) + dist(p, axis_n) <= dist(o_n, axis_m) + R_n``
  (in the plane normal to both), and the smaller of the two bounds is used.

``|o_n - o_m|``, ``dist(o_n, axis_m)`` and the own-group distances are constant while the joints
move (rigid bodies), and ``D_n``, ``R_n`` hold for every value of the joints after n by
induction, so R_m holds for every value of the joints after m. Each radius gets a relative
1e-9 and an absolute ``RADIUS_EPS_M`` of margin. For a (J2, J3) path (vertical parallel axes)
this is ``r3`` = the largest distance of a J3-carried vertex from the J3 axis and
``r2 = max(upper-arm vertices' distance, dist(axis2, axis3) + r3)``: the former bound exactly.
The links' parts are convex hulls of their vertices (fcl ``Convex``), so the vertex maximum is
the maximum over the solid. The same bound holds for the moving arm's links relative to one
another (a link of group b relative to one of group a < b moves only through the joints between
them, by at most the sum of their terms), and the static links (other arms, the moving arm's
static links, the environment) do not move.

Certification. The distance between two solids changes by at most the largest displacement of
their points, so if ``d`` is the smallest distance over the pairs whose distance can change (the
moving links against the other arms, the checked same-arm pairs whose links move relative to each
other, the moving links against the environment) at a sample, every pose up to a step with
``B < d`` is collision-free. The check steps by ``B = safety * d`` (0.9: fcl's GJK distances are
exact up to its 1e-6 m tolerance, the floor below keeps 10 % of d above that), capped by
``max_step_rad`` per joint (read as metres for J1) and by the segment end, and fails when a
sample collides (``d <= 0``; all distances here are fcl's *unsigned* ones, -1 for intersecting
parts: see :func:`_min_distance`), when ``d`` falls below ``min_distance_m`` (0.05 mm: the steps
would shrink towards zero at a grazing contact and the float error of fcl would matter), or
after ``max_samples`` samples. Pairs whose distance is constant along the path (both links
static, or both in the same motion group) are checked once, at the start, on the checker's
per-link managers; like the sampled check they fail only on contact.

Exact touching counts as contact: e.g. with all arms at the same lift, the middle forearm's
bottom face lies in the plane of the left wrist housing's top face, so where their footprints
overlap the distance is exactly 0 and the path is refused.

Reported minimum. The smallest sampled distance is attained by a real pose, so it is an upper
bound on the true minimum over the path; between two samples ``i, i+1`` of a segment the true
distance is at least ``max(d_i - k (t - t_i), d_{i+1} - k (t_{i+1} - t))`` (``k`` the bound per
unit segment parameter), whose minimum is a certified lower bound. After a certified pass the
intervals whose lower bound lies more than ``min_tol_m`` below the sampled minimum are bisected
until none does, so the reported minimum (sampled) and its certified lower bound are within
``min_tol_m`` of each other and of the true minimum (for each of: robot pairs, cross-arm pairs,
environment).

Not thread-safe (the fcl managers hold the last checked pose): use it under the same lock as its
``RobotCollisionChecker``.
"""

from __future__ import annotations

import itertools
import math
import weakref
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import fcl
import numpy as np
import trimesh
from trimesh.collision import CollisionManager

from robot_description.collision import EnvironmentReport, LinkPair, RobotCollisionChecker
from robot_description.errors import InvalidPose, UnknownName
from robot_description.kinematics import forward_kinematics, joint_transform, rotation_about
from robot_description.part_distance import PairTable, PartSet, part_set_from_managers
from robot_description.structure import JointSpec, arm_joints

RADIUS_EPS_M = 1e-6
"""Absolute margin added to both radii [m] (float rounding of the vertex transforms)."""

_PARALLEL_TOL = 1e-9
"""Largest |u_m x u_n| for two joint axes to count as parallel (the tighter radius applies)."""

_STATIC = 0
"""Motion group of a link no moving joint carries (groups 1..6: the last moving joint)."""


@dataclass(frozen=True)
class MotionBound:
    """Displacement bound of the links an arm's moving joints carry (module docstring).

    Attributes:
        r2: Largest distance of any point carried by J2 from the J2 axis [m] (``radii[1]``).
        r3: Largest distance of any point carried by J3 from the J3 axis [m] (``radii[2]``).
        j2_axis, j3_axis: Unit axis directions in the robot frame (3,).
        axis_distance: Distance between the J2 axis and the J3 joint origin [m] (the distance
            of the two axes: they are parallel for these arms).
        radii: (6,) R_k of the active joints J1..J6: 1 for the prismatic J1 [m/m], the radius
            [m] of a revolute one; 0 for a joint the path holds (it contributes nothing). Empty
            for a bound made by hand with r2 and r3 only.
    """

    r2: float
    r3: float
    j2_axis: tuple[float, float, float]
    j3_axis: tuple[float, float, float]
    axis_distance: float
    radii: tuple[float, ...] = ()

    def displacement(self, dq2: float, dq3: float) -> float:
        """Upper bound [m] on any J2-carried point's motion for a straight step (dq2, dq3) [rad]."""
        return self.r2 * abs(dq2) + self.r3 * abs(dq3)

    def displacement_joints(self, dq: np.ndarray) -> float:
        """Upper bound [m] on any carried point's motion for a straight step ``dq`` (6,) of
        the active joints [m, rad]: ``sum_k R_k |dq_k|``.

        Raises:
            InvalidPose: ``dq`` is not (6,), or moves a joint whose radius is 0 (held).
        """
        d = np.abs(np.asarray(dq, dtype=float))
        if d.shape != (len(self.radii),) or len(self.radii) == 0:
            raise InvalidPose(f"dq must have shape ({len(self.radii)},), got {d.shape}")
        r = np.asarray(self.radii)
        if np.any((r == 0.0) & (d > 0.0)):
            raise InvalidPose("the step moves a joint this bound holds fixed")
        return float(r @ d)


@dataclass(frozen=True)
class PathSample:
    """One checked pose along the path.

    Attributes:
        segment: Index of the path segment (path[segment] -> path[segment + 1]).
        t: Segment parameter in [0, 1].
        q: (J2, J3) [rad].
        s: (J2, J3) arc length from the path start, sqrt(dq2^2 + dq3^2) summed [rad].
        d_robot: Smallest distance of the varying robot pairs (cross-arm and same-arm) [m];
            this and the other distances are -1 when two parts intersect (unsigned query).
        robot_pair: The pair realising it.
        d_cross: Smallest distance between the moving arm and the other arms [m].
        cross_pair: The pair realising it.
        d_env: Smallest distance between the moving links and the environment [m] (inf: none).
        env_pair: (link, object) realising it.
        joints: (6,) the arm's active joints J1..J6 at this sample [m, rad].
    """

    segment: int
    t: float
    q: tuple[float, float]
    s: float
    d_robot: float
    robot_pair: LinkPair
    d_cross: float
    cross_pair: LinkPair
    d_env: float
    env_pair: tuple[str, str]
    joints: tuple[float, ...]

    @property
    def d(self) -> float:
        """The distance that limits the next step [m]."""
        return min(self.d_robot, self.d_env)


@dataclass(frozen=True)
class PathCheckReport:
    """Result of :meth:`PathChecker.check_path`.

    The robot fields follow ``collision.TrajectoryReport`` (``in_collision``,
    ``first_collision_index``, ``first_collision_pairs``, ``min_distance``, ``closest_pair``,
    ``min_cross_arm_distance``); :meth:`environment_report` gives the environment part as a
    ``collision.EnvironmentReport``. Sample indices refer to ``samples`` (path order).

    Attributes:
        certified: True when the whole continuous path is collision-free (robot and environment).
        reason: Why not: ``""`` (certified), ``"collision"`` (a sample in contact),
            ``"too_close"`` (a varying distance below ``min_distance_m``), ``"budget"`` (more
            than ``max_samples`` samples were needed).
        failure_in_environment: The failure is against an environment object (else the robot).
        n_samples: Poses checked (the start counts once).
        max_step_rad: Largest per-joint step between two consecutive samples [rad; m for J1].
        min_distance: Smallest sampled distance over every checked robot pair [m] (constant
            pairs included); an attained value, so >= the true minimum; -1 when the failure is
            an intersection (unsigned distances: no penetration depth).
        min_distance_bound: Certified lower bound on the robot pairs' distance over the path [m]
            (only meaningful when certified).
        closest_pair: The pair realising ``min_distance``.
        min_distance_index, min_distance_s: Its sample and arc position [rad] (0 for a constant
            pair).
        min_cross_arm_distance, min_cross_arm_bound, cross_arm_pair, min_cross_arm_index: The
            same for pairs of links of different arms [m].
        env_min_distance, env_min_bound, env_closest_pair, env_min_index: The same for the
            moving links against the environment [m] (inf without objects).
        first_collision_index: Sample of the failure (None when certified, or for ``"budget"``:
            the last sample).
        first_collision_s, first_collision_q: Its arc position [rad] and (J2, J3) [rad].
        first_collision_pairs: Pairs in contact there, or the closest pair for ``"too_close"``.
        bound: The displacement bound used.
        samples: Every checked pose, in path order.
    """

    certified: bool
    reason: str
    failure_in_environment: bool
    n_samples: int
    max_step_rad: float
    min_distance: float
    min_distance_bound: float
    closest_pair: LinkPair
    min_distance_index: int
    min_distance_s: float
    min_cross_arm_distance: float
    min_cross_arm_bound: float
    cross_arm_pair: LinkPair
    min_cross_arm_index: int
    env_min_distance: float
    env_min_bound: float
    env_closest_pair: tuple[str, str]
    env_min_index: int
    first_collision_index: int | None
    first_collision_s: float | None
    first_collision_q: tuple[float, float] | None
    first_collision_pairs: tuple[tuple[str, str], ...]
    bound: MotionBound
    samples: tuple[PathSample, ...] = field(repr=False)

    @property
    def in_collision(self) -> bool:
        """True when the path is not certified because of the robot (as TrajectoryReport)."""
        return not self.certified and not self.failure_in_environment

    def environment_report(self) -> EnvironmentReport:
        """The environment part in the shape ``check_environment`` returns."""
        bad = not self.certified and self.failure_in_environment
        return EnvironmentReport(
            self.n_samples, self.first_collision_index if bad else None,
            self.first_collision_pairs if bad else (), self.env_min_distance,
            self.env_min_index, self.env_closest_pair)


def _pair(a: str, b: str) -> LinkPair:
    return (a, b) if a <= b else (b, a)


def _min_distance(m1: CollisionManager, m2: CollisionManager) -> tuple[float, tuple[str, str]]:
    """Smallest unsigned distance [m] between the objects of two managers, and their names
    (first from ``m1``); -1 when two objects intersect.

    Unsigned on purpose: certification needs only "d > floor", and fcl's signed distance runs
    EPA on touching convex pairs, which can throw a C++ logic_error (abort of the process, seen
    with libccd at exact-touch poses); GJK alone does not. Uses trimesh's fcl handles (the same
    query as ``CollisionManager.min_distance_other`` without ``enable_signed_distance``).
    """
    data = fcl.DistanceData(fcl.DistanceRequest(enable_signed_distance=False))
    m1._manager.distance(m2._manager, data, fcl.defaultDistanceCallback)
    r = data.result
    names = (m1._extract_name(r.o1), m2._extract_name(r.o2))
    if names[0] is None:  # fcl may hand the pair back in the other order
        names = (m1._extract_name(r.o2), m2._extract_name(r.o1))
    return float(r.min_distance), names  # type: ignore[return-value]


def _rotation(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """(4, 4) rotation about a unit axis through the origin [rad] (kinematics' Rodrigues)."""
    M = np.eye(4)
    M[:3, :3] = rotation_about(axis, angle)
    return M


def _axis(frames: Mapping[str, np.ndarray], j: JointSpec) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of revolute joint ``j``'s axis in the robot frame, shapes (3,)."""
    T = frames[j.child]  # the child frame turns about its own origin along ``axis``
    u = T[:3, :3] @ np.asarray(j.axis, dtype=float)
    return T[:3, 3].copy(), u / np.linalg.norm(u)


def _axis_distances(points: np.ndarray, c: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(N,) distances [m] of points (N, 3) from the line through c along unit u."""
    v = points - c
    return np.linalg.norm(v - np.outer(v @ u, u), axis=1)


@dataclass
class _Layout:
    """Which links move, and the pair tables for one set of moving joints (internal).

    Attributes:
        moving_joints: The joints (1..6, chain index) that move, J2 and J3 always included.
        group: Effective motion group of each of the arm's links: the last moving joint
            between the arm's base and the link (0: none, the link is static).
        moving: The links of a group > 0.
        constant: The checked link pairs whose distance the path does not change.
        partners: Same-arm checked pairs whose distance changes: lower-group link -> the
            higher-group links it is checked against.
        link_parts: Per moving link, its parts' indices in the PathChecker's PartSet.
        rows, ball_link: The moving links' covering balls, and for each its moving link.
        cross: Table of (moving part, part of another arm) pairs.
        same: Table of (higher-group part, lower-group part) pairs of the partner links.
        const: Table of the part pairs of ``constant``; ``const_cross``: its cross-arm ones.
        const_links: Link pair of each row of ``const``.
    """

    moving_joints: tuple[int, ...]
    group: dict[str, int]
    moving: tuple[str, ...]
    constant: tuple[LinkPair, ...]
    partners: dict[str, tuple[str, ...]]
    link_parts: list[np.ndarray]
    rows: np.ndarray
    ball_link: np.ndarray
    cross: PairTable
    same: PairTable
    const: PairTable
    const_cross: PairTable
    const_links: list[LinkPair]


class PathChecker:
    """Certified check of joint-space paths of one arm, on the geometry of ``checker``.

    Builds its own fcl managers from the checker's convex parts (the very meshes whose distances
    it measures and whose vertices give the radii), so that one sample only moves the moving
    arm's parts; one set of managers per set of moving joints (cached). Use
    :func:`path_checker` to get a cached instance.

    Args:
        checker: The robot's collision checker (its allowed pairs decide what is checked; its
            environment objects, ``set_environment``, are read at every check).
        arm: The moving arm.

    Raises:
        UnknownName: an unknown arm.
    """

    def __init__(self, checker: RobotCollisionChecker, arm: str) -> None:
        self.checker = checker
        self.arm = arm
        arm_params = checker.params.arm(arm)  # raises UnknownName
        joints = arm_joints(arm_params)
        by_name = {j.name: j for j in joints}
        self.joint_names: tuple[str, ...] = tuple(
            j.name for j in arm_params.joints if not j.passive)
        """The six active joints in chain order (the columns of a (N, 6) path)."""
        self._active: tuple[JointSpec, ...] = tuple(by_name[n] for n in self.joint_names)
        for a, b in itertools.pairwise(self._active):
            if a.child != b.parent:  # the per-sample chain composes them directly
                raise InvalidPose(f"{arm}: active joints {a.name}, {b.name} are not adjacent")
        if any(j.kind == "prismatic" for j in self._active[1:]):
            raise InvalidPose(f"{arm}: only the first active joint may be prismatic")
        self._j2: JointSpec = by_name[f"{arm}_j2_shoulder"]
        self._j3: JointSpec = by_name[f"{arm}_j3_elbow"]
        children: dict[str, list[str]] = {}
        for j in joints:
            children.setdefault(j.parent, []).append(j.child)

        def carried(root: str) -> set[str]:
            out, todo = set(), [root]
            while todo:
                link = todo.pop()
                out.add(link)
                todo += children.get(link, [])
            return out

        # Package-internal: the checker's own convex parts ("<link>#<k>" -> mesh), so that the
        # distances and the radii come from one and the same geometry.
        self._all_parts: dict[str, list[tuple[str, trimesh.Trimesh]]] = checker._parts
        self._own = [lk for lk in checker.links if lk.startswith(f"{arm}_")]
        # Raw group of a link: the chain index (1..6) of the last active joint above it.
        self._raw: dict[str, int] = {}
        for lk in self._own:
            self._raw[lk] = max((k for k, j in enumerate(self._active, start=1)
                                 if lk in carried(j.child)), default=0)
        self._others = [lk for lk in checker.links if not lk.startswith(f"{arm}_")]
        self._link_of = {name: lk for lk, ps in self._all_parts.items() for name, _ in ps}
        # Own fcl objects of every part (sharing the checker's geometry), covering balls and
        # the branch-and-bound distance search (robot_description.part_distance).
        self._ps = part_set_from_managers(self._all_parts, checker._link_mgr)
        self._parts_of = {lk: np.array([self._ps.index[n] for n, _ in ps], dtype=int)
                          for lk, ps in self._all_parts.items()}
        self._env_key: object = None  # the checker's environment manager the set below is of
        self._env_ps: PartSet | None = None
        self._env_tables: dict[tuple[int, ...], PairTable] = {}
        self._origins = [joint_transform(j, 0.0) for j in self._active]  # (4, 4) at q = 0
        self._layouts: dict[tuple[int, ...], _Layout] = {}
        self._lay = self._layout(())
        # The J2/J3-only layout, as attributes (its pairs are those of a (J2, J3) path).
        self.group: dict[str, int] = self._lay.group
        self.moving: tuple[str, ...] = self._lay.moving
        self._constant: tuple[LinkPair, ...] = self._lay.constant
        self._partners = self._lay.partners

    def _manager(self, links: list[str] | tuple[str, ...]) -> CollisionManager:
        m = CollisionManager()
        for lk in links:
            for name, mesh in self._all_parts[lk]:
                m.add_object(name, mesh)
        return m

    def _layout(self, extra: tuple[int, ...]) -> _Layout:
        """The (cached) layout for J2, J3 and the joints ``extra`` (chain indices) moving."""
        key = tuple(sorted({2, 3, *extra}))
        if key in self._layouts:
            return self._layouts[key]
        group = {lk: max((m for m in key if m <= self._raw[lk]), default=0) for lk in self._own}
        moving = tuple(lk for lk in self._own if group[lk] != _STATIC)
        # Same-arm checked pairs whose distance changes: links in different motion groups.
        partners: dict[str, list[str]] = {}
        constant: list[LinkPair] = []
        for a, b in self.checker.same_arm_checked:
            if not a.startswith(f"{self.arm}_") or group[a] == group[b]:
                constant.append((a, b))
                continue
            lo, hi = (a, b) if group[a] < group[b] else (b, a)
            partners.setdefault(lo, []).append(hi)
        # Cross-arm pairs between static links never change either: between the other arms,
        # and the moving arm's static links against the other arms.
        others = self._others
        constant += [_pair(a, b) for i, a in enumerate(others) for b in others[i + 1:]
                     if a.split("_", 1)[0] != b.split("_", 1)[0]]
        constant += [_pair(a, b) for a in self._own if group[a] == _STATIC for b in others]
        constant = sorted(constant)
        ps, parts_of = self._ps, self._parts_of

        def part_pairs(links_a: list[str], links_b: list[str]) -> list[tuple[int, int]]:
            return [(i, j) for la in links_a for lb in links_b
                    for i in parts_of[la].tolist() for j in parts_of[lb].tolist()]

        link_parts = [parts_of[lk] for lk in moving]
        rows = np.concatenate([ps.balls[i] for lp in link_parts for i in lp.tolist()])
        ball_link = np.concatenate([np.full(len(ps.balls[i]), k, dtype=int)
                                    for k, lp in enumerate(link_parts) for i in lp.tolist()])
        cross = ps.table(part_pairs(list(moving), list(others)))
        same = ps.table([pq for lo, his in sorted(partners.items())
                         for pq in part_pairs(sorted(his), [lo])])
        const_rows = [(pq, (a, b)) for a, b in constant for pq in part_pairs([a], [b])]
        const = ps.table([pq for pq, _ in const_rows])
        const_cross = ps.table([pq for pq, (a, b) in const_rows
                                if a.split("_", 1)[0] != b.split("_", 1)[0]])
        lay = _Layout(key, group, moving, tuple(constant),
                      {lo: tuple(sorted(his)) for lo, his in partners.items()},
                      link_parts, rows, ball_link, cross, same, const, const_cross,
                      [lp for _, lp in const_rows])
        self._layouts[key] = lay
        return lay

    # -- geometry -------------------------------------------------------------------------------
    def motion_bound(self, state: Mapping[str, float],
                     moving: tuple[str, ...] = ()) -> MotionBound:
        """The displacement bound for the held joints of ``state`` (see the module docstring).

        Args:
            state: Joint values [m or rad] (those of the moving joints fix nothing: the radii
                hold for every value of the joints that move).
            moving: Full names of the arm's active joints that move besides J2 and J3 (J1,
                J4-J6); the radii of J2 and J3 grow when a wrist joint moves too.

        Raises:
            UnknownName: a name in ``moving`` that is not an active joint of the arm.
        """
        for n in moving:
            if n not in self.joint_names:
                raise UnknownName(f"{n!r} is not an active joint of the {self.arm} arm; valid: "
                                  f"{self.joint_names}")
        extra = tuple(self.joint_names.index(n) + 1 for n in moving)
        frames = forward_kinematics(self.checker.params, state)
        return self._bound(frames, self._layout(extra))

    def _bound(self, frames: Mapping[str, np.ndarray], lay: _Layout) -> MotionBound:
        """Radii R_k of the moving joints (module docstring, "Displacement bound")."""
        radii = [0.0] * len(self._active)
        reach: dict[int, float] = {}  # D_m: largest |p - o_m| over the points J_m carries
        nxt: int | None = None
        for m in reversed(lay.moving_joints):
            j = self._active[m - 1]
            T = frames[j.child]
            o = T[:3, 3]
            pts = [np.asarray(mesh.vertices) @ frames[lk][:3, :3].T + frames[lk][:3, 3]
                   for lk in lay.moving if lay.group[lk] == m for _, mesh in self._all_parts[lk]]
            v = np.vstack(pts) if pts else np.zeros((0, 3))
            rho = float(np.linalg.norm(v - o, axis=1).max()) if len(v) else 0.0
            own = 0.0
            if j.kind == "revolute":
                c, u = _axis(frames, j)
                own = float(_axis_distances(v, c, u).max()) if len(v) else 0.0
            if nxt is not None:
                jn = self._active[nxt - 1]
                cn, un = _axis(frames, jn)  # o_n: on J_n's axis, fixed in J_m's rigid group
                rho = max(rho, float(np.linalg.norm(cn - o)) + reach[nxt])
                if j.kind == "revolute":
                    off = float(_axis_distances(cn[None, :], c, u)[0])
                    cand = off + reach[nxt]
                    if np.linalg.norm(np.cross(u, un)) <= _PARALLEL_TOL:
                        cand = min(cand, off + radii[nxt - 1])  # parallel: through the axis
                    own = max(own, cand)
            reach[m] = rho * (1 + 1e-9) + RADIUS_EPS_M
            radii[m - 1] = 1.0 if j.kind == "prismatic" else own * (1 + 1e-9) + RADIUS_EPS_M
            nxt = m
        c2, u2 = _axis(frames, self._j2)
        c3, u3 = _axis(frames, self._j3)
        axis_dist = float(_axis_distances(c3[None, :], c2, u2)[0])
        a2 = (float(u2[0]), float(u2[1]), float(u2[2]))
        a3 = (float(u3[0]), float(u3[1]), float(u3[2]))
        return MotionBound(radii[1], radii[2], a2, a3, axis_dist, tuple(radii))

    # -- one sample -----------------------------------------------------------------------------
    def _prepare(self, state: Mapping[str, float], lay: _Layout
                 ) -> tuple[dict[str, np.ndarray], MotionBound]:
        """Pose every part at ``state`` (the static ones stay there for the whole path); the
        moving links relative to their raw group's frame (the child of the last active joint
        above them)."""
        frames = forward_kinematics(self.checker.params, state)
        for lk, idx in self._parts_of.items():
            self._ps.pose(idx, frames[lk])
        chain = [frames[self._active[0].parent]] + [frames[j.child] for j in self._active]
        rel = {lk: np.linalg.inv(chain[self._raw[lk]]) @ frames[lk] for lk in lay.moving}
        self._root = chain[0]
        self._rel_stack = np.stack([rel[lk] for lk in lay.moving])
        self._raw_idx = [self._raw[lk] for lk in lay.moving]
        return rel, self._bound(frames, lay)

    def _env_table(self, env: CollisionManager | None, lay: _Layout) -> PairTable | None:
        """The (moving part, environment object) table of ``lay``, for the checker's current
        environment (rebuilt when ``set_environment`` replaced it)."""
        if env is None:
            return None
        if self._env_key is not env:
            meshes = self.checker._env_meshes  # package-internal: the objects' meshes
            objs = env._objs  # trimesh's fcl handles (the geometry is shared)
            self._env_ps = PartSet([(n, n, objs[n]["geom"], np.asarray(m.vertices))
                                    for n, m in meshes.items()])
            self._env_key, self._env_tables = env, {}
        if lay.moving_joints not in self._env_tables:
            assert self._env_ps is not None
            self._env_tables[lay.moving_joints] = self._ps.table(
                [(i, j) for lk in lay.moving for i in self._parts_of[lk].tolist()
                 for j in range(len(self._env_ps))], self._env_ps)
        return self._env_tables[lay.moving_joints]

    def _sample(self, rel: Mapping[str, np.ndarray], q: np.ndarray, lay: _Layout,
                env: CollisionManager | None) -> tuple[float, LinkPair, float, LinkPair, float,
                                                       tuple[str, str]]:
        """Distances [m] at the six active joints ``q`` (6,) [m, rad]: (robot, pair, cross-arm,
        pair, environment, pair)."""
        # joint_transform(j, q) = origin @ motion(axis, q); the origins are precomputed.
        chain = [self._root]
        for j, org, v in zip(self._active, self._origins, q, strict=True):
            if j.kind == "revolute":
                M = _rotation(j.axis, float(v))
            else:
                M = np.eye(4)
                M[:3, 3] = np.asarray(j.axis, dtype=float) * float(v)
            chain.append(chain[-1] @ org @ M)
        Ts = np.stack([chain[r] for r in self._raw_idx]) @ self._rel_stack
        ps = self._ps
        ps.pose_links(lay.link_parts, lay.rows, lay.ball_link, Ts)
        cross, p = ps.min_distance(lay.cross)
        link = ps.link
        cross_pair = (_pair(link[lay.cross.a[p]], link[lay.cross.b[p]]) if p >= 0
                      else ("", ""))
        robot, robot_pair = cross, cross_pair
        d, p = ps.min_distance(lay.same, best=cross)
        if p >= 0:
            robot, robot_pair = d, _pair(link[lay.same.a[p]], link[lay.same.b[p]])
        d_env, env_pair = math.inf, ("", "")
        table = self._env_table(env, lay)
        if table is not None and len(table):
            assert self._env_ps is not None
            d, p = ps.min_distance(table, other=self._env_ps)
            if p >= 0:
                d_env, env_pair = d, (link[table.a[p]], self._env_ps.names[table.b[p]])
        return robot, robot_pair, cross, cross_pair, d_env, env_pair

    # -- the path -------------------------------------------------------------------------------
    def _full_path(self, state: Mapping[str, float], path: np.ndarray) -> np.ndarray:
        """(N, 6) active-joint waypoints [m, rad] of an (N, 6) or (N, 2) (J2, J3) ``path``.

        Raises:
            InvalidPose: a path of another shape, empty or not finite, a held joint missing or
                not finite.
            UnknownName: a joint of ``state`` the robot does not have.
        """
        q = np.asarray(path, dtype=float)
        n = len(self.joint_names)
        if (q.ndim != 2 or q.shape[1] not in (2, n) or len(q) < 1
                or not np.all(np.isfinite(q))):
            raise InvalidPose(f"path must be a finite (N >= 1, 2) or (N >= 1, {n}) array, "
                              f"got shape {q.shape}")
        for name in state:
            if name not in self.checker._joint_set:
                raise UnknownName(f"unknown joint {name!r}")
        if q.shape[1] == n:
            return q
        held = np.array([float(state.get(j, 0.0)) for j in self.joint_names])
        if not np.all(np.isfinite(held)):
            raise InvalidPose(f"held joints of the {self.arm} arm must be finite, got {held}")
        full = np.tile(held, (len(q), 1))
        full[:, 1:3] = q
        return full

    def check_path(
        self,
        state: Mapping[str, float],
        path: np.ndarray,
        max_step_rad: float = 0.05,
        safety: float = 0.9,
        min_distance_m: float = 5e-5,
        min_tol_m: float | None = 5e-4,
        max_samples: int = 20000,
    ) -> PathCheckReport:
        """Certify the straight joint-space segments through the rows of ``path``.

        Args:
            state: Full joint state [m or rad]; its values hold every joint the path does not
                give (the other arms, the passive joints, and for an (N, 2) path the arm's J1
                and J4-J6).
            path: (N, 6) waypoints of the arm's active joints (J1 [m], J2-J6 [rad], the order
                of ``joint_names``), or (N, 2) waypoints (J2, J3) [rad] with J1 and J4-J6 held
                at ``state``; N >= 1.
            max_step_rad: Largest per-joint step between two samples [rad; for J1 read as m].
            safety: Fraction (0, 1) of the sampled distance a step may use up.
            min_distance_m: Below this varying distance [m] the path is not certified.
            min_tol_m: Refine until the reported minima are within this of their certified
                lower bounds [m] (None: no refinement).
            max_samples: Sample budget: a path that needs more to be certified is not (reason
                ``"budget"``); the refinement of the minima stops at it (still certified).

        Raises:
            InvalidPose: a bad path or option, a NaN joint value.
            UnknownName: a joint the robot does not have.
        """
        q = self._full_path(state, path)
        for name, v, ok in (("max_step_rad", max_step_rad, max_step_rad > 0),
                            ("safety", safety, 0 < safety < 1),
                            ("min_distance_m", min_distance_m, min_distance_m > 0),
                            ("max_samples", max_samples, max_samples >= 1)):
            if not (math.isfinite(v) and ok):
                raise InvalidPose(f"{name} out of range: {v!r}")
        # Exactly constant columns are held: their joints join the group above them.
        extra = tuple(k + 1 for k in range(q.shape[1]) if np.any(q[:, k] != q[0, k]))
        lay = self._layout(extra)
        start = {**state, **{n: float(v) for n, v in zip(self.joint_names, q[0], strict=True)}}
        rel, bound = self._prepare(start, lay)
        env = self.checker._env  # the checker's environment objects (set_environment)
        self._rel, self._env, self._start, self._cur = rel, env, start, lay
        # Constant pairs: once, at the start pose; they fail only on contact (as the sampled
        # check). The smallest of them, the smallest cross-arm one and every touching one, by
        # the branch and bound of part_distance (unsigned: see _min_distance).
        ps = self._ps
        const_min, row = ps.min_distance(lay.const)
        const_pair = lay.const_links[row] if row >= 0 else ("", "")
        cc = lay.const_cross
        cross_const_min, row = ps.min_distance(cc)
        cross_const_pair = (_pair(ps.link[cc.a[row]], ps.link[cc.b[row]]) if row >= 0
                            else ("", ""))
        touch: dict[LinkPair, float] = {}
        for row, v in ps.touching(lay.const):
            lp = lay.const_links[row]
            touch[lp] = min(v, touch.get(lp, math.inf))

        seg_len = np.linalg.norm(np.diff(q[:, 1:3], axis=0), axis=1)  # (J2, J3) arc [rad]
        s0 = np.concatenate([[0.0], np.cumsum(seg_len)])

        def sample(i: int, t: float) -> PathSample:
            a, b = q[i], q[i + 1] if i + 1 < len(q) else q[i]
            p = a + (b - a) * t
            vals = self._sample(rel, p, lay, env)
            s = float(s0[i] + (seg_len[i] * t if i < len(seg_len) else 0.0))
            return PathSample(i, t, (float(p[1]), float(p[2])), s, *vals,
                              joints=tuple(float(x) for x in p))

        samples = [sample(0, 0.0)]
        # A sample's worst problem: (reason, in_env) or None.
        touching = sorted(touch.items())

        def problem(x: PathSample) -> tuple[str, bool] | None:
            if x.d_robot <= 0.0 or x.d_env <= 0.0:
                return "collision", x.d_robot > 0.0
            if x.d < min_distance_m:
                return "too_close", x.d_env < x.d_robot
            return None

        failure: tuple[str, bool, int] | None = None
        if touching:
            failure = ("collision", False, 0)
        elif (pr := problem(samples[0])) is not None:
            failure = (*pr, 0)
        ks = [bound.displacement_joints(q[i + 1] - q[i]) for i in range(len(q) - 1)]
        spans = [float(np.max(np.abs(q[i + 1] - q[i]))) for i in range(len(q) - 1)]
        i = 0
        while failure is None and i < len(q) - 1:
            k, span = ks[i], spans[i]
            if span == 0.0:  # a repeated waypoint: nothing moves
                i += 1
                continue
            t = 0.0
            while t < 1.0:
                d = samples[-1].d
                # h = min(1 - t, max_step / span, safety d / k), dividing only where the cap
                # binds (a segment of a few ulp would overflow the quotients).
                h = 1.0 - t
                if span * h > max_step_rad:
                    h = max_step_rad / span
                if k * h > safety * d:
                    h = safety * d / k
                # Land exactly on the segment end rather than leave a sliver.
                t = 1.0 if t + h >= 1.0 - 1e-12 else t + h
                samples.append(sample(i, t))
                if (pr := problem(samples[-1])) is not None:
                    failure = (*pr, len(samples) - 1)
                    break
                if len(samples) >= max_samples and not (i == len(q) - 2 and t == 1.0):
                    failure = ("budget", False, len(samples) - 1)
                    break
            i += 1

        if failure is None and min_tol_m is not None:
            samples, failure = self._refine(samples, ks, sample, min_tol_m, max_samples,
                                            problem)
        return self._report(samples, ks, q, bound, failure, const_min, const_pair,
                            cross_const_min, cross_const_pair, touching)

    @staticmethod
    def _interval_bound(x0: float, x1: float, kh: float) -> float:
        """Smallest value [m] a function with |slope| <= kh / h can take between x0 and x1."""
        if not (math.isfinite(x0) and math.isfinite(x1)):
            return min(x0, x1)
        return min(x0, x1) if abs(x0 - x1) >= kh else (x0 + x1 - kh) / 2

    def _bounds(self, samples: list[PathSample], ks: list[float]
                ) -> list[tuple[int, float, float, float]]:
        """Per interval j (samples j, j + 1 of one segment): (j, lb robot, lb cross, lb env)."""
        out = []
        for j in range(len(samples) - 1):
            a, b = samples[j], samples[j + 1]
            if a.segment != b.segment:  # (i, t=1) -> (i + 1, t > 0) is measured on i + 1
                a = PathSample(b.segment, 0.0, *(getattr(a, f) for f in _FIELDS))
            kh = ks[a.segment] * (b.t - a.t)
            out.append((j, self._interval_bound(a.d_robot, b.d_robot, kh),
                        self._interval_bound(a.d_cross, b.d_cross, kh),
                        self._interval_bound(a.d_env, b.d_env, kh)))
        return out

    def _refine(self, samples: list[PathSample], ks: list[float],
                sample: Callable[[int, float], PathSample], tol: float, max_samples: int,
                problem: Callable[[PathSample], tuple[str, bool] | None],
                ) -> tuple[list[PathSample], tuple[str, bool, int] | None]:
        """Bisect the intervals whose lower bound is > ``tol`` [m] below the sampled minimum.

        Args:
            ks: Displacement bound per unit segment parameter of each segment [m].
            sample: (segment, t) -> the checked pose.
            problem: A sample's failure (reason, in environment) or None.

        Returns:
            The samples in path order, and a failure (reason, in environment, sample index) or
            None. Running out of ``max_samples`` here only stops the refinement: the path is
            already certified, its reported minima are then less tight.
        """
        while True:
            lo = (min(x.d_robot for x in samples), min(x.d_cross for x in samples),
                  min(x.d_env for x in samples))
            todo = [j for j, *lbs in self._bounds(samples, ks)
                    if any(lb < m - tol for lb, m in zip(lbs, lo, strict=True))]
            if not todo:
                return samples, None
            if len(samples) + len(todo) > max_samples:
                return samples, None
            new = {}
            for j in todo:
                a, b = samples[j], samples[j + 1]
                t0 = a.t if a.segment == b.segment else 0.0  # a ends the previous segment
                new[j] = sample(b.segment, (t0 + b.t) / 2)
            merged: list[PathSample] = []
            for j, x in enumerate(samples):
                merged.append(x)
                if j in new:
                    merged.append(new[j])
            samples = merged
            for idx, x in enumerate(samples):
                if (pr := problem(x)) is not None:  # a midpoint below the floor: as in the pass
                    return samples, (*pr, idx)

    def _report(self, samples: list[PathSample], ks: list[float], q: np.ndarray,
                bound: MotionBound, failure: tuple[str, bool, int] | None, const_min: float,
                const_pair: LinkPair, cross_const_min: float, cross_const_pair: LinkPair,
                touching: list[tuple[LinkPair, float]]) -> PathCheckReport:
        def arg(key: Callable[[PathSample], float]) -> int:
            return min(range(len(samples)), key=lambda j: key(samples[j]))

        ir, ic, ie = (arg(lambda x: x.d_robot), arg(lambda x: x.d_cross),
                      arg(lambda x: x.d_env))
        lbs = self._bounds(samples, ks)
        lb_r = min([x[1] for x in lbs], default=samples[0].d_robot)
        lb_c = min([x[2] for x in lbs], default=samples[0].d_cross)
        lb_e = min([x[3] for x in lbs], default=samples[0].d_env)
        rob = samples[ir]
        if const_min < rob.d_robot:
            min_d, pair, idx, s_min = const_min, const_pair, 0, 0.0
        else:
            min_d, pair, idx, s_min = rob.d_robot, rob.robot_pair, ir, rob.s
        cro = samples[ic]
        if cross_const_min < cro.d_cross:
            min_c, cpair, cidx = cross_const_min, cross_const_pair, 0
        else:
            min_c, cpair, cidx = cro.d_cross, cro.cross_pair, ic
        steps = [float(np.max(np.abs(np.subtract(b.joints, a.joints))))
                 for a, b in itertools.pairwise(samples)]
        first_idx = first_s = first_q = None
        pairs: tuple[tuple[str, str], ...] = ()
        reason, in_env = "", False
        if failure is not None:
            reason, in_env, first_idx = failure
            x = samples[first_idx]
            first_s, first_q = x.s, x.q
            if touching and first_idx == 0 and not in_env:
                pairs = tuple(sorted(p for p, v in touching))
            else:
                pairs = self._failure_pairs(x, in_env, reason)
        return PathCheckReport(
            certified=failure is None, reason=reason, failure_in_environment=in_env,
            n_samples=len(samples), max_step_rad=max(steps, default=0.0),
            min_distance=min_d, min_distance_bound=float(min(const_min, lb_r)), closest_pair=pair,
            min_distance_index=idx, min_distance_s=s_min,
            min_cross_arm_distance=min_c, min_cross_arm_bound=float(min(cross_const_min, lb_c)),
            cross_arm_pair=cpair, min_cross_arm_index=cidx,
            env_min_distance=samples[ie].d_env, env_min_bound=float(lb_e),
            env_closest_pair=samples[ie].env_pair, env_min_index=ie,
            first_collision_index=first_idx, first_collision_s=first_s,
            first_collision_q=first_q, first_collision_pairs=pairs, bound=bound,
            samples=tuple(samples))

    def _failure_pairs(self, x: PathSample, in_env: bool, reason: str
                       ) -> tuple[tuple[str, str], ...]:
        """The pairs to name for a failing sample: those in contact, or the closest pair for
        ``"too_close"``.

        Found with unsigned distances per link pair (<= 0: in contact) on the checker's per-link
        managers, not with fcl's contact query: that one runs EPA, which can abort the process
        at exact-touch poses (e.g. two arms at the same lift, one's forearm bottom face on the
        other's wrist housing top face), and a failing sample is often one.
        """
        if reason != "collision":
            return (x.env_pair,) if in_env else (x.robot_pair,)
        full = {**self._start, **dict(zip(self.joint_names, x.joints, strict=True))}
        self.checker._pose(full)  # package-internal: poses the checker's per-link managers
        links = self.checker._link_mgr
        found: set[tuple[str, str]] = set()
        if in_env:
            env = self._env
            if env is not None:
                for lk in self._cur.moving:
                    d, (_, obj) = _min_distance(links[lk], env)
                    if d <= 0.0:
                        found.add((lk, obj))
            return tuple(sorted(found)) or (x.env_pair,)
        pairs = [_pair(a, b) for a in self._cur.moving for b in self._others]
        pairs += [_pair(lo, hi) for lo, his in self._cur.partners.items() for hi in his]
        for a, b in pairs:
            if _min_distance(links[a], links[b])[0] <= 0.0:
                found.add((a, b))
        return tuple(sorted(found)) or (x.robot_pair,)


_FIELDS = ("q", "s", "d_robot", "robot_pair", "d_cross", "cross_pair", "d_env", "env_pair",
           "joints")


_CACHE: weakref.WeakKeyDictionary[RobotCollisionChecker, dict[str, PathChecker]] = (
    weakref.WeakKeyDictionary())


def path_checker(checker: RobotCollisionChecker, arm: str) -> PathChecker:
    """The (cached) PathChecker of ``arm`` on ``checker`` (same thread-safety as the checker)."""
    per = _CACHE.setdefault(checker, {})
    if arm not in per:
        per[arm] = PathChecker(checker, arm)
    return per[arm]


def check_path(checker: RobotCollisionChecker, arm: str, state: Mapping[str, float],
               path: np.ndarray, **options: float | int | None) -> PathCheckReport:
    """Certified check of ``arm``'s (N, 6) or (J2, J3) path (:meth:`PathChecker.check_path`)."""
    return path_checker(checker, arm).check_path(state, path, **options)  # type: ignore[arg-type]
