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
static, or both in the same motion group) are checked once, at the start; like the sampled check
they fail only on contact.

Measuring a sample (robot_description.part_distance). Every convex part is covered by balls, so
a ball gap is a proven lower bound on a part pair's distance; a sample measures with fcl only the
pairs whose bound is below the smallest distance found so far (branch and bound: the same
minimum as fcl over every pair). A pair's bound at a sample is also its bound (or measured
distance) at a neighbouring sample less the displacement bound between the two poses (no point
moves farther); within ``NEAR_M`` of a neighbour the balls are not recomputed. Without refinement
(``min_tol_m=None``) a sample measures only below the distance from which its step is the capped
one (a larger one would not lengthen the step, and a bound at least that large certifies the
same step): its value is then a proven lower bound (``PathSample.exact``), which certifies as a
measured one does; only measured values can fail a sample (a bound is at least the floor).

Exact touching counts as contact: e.g. with all arms at the same lift, the middle forearm's
bottom face lies in the plane of the left wrist housing's top face, so where their footprints
overlap the distance is exactly 0 and the path is refused.

Reported minimum. The smallest sampled distance is attained by a real pose, so it is an upper
bound on the true minimum over the path; between two samples ``i, i+1`` of a segment the true
distance is at least ``max(d_i - k (t - t_i), d_{i+1} - k (t_{i+1} - t))`` (``k`` the bound per
unit segment parameter), whose minimum is a certified lower bound (a sample's lower bound in
place of its distance keeps it one). After a certified pass the intervals whose lower bound lies
more than ``min_tol_m`` below the sampled minimum are refined (their bounds measured, or a sample
added where the lower bound is attained) until none does, so the reported minimum (measured) and
its certified lower bound are within ``min_tol_m`` of each other and of the true minimum (for
each of: robot pairs, cross-arm pairs, environment; where a constant pair is closer it sets the
reported figure, and the varying pairs are refined only below it). Decisions on the clearance
(app.service.planning: the tracking envelope) use the certified bounds.

Not thread-safe (the fcl objects hold the last checked pose): use it under the same lock as its
``RobotCollisionChecker``.
"""

from __future__ import annotations

import itertools
import math
import weakref
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import fcl
import numpy as np
import trimesh
from trimesh.collision import CollisionManager

from robot_description.collision import EnvironmentReport, LinkPair, RobotCollisionChecker
from robot_description.errors import InvalidPose, UnknownName
from robot_description.kinematics import forward_kinematics, joint_transform, rotation_about
from robot_description.part_distance import (
    SKIP_SLACK_M,
    Block,
    PartSet,
    part_set_from_managers,
    search,
)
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
        robot_pair: The pair realising it (``("", "")`` when the value is only a bound).
        d_cross: Smallest distance between the moving arm and the other arms [m].
        cross_pair: The pair realising it.
        d_env: Smallest distance between the moving links and the environment [m] (inf: none).
        env_pair: (link, object) realising it.
        joints: (6,) the arm's active joints J1..J6 at this sample [m, rad].
        exact: For (d_robot, d_cross, d_env): True when the value is the distance fcl measures
            at this pose (attained), False when it is only a proven lower bound on it (the
            check measures a distance only where its value can matter: module docstring).
        measured: A lower bound [m] on every pair's distance here, the measured distance
            where one was measured: (moving parts x every part, moving parts x environment
            objects or None). A neighbouring sample's bounds, less the displacement bound
            between the two poses, hold there too (no point moves farther).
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
    exact: tuple[bool, bool, bool] = (True, True, True)
    measured: tuple[np.ndarray, np.ndarray | None] | None = field(
        default=None, repr=False, compare=False)

    @property
    def d(self) -> float:
        """The distance that limits the next step [m] (a lower bound when not exact)."""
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



def _with_measured(lb: np.ndarray, measured: list[tuple[int, float]]) -> np.ndarray:
    """``lb`` with the distances measured at this pose in place of their pairs' bounds."""
    for f, d in measured:
        lb.flat[f] = d
    return lb


NEAR_M = 5e-3
"""A sample this close [m of displacement bound] to a neighbour takes its pair bounds from the
neighbour's instead of recomputing the balls (path_check._eval)."""


@dataclass
class _Layout:
    """Which links move, and the pair blocks for one set of moving joints (internal).

    Attributes:
        moving_joints: The joints (1..6, chain index) that move, J2 and J3 always included.
        group: Effective motion group of each of the arm's links: the last moving joint
            between the arm's base and the link (0: none, the link is static).
        moving: The links of a group > 0.
        constant: The checked link pairs whose distance the path does not change.
        partners: Same-arm checked pairs whose distance changes: lower-group link -> the
            higher-group links it is checked against.
        mov_parts: The moving links' parts (indices in the PathChecker's PartSet).
        body_parts: Per moving link, its parts.
        mov_balls, ball_body: The moving links' covering balls, and each one's moving link.
        block: The moving parts against every part of the robot.
        cross_mask, same_mask: (moving parts, parts) which pairs of ``block`` are cross-arm
            pairs, and which same-arm partner pairs (higher-group part, lower-group part).
        const_mask, const_cross_mask: (parts, parts) the part pairs of ``constant`` (each
            once), and the cross-arm ones among them.
    """

    moving_joints: tuple[int, ...]
    group: dict[str, int]
    moving: tuple[str, ...]
    constant: tuple[LinkPair, ...]
    partners: dict[str, tuple[str, ...]]
    mov_parts: list[int]
    body_parts: list[list[int]]
    mov_balls: np.ndarray
    ball_body: np.ndarray
    block: Block
    cross_mask: np.ndarray
    same_mask: np.ndarray
    const_mask: np.ndarray
    const_cross_mask: np.ndarray


_Values = tuple[float, LinkPair, float, LinkPair, float, tuple[str, str],
                tuple[bool, bool, bool], tuple[np.ndarray, np.ndarray | None]]
"""What one sample measures: (robot, pair, cross-arm, pair, environment, pair, exact, the
pairs measured)."""


class PathChecker:
    """Certified check of joint-space paths of one arm, on the geometry of ``checker``.

    Measures with fcl objects of its own that share the checker's convex parts (the very meshes
    whose distances it measures and whose vertices give the radii and the covering balls,
    robot_description.part_distance), so that one sample only moves the moving arm's parts and
    measures only the pairs its bound cannot clear; one set of pair blocks per set of moving
    joints (cached). Use :func:`path_checker` to get a cached instance.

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
        # Own fcl objects of every part (sharing the checker's geometry) and their covering
        # balls, for the branch-and-bound distance search (robot_description.part_distance).
        self._ps = part_set_from_managers(self._all_parts, checker._link_mgr)
        self._parts_of: dict[str, list[int]] = {
            lk: [self._ps.index[n] for n, _ in ps] for lk, ps in self._all_parts.items()}
        every = range(len(self._ps))
        self._all_block = Block.of(self._ps, every, self._ps, every)
        self._part_arm = np.array([lk.split("_", 1)[0] for lk in self._ps.link])
        self._env_key: object = None  # the checker's environment manager the set below is of
        self._env_ps: PartSet | None = None
        self._env_blocks: dict[tuple[int, ...], Block] = {}
        self._origins = [joint_transform(j, 0.0) for j in self._active]  # (4, 4) at q = 0
        self._layouts: dict[tuple[int, ...], _Layout] = {}
        self._lay = self._layout(())
        # The J2/J3-only layout, as attributes (its pairs are those of a (J2, J3) path).
        self.group: dict[str, int] = self._lay.group
        self.moving: tuple[str, ...] = self._lay.moving
        self._constant: tuple[LinkPair, ...] = self._lay.constant
        self._partners = self._lay.partners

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
        ps = self._ps
        link = np.array(ps.link)
        body_parts = [self._parts_of[lk] for lk in moving]
        mov_parts = [i for bp in body_parts for i in bp]
        ball_body = np.concatenate([np.full(int(ps.start[i + 1] - ps.start[i]), k, dtype=int)
                                    for k, bp in enumerate(body_parts) for i in bp])
        block = Block.of(ps, mov_parts, ps, range(len(ps)))
        rows = link[mov_parts]
        cross_mask = np.broadcast_to(self._part_arm[None, :] != self.arm,
                                     (len(mov_parts), len(ps))).copy()
        hi_lo = {(hi, lo) for lo, his in partners.items() for hi in his}
        same_mask = np.array([[(a, b) in hi_lo for b in link] for a in rows], dtype=bool)
        pairs = set(constant)
        const_mask = np.array([[i < j and link[i] != link[j]
                                and _pair(link[i], link[j]) in pairs
                                for j in range(len(ps))] for i in range(len(ps))], dtype=bool)
        const_cross = const_mask & (self._part_arm[:, None] != self._part_arm[None, :])
        lay = _Layout(key, group, moving, tuple(constant),
                      {lo: tuple(sorted(his)) for lo, his in partners.items()}, mov_parts,
                      body_parts, ps.balls(mov_parts), ball_body, block, cross_mask, same_mask,
                      const_mask, const_cross)
        self._layouts[key] = lay
        return lay

    # -- geometry -------------------------------------------------------------------------------
    def motion_bound(self, state: Mapping[str, float], moving: tuple[str, ...] = (),
                     frames: Mapping[str, np.ndarray] | None = None) -> MotionBound:
        """The displacement bound for the held joints of ``state`` (see the module docstring).

        Args:
            state: Joint values [m or rad] (those of the moving joints fix nothing: the radii
                hold for every value of the joints that move).
            moving: Full names of the arm's active joints that move besides J2 and J3 (J1,
                J4-J6); the radii of J2 and J3 grow when a wrist joint moves too.
            frames: ``forward_kinematics(params, state)`` when the caller has it already.

        Raises:
            UnknownName: a name in ``moving`` that is not an active joint of the arm.
        """
        for n in moving:
            if n not in self.joint_names:
                raise UnknownName(f"{n!r} is not an active joint of the {self.arm} arm; valid: "
                                  f"{self.joint_names}")
        extra = tuple(self.joint_names.index(n) + 1 for n in moving)
        if frames is None:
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

    # -- one sample -----------------------------------------------------------------------------
    def _prepare(self, state: Mapping[str, float], lay: _Layout) -> MotionBound:
        """Pose every part at ``state`` (the static ones stay there for the whole path) and
        keep each moving link relative to the frame of its motion group (the child of the
        last moving joint above it: the held joints between fix the link in that frame)."""
        frames = forward_kinematics(self.checker.params, state)
        for lk, idx in self._parts_of.items():
            self._ps.pose(idx, frames[lk])
        chain = [frames[self._active[0].parent]] + [frames[j.child] for j in self._active]
        self._chain0 = chain
        self._first, self._last = min(lay.moving_joints), max(lay.moving_joints)
        self._grp = [lay.group[lk] for lk in lay.moving]
        self._rel = np.stack([np.linalg.inv(chain[g]) @ frames[lk]
                              for lk, g in zip(lay.moving, self._grp, strict=True)])
        return self._bound(frames, lay)

    def _env_for(self, env: CollisionManager | None, lay: _Layout
                 ) -> tuple[PartSet | None, Block | None]:
        """The environment's parts and their block against ``lay``'s moving parts, for the
        checker's current environment (rebuilt when ``set_environment`` replaced it)."""
        if env is None:
            return None, None
        if self._env_key is not env:
            meshes = self.checker._env_meshes  # package-internal: the objects' meshes
            objs = env._objs  # trimesh's fcl handles (the geometry is shared)
            self._env_ps = PartSet([(n, n, objs[n]["geom"], np.asarray(m.vertices))
                                    for n, m in meshes.items()])
            self._env_key, self._env_blocks = env, {}
        eps = self._env_ps
        assert eps is not None
        if lay.moving_joints not in self._env_blocks:
            self._env_blocks[lay.moving_joints] = Block.of(self._ps, lay.mov_parts, eps,
                                                           range(len(eps)))
        return eps, self._env_blocks[lay.moving_joints]

    def _eval(self, q: np.ndarray, lay: _Layout, env: tuple[PartSet | None, Block | None],
              cut: tuple[float, float, float],
              near: Sequence[tuple[PathSample, float]] = ()) -> _Values:
        """Distances [m] at the six active joints ``q`` (6,) [m, rad].

        Args:
            cut: (robot, cross-arm, environment) cutoffs [m]: a distance is measured (exact)
                only when it may lie below its cutoff, else a proven lower bound of at least
                the cutoff is returned (part_distance.search); -inf: the bound only, inf:
                always measured.
            near: Samples of the same layout with the displacement bound [m] between them and
                this pose: a pair bounded (or measured) there at d is at least d minus that
                bound here, often much tighter than the balls' (so fewer pairs are measured).

        Returns:
            (robot, pair, cross-arm, pair, environment, pair, exact of the three, the pairs
            measured).
        """
        # joint_transform(j, q) = origin @ motion(axis, q); the origins are precomputed, and
        # the chain before the first moving joint is the start's.
        chain = self._chain0[:self._first]
        for k in range(self._first, self._last + 1):
            j, v = self._active[k - 1], float(q[k - 1])
            if j.kind == "revolute":
                M = _rotation(j.axis, v)
            else:
                M = np.eye(4)
                M[:3, 3] = np.asarray(j.axis, dtype=float) * v
            chain.append(chain[-1] @ self._origins[k - 1] @ M)
        Ts = np.stack([chain[g] for g in self._grp]) @ self._rel
        ps, link = self._ps, self._ps.link
        # The bounds of every pair: from the balls at this pose, and from the neighbours'
        # bounds (measured distances among them) less the displacement between the poses.
        # A neighbour closer than NEAR_M gives bounds within that of its own, tighter than
        # the balls' (some 10-30 mm loose), and the balls are not recomputed.
        fresh = not near or min(d for _, d in near) > NEAR_M
        ps.pose_bodies(lay.body_parts, lay.mov_balls, lay.ball_body, Ts, balls=fresh)
        lb = lay.block.bounds(ps, ps) if fresh else np.full(lay.cross_mask.shape, -math.inf)
        for x, disp in near:
            if x.measured is not None:
                np.maximum(lb, x.measured[0] - disp, out=lb)
        meas_r: list[tuple[int, float]] = []
        cut_r, cut_c, cut_e = cut
        # The robot distance is min(cross-arm, same-arm): cross-arm first, as far as either
        # needs it; then the same-arm pairs only below it.
        c, a, b, cx = search(ps, ps, lay.block, np.where(lay.cross_mask, lb, math.inf),
                             max(cut_c, cut_r), meas_r)
        cpair = _pair(link[a], link[b]) if a >= 0 else ("", "")
        s, a, b, sx = search(ps, ps, lay.block, np.where(lay.same_mask, lb, math.inf),
                             min(c, cut_r) if cx else cut_r, meas_r)
        spair = _pair(link[a], link[b]) if a >= 0 else ("", "")
        # Exact when the smaller is attained (the other is at least as large: an attained
        # value or a lower bound).
        if s < c:
            r, rpair, rx = s, spair, sx
        elif c < s:
            r, rpair, rx = c, cpair, cx
        else:
            r, rpair, rx = c, (cpair if cx else spair), cx or sx
        e, epair, ex = math.inf, ("", ""), True
        meas_e: list[tuple[int, float]] = []
        lbe: np.ndarray | None = None
        eps, eblock = env
        if eps is not None and eblock is not None:
            lbe = (eblock.bounds(ps, eps) if fresh
                   else np.full((len(eblock.rows), len(eblock.cols)), -math.inf))
            for x, disp in near:
                if x.measured is not None and x.measured[1] is not None:
                    np.maximum(lbe, x.measured[1] - disp, out=lbe)
            e, a, b, ex = search(ps, eps, eblock, lbe, cut_e, meas_e)
            epair = (link[a], eps.names[b]) if a >= 0 else ("", "")
        return (r, rpair, c, cpair, e, epair, (rx, cx, ex),
                (_with_measured(lb, meas_r), None if lbe is None else _with_measured(lbe, meas_e)))

    def _constant_pairs(self, lay: _Layout
                        ) -> tuple[float, LinkPair, float, LinkPair, list[tuple[LinkPair, float]]]:
        """The constant pairs at the prepared start pose: (smallest distance [m], its pair,
        smallest cross-arm distance, its pair, the touching pairs with their distance <= 0)."""
        ps, link = self._ps, self._ps.link
        blk = self._all_block
        lb = blk.bounds(ps, ps)
        m, a, b, _ = search(ps, ps, blk, np.where(lay.const_mask, lb, math.inf))
        pair = _pair(link[a], link[b]) if a >= 0 else ("", "")
        mc, a, b, _ = search(ps, ps, blk, np.where(lay.const_cross_mask, lb, math.inf))
        cpair = _pair(link[a], link[b]) if a >= 0 else ("", "")
        # Touching: only a pair whose bound is at most the slack can be (the others are apart).
        touch: dict[LinkPair, float] = {}
        for i, j in zip(*np.nonzero(lay.const_mask & (lb <= SKIP_SLACK_M)), strict=True):
            d = ps.distance(int(i), int(j))
            if d <= 0.0:
                lp = _pair(link[i], link[j])
                touch[lp] = min(d, touch.get(lp, math.inf))
        return m, pair, mc, cpair, sorted(touch.items())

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
        bound = self._prepare(start, lay)
        env = self.checker._env  # the checker's environment objects (set_environment)
        self._env, self._start, self._cur = env, start, lay
        envs = self._env_for(env, lay)
        # Constant pairs: once, at the start pose; they fail only on contact (as the sampled
        # check). Unsigned distances (see _min_distance).
        const_min, const_pair, cross_const_min, cross_const_pair, touching = (
            self._constant_pairs(lay))

        seg_len = np.linalg.norm(np.diff(q[:, 1:3], axis=0), axis=1)  # (J2, J3) arc [rad]
        s0 = np.concatenate([[0.0], np.cumsum(seg_len)])
        ks = [bound.displacement_joints(q[i + 1] - q[i]) for i in range(len(q) - 1)]
        spans = [float(np.max(np.abs(q[i + 1] - q[i]))) for i in range(len(q) - 1)]

        def step(i: int, t: float) -> float:
            """The largest step [segment parameter] from (i, t) that the cap allows."""
            h = 1.0 - t
            if spans[i] * h > max_step_rad:
                h = max_step_rad / spans[i]
            return h

        def need(i: int, t: float) -> float:
            """The distance [m] from which the next step from (i, t) is the capped one: a
            sample measures only below it (a larger distance would not lengthen the step),
            and never less than the floor it is judged by."""
            if t >= 1.0:  # the next step starts the next segment that moves
                i, t = i + 1, 0.0
                while i < len(spans) and spans[i] == 0.0:
                    i += 1
                if i >= len(spans):
                    return min_distance_m
            return max(ks[i] * step(i, t) / safety * (1 + 1e-9), min_distance_m)

        def sample(i: int, t: float, cut: tuple[float, float, float],
                   near: Sequence[tuple[PathSample, float]] = ()) -> PathSample:
            a, b = q[i], q[i + 1] if i + 1 < len(q) else q[i]
            p = a + (b - a) * t
            r, rp, c, cp, e, ep, ex, meas = self._eval(p, lay, envs, cut, near)
            s = float(s0[i] + (seg_len[i] * t if i < len(seg_len) else 0.0))
            return PathSample(i, t, (float(p[1]), float(p[2])), s, r, rp, c, cp, e, ep,
                              tuple(float(x) for x in p), ex, meas)

        def apart(x: PathSample, i: int, t: float) -> float:
            """The displacement bound [m] between sample ``x`` and (i, t), x at or before it
            on segment i, or ending the segment before (its pose is then (i, 0))."""
            return ks[i] * (t - (x.t if x.segment == i else 0.0))

        def problem(x: PathSample) -> tuple[str, bool] | None:
            """A sample's worst problem: (reason, in_env) or None. Only a measured distance
            can be one: a bound is at least its cutoff, which is at least the floor."""
            if x.d_robot <= 0.0 or x.d_env <= 0.0:
                return "collision", x.d_robot > 0.0
            if x.d < min_distance_m:
                return "too_close", x.d_env < x.d_robot
            return None

        # With the minima refined, the pass measures every sample: a bound would have to be
        # measured later near the minima anyway, at the cost of posing the sample again.
        lazy = min_tol_m is None

        def cuts(i: int, t: float) -> tuple[float, float, float]:
            c = need(i, t) if lazy else math.inf
            return c, c, c

        first = cuts(0, 0.0) if len(spans) else (min_distance_m,) * 3
        samples = [sample(0, 0.0, first)]
        failure: tuple[str, bool, int] | None = None
        if touching:
            failure = ("collision", False, 0)
        elif (pr := problem(samples[0])) is not None:
            failure = (*pr, 0)
        i = 0
        while failure is None and i < len(q) - 1:
            k, span = ks[i], spans[i]
            if span == 0.0:  # a repeated waypoint: nothing moves
                i += 1
                continue
            t = 0.0
            while t < 1.0:
                d = samples[-1].d  # measured, or a proven lower bound: either certifies
                # h = min(1 - t, max_step / span, safety d / k), dividing only where the cap
                # binds (a segment of a few ulp would overflow the quotients).
                h = step(i, t)
                if k * h > safety * d:
                    h = safety * d / k
                # Land exactly on the segment end rather than leave a sliver.
                t = 1.0 if t + h >= 1.0 - 1e-12 else t + h
                samples.append(sample(i, t, cuts(i, t), [(samples[-1],
                                                          apart(samples[-1], i, t))]))
                if (pr := problem(samples[-1])) is not None:
                    failure = (*pr, len(samples) - 1)
                    break
                if len(samples) >= max_samples and not (i == len(q) - 2 and t == 1.0):
                    failure = ("budget", False, len(samples) - 1)
                    break
            i += 1

        def measure(j: int, cats: set[int], x: PathSample | None = None,
                    near: Sequence[tuple[PathSample, float]] = ()) -> PathSample:
            """Sample ``j`` (or the new sample ``x``, whose values are bounds) with the
            categories ``cats`` (0 robot, 1 cross-arm, 2 environment) measured; another
            category keeps its measured value, or the larger of its bound and the balls'.
            ``near``: neighbouring samples and their displacement bound from it [m]."""
            old = samples[j] if x is None else x
            cut = (math.inf if 0 in cats else -math.inf, math.inf if 1 in cats else -math.inf,
                   math.inf if 2 in cats else -math.inf)
            new = sample(old.segment, old.t, cut, near)
            was = ((old.d_robot, old.robot_pair), (old.d_cross, old.cross_pair),
                   (old.d_env, old.env_pair))
            got = ((new.d_robot, new.robot_pair), (new.d_cross, new.cross_pair),
                   (new.d_env, new.env_pair))
            out: list[tuple[float, tuple[str, str]]] = []
            exact: list[bool] = []
            for c in range(3):
                if c in cats or new.exact[c]:
                    out.append(got[c])
                    exact.append(new.exact[c])
                elif old.exact[c]:
                    out.append(was[c])
                    exact.append(True)
                else:  # two proven lower bounds: the larger
                    out.append((max(was[c][0], got[c][0]), ("", "")))
                    exact.append(False)
            return PathSample(old.segment, old.t, new.q, new.s, out[0][0], out[0][1],
                              out[1][0], out[1][1], out[2][0], out[2][1], new.joints,
                              (exact[0], exact[1], exact[2]), new.measured)

        if failure is None:
            samples, failure = self._refine(samples, ks, measure, min_tol_m, max_samples,
                                            problem, (const_min, cross_const_min, math.inf))
        else:  # the minima reported with a failure are attained values too
            samples, _ = self._refine(samples, ks, measure, None, max_samples, problem,
                                      (const_min, cross_const_min, math.inf))
        return self._report(samples, ks, q, bound, failure, const_min, const_pair,
                            cross_const_min, cross_const_pair, touching)

    @staticmethod
    def _tents(samples: list[PathSample], ks: list[float]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The samples' values and, per interval j (samples j, j + 1), its certified lower
        bound on each of them.

        Between two samples the distance changes by at most ``k`` [m] per unit of segment
        parameter (the bound of the segment the interval lies on; an interval that starts at
        the end (i, 1) of a segment is the start (i + 1, 0) of the next), so over the interval
        it is at least ``max(x0 - k (t - t0), x1 - k (t1 - t))``, whose minimum is
        ``min(x0, x1)`` when ``|x0 - x1| >= k h`` and ``(x0 + x1 - k h) / 2`` otherwise
        (``h = t1 - t0``). Bounds in place of measured values keep it a lower bound.

        Returns:
            (V (n, 3) the (robot, cross-arm, environment) values [m], t0 (n - 1,), t1, k
            (n - 1,) [m per unit parameter], lb (n - 1, 3) [m]).
        """
        V = np.array([[x.d_robot, x.d_cross, x.d_env] for x in samples], dtype=float)
        if len(samples) < 2:
            e = np.zeros(0)
            return V, e, e, e, np.zeros((0, 3))
        seg = np.array([x.segment for x in samples])
        t = np.array([x.t for x in samples])
        t0 = np.where(seg[:-1] == seg[1:], t[:-1], 0.0)
        t1 = t[1:]
        k = np.asarray(ks, dtype=float)[seg[1:]]
        kh = (k * (t1 - t0))[:, None]
        x0, x1 = V[:-1], V[1:]
        with np.errstate(invalid="ignore"):  # inf - inf where a distance is inf
            lb = np.where(np.abs(x0 - x1) >= kh, np.minimum(x0, x1), (x0 + x1 - kh) / 2)
        lb = np.where(np.isfinite(x0) & np.isfinite(x1), lb, np.minimum(x0, x1))
        return V, t0, t1, k, lb

    def _refine(self, samples: list[PathSample], ks: list[float],
                measure: Callable[..., PathSample], tol: float | None, max_samples: int,
                problem: Callable[[PathSample], tuple[str, bool] | None],
                constant: tuple[float, float, float],
                ) -> tuple[list[PathSample], tuple[str, bool, int] | None]:
        """Make the reported minima attained and, with ``tol``, tight.

        Per category (robot, cross-arm, environment), with m its smallest measured value:
        a category no sample has measured gets its lowest bound measured; without ``tol``
        every bound below m is measured, lowest first (m is then the smallest sampled
        distance); with ``tol``, every interval whose lower bound (:meth:`_tents`) lies more
        than ``tol`` [m] below m gets the endpoints that are only bounds measured, or, when
        both are measured, a new sample where that lower bound is attained (the meeting point
        of the two slopes: Piyavskii's rule for Lipschitz minimisation), measured in the
        categories that need it. Until no interval does: the reported minimum (attained) and
        its certified bound are then within ``tol`` of each other. Where a constant pair is
        closer than m (``constant``: the reported figure is then that pair's), an interval
        needs refining only below that pair's distance minus ``tol``: the reported minimum
        and its bound are still within ``tol``, and nothing finer would change either.

        Args:
            ks: Displacement bound per unit segment parameter of each segment [m].
            measure: (sample index, categories, [new sample]) -> the sample with those
                categories measured.
            problem: A sample's failure (reason, in environment) or None.
            constant: The constant pairs' smallest (robot, cross-arm, environment) distances
                [m] (inf: none).

        Returns:
            The samples in path order, and a failure (reason, in environment, sample index) or
            None. Running out of ``max_samples`` here only stops the refinement: the path is
            already certified, its reported minima are then less tight.
        """
        while True:
            X = np.array([x.exact for x in samples], dtype=bool).reshape(-1, 3)
            V, t0, t1, k, lb = self._tents(samples, ks)
            m = np.where(X, V, math.inf).min(axis=0)
            todo: dict[int, set[int]] = {}  # sample -> categories to measure
            split: dict[int, set[int]] = {}  # interval -> categories to measure at a new sample
            for c in range(3):
                if not X[:, c].any():
                    todo.setdefault(int(np.argmin(V[:, c])), set()).add(c)
                    continue
                if tol is None:
                    below = np.flatnonzero(~X[:, c] & (V[:, c] < m[c]))
                    if len(below):
                        todo.setdefault(int(below[np.argmin(V[below, c])]), set()).add(c)
                    continue
                for j in np.flatnonzero(lb[:, c] < min(m[c], constant[c]) - tol).tolist():
                    ends = [e for e in (j, j + 1) if not X[e, c]]
                    for e in ends:
                        todo.setdefault(e, set()).add(c)
                    if not ends:
                        split.setdefault(j, set()).add(c)
            if not todo and not split:
                return samples, None
            if len(samples) + len(split) > max_samples:
                return samples, None
            for j, cats in todo.items():
                near = []  # interval e is (samples e, e + 1), its bound k[e] (t1 - t0)
                if j > 0:
                    near.append((samples[j - 1], float(k[j - 1] * (t1[j - 1] - t0[j - 1]))))
                if j + 1 < len(samples):
                    near.append((samples[j + 1], float(k[j] * (t1[j] - t0[j]))))
                samples[j] = measure(j, cats, None, near)
            new: dict[int, PathSample] = {}
            for j, cats in split.items():
                a, b = samples[j], samples[j + 1]
                row = lb[j]
                worst = min(sorted(cats),
                            key=lambda c: float(row[c] - min(m[c], constant[c])))
                h = t1[j] - t0[j]
                ts = (t0[j] + t1[j]) / 2
                if k[j] > 0.0:
                    ts += (V[j, worst] - V[j + 1, worst]) / (2 * k[j])
                ts = min(max(ts, t0[j] + 0.1 * h), t1[j] - 0.1 * h)
                # The interval's slopes bound every category at ts: the new sample's values
                # until measured (and where not: the larger of that and the balls' bound).
                tent = np.maximum(V[j] - k[j] * (ts - t0[j]), V[j + 1] - k[j] * (t1[j] - ts))
                tent = np.where(np.isfinite(V[j]) & np.isfinite(V[j + 1]), tent,
                                np.minimum(V[j], V[j + 1]))
                x = PathSample(b.segment, float(ts), a.q, a.s, float(tent[0]), ("", ""),
                               float(tent[1]), ("", ""), float(tent[2]), ("", ""), a.joints,
                               (False, False, False))
                new[j] = measure(-1, cats, x, [(a, float(k[j] * (ts - t0[j]))),
                                               (b, float(k[j] * (t1[j] - ts)))])
            if new:
                merged: list[PathSample] = []
                for j, x in enumerate(samples):
                    merged.append(x)
                    if j in new:
                        merged.append(new[j])
                samples = merged
            for idx, x in enumerate(samples):
                if (pr := problem(x)) is not None:  # below the floor: as in the pass
                    return samples, (*pr, idx)

    def _report(self, samples: list[PathSample], ks: list[float], q: np.ndarray,
                bound: MotionBound, failure: tuple[str, bool, int] | None, const_min: float,
                const_pair: LinkPair, cross_const_min: float, cross_const_pair: LinkPair,
                touching: list[tuple[LinkPair, float]]) -> PathCheckReport:
        V, _, _, _, lbs = self._tents(samples, ks)
        X = np.array([x.exact for x in samples], dtype=bool).reshape(-1, 3)

        def arg(c: int) -> int:
            """The sample of the smallest measured value of category c (a bound only when
            none was measured: the refinement measures one unless the budget ran out)."""
            vals = np.where(X[:, c], V[:, c], math.inf)
            return int(np.argmin(vals if X[:, c].any() else V[:, c]))

        ir, ic, ie = arg(0), arg(1), arg(2)
        lb_r = float(lbs[:, 0].min()) if len(lbs) else float(V[0, 0])
        lb_c = float(lbs[:, 1].min()) if len(lbs) else float(V[0, 1])
        lb_e = float(lbs[:, 2].min()) if len(lbs) else float(V[0, 2])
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
