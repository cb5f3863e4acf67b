"""Independent 3D collision check of the whole robot (trimesh CollisionManager on python-fcl).

Every link with geometry of every arm (``robot_description.meshes``, the meshes written next to
the URDF) is placed by ``forward_kinematics`` and tested with trimesh's ``CollisionManager``.
The meshes are built once; a check only moves them. Each link mesh is split into its convex
parts (every part made by ``meshes.py`` is a convex prism or an icosphere), so fcl treats them as
solid convex bodies (GJK/EPA): a part that lies wholly inside another one still collides, and
the distance of overlapping parts is negative (minus the penetration depth).

Which pairs count. A pair of links counts (is *checked*) when the links belong to different
arms, or to the same arm and are not adjacent. The excluded (allowed-to-touch) same-arm pairs
are derived from the kinematic tree, reduced to the links that have geometry (a geometry-less
frame such as ``*_tool`` or ``*_passive_link1`` hands its children to its nearest ancestor with
geometry):

- parent/child pairs are always excluded: one joint connects them and its design decides how
  they overlap (column/carriage, carriage/upper arm, upper arm/forearm, forearm/wrist yaw, the
  wrist chain, wrist roll/end effector across the passive joint(s), end effector/implant);
- grandparent/grandchild pairs are excluded when they are in contact (distance <=
  ``contact_tol``) at the zero pose and at every one of ``n_random_poses`` random poses within
  the joint limits, i.e. they touch by design whatever the joints do (e.g. wrist yaw link /
  wrist roll link, which meet at the wrist centre);
- every other same-arm pair is checked (e.g. the wrist yaw housing against its own upper arm
  when the elbow folds back).

The check is at samples: ``check_trajectory`` tests the joint states it is given and nothing in
between. The caller samples the time-parameterised trajectory at a fine step; for a straight
joint-space segment ``samples_for_segment`` gives samples whose per-joint step is bounded, and
the swept motion of any link point between two samples is at most (reach [m]) x (step [rad])
plus the lift step [m] (about 4 mm for a 0.005 rad step at the 0.75 m tool reach).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
from trimesh.collision import CollisionManager

from robot_description.errors import InvalidPose, UnknownName
from robot_description.kinematics import arm_forward_kinematics, forward_kinematics
from robot_description.meshes import arm_link_meshes, robot_link_meshes
from robot_description.parameters import RobotParams
from robot_description.structure import WORLD, arm_joints

LinkPair = tuple[str, str]
"""Two link names in alphabetical order."""

JointState = Mapping[str, float]
"""Full joint name -> value [m or rad]; joints not given are 0."""


@dataclass(frozen=True)
class CollisionReport:
    """Result of one joint state.

    Attributes:
        in_collision: True when a checked pair of links is in contact.
        pairs: The checked link pairs in contact, each alphabetical, sorted.
        min_distance: Smallest distance over the checked pairs [m]; <= 0 when in collision
            (then minus a penetration depth reported by fcl, not necessarily the deepest).
        closest_pair: The checked pair realising ``min_distance``.
        cross_arm_distance: Smallest distance between links of different arms [m] (the gap
            that planning is about; ``min_distance`` may be a fixed same-arm design gap).
        cross_arm_pair: The pair realising ``cross_arm_distance``.
    """

    in_collision: bool
    pairs: tuple[LinkPair, ...]
    min_distance: float
    closest_pair: LinkPair
    cross_arm_distance: float = math.inf
    cross_arm_pair: LinkPair = ("", "")


@dataclass(frozen=True)
class TrajectoryReport:
    """Result of a sampled trajectory.

    Attributes:
        n_samples: Number of joint states checked.
        first_collision_index: Index of the first sample in collision, or None.
        first_collision_pairs: The pairs in contact at that sample (empty when free).
        min_distance: Smallest ``CollisionReport.min_distance`` over the samples [m].
        min_distance_index: The sample where it occurs.
        closest_pair: The pair realising it.
        min_cross_arm_distance: Smallest distance between different arms' links [m].
        min_cross_arm_index: The sample where it occurs.
    """

    n_samples: int
    first_collision_index: int | None
    first_collision_pairs: tuple[LinkPair, ...]
    min_distance: float
    min_distance_index: int
    closest_pair: LinkPair
    min_cross_arm_distance: float = math.inf
    min_cross_arm_index: int = 0

    @property
    def in_collision(self) -> bool:
        """True when some sample is in collision."""
        return self.first_collision_index is not None


@dataclass(frozen=True)
class EnvironmentReport:
    """Result of a sampled trajectory against the environment objects (e.g. keep-out zones).

    Attributes:
        n_samples: Number of joint states checked.
        first_collision_index: Index of the first sample where a link touches an object, or None.
        first_collision_pairs: (link, object) pairs in contact at that sample, sorted.
        min_distance: Smallest link-object distance over the samples [m] (inf without objects;
            <= 0 when in contact).
        min_distance_index: The sample where it occurs.
        closest_pair: The (link, object) pair realising it.
    """

    n_samples: int
    first_collision_index: int | None
    first_collision_pairs: tuple[tuple[str, str], ...]
    min_distance: float
    min_distance_index: int
    closest_pair: tuple[str, str]

    @property
    def in_collision(self) -> bool:
        """True when some sample touches an object."""
        return self.first_collision_index is not None


def _pair(a: str, b: str) -> LinkPair:
    return (a, b) if a <= b else (b, a)


def _convex_parts(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """The connected components of ``mesh`` (each one convex for the meshes of meshes.py)."""
    parts = mesh.split(only_watertight=False)
    return list(parts) if len(parts) else [mesh]


def _geometric_parents(params: RobotParams, links: set[str]) -> dict[str, str]:
    """Link with geometry -> its nearest ancestor with geometry (links without one omitted)."""
    parent = {j.child: j.parent for arm in params.arms.values() for j in arm_joints(arm)}
    out = {}
    for link in links:
        p = parent.get(link)
        while p is not None and p != WORLD and p not in links:
            p = parent.get(p)
        if p is not None and p != WORLD:
            out[link] = p
    return out


def _random_state(params: RobotParams, arm: str, rng: np.random.Generator) -> dict[str, float]:
    return {j.name: float(rng.uniform(j.lower, j.upper)) for j in params.arm(arm).joints}


def allowed_pairs(
    params: RobotParams, n_random_poses: int = 8, contact_tol: float = 1e-5, seed: int = 0
) -> frozenset[LinkPair]:
    """The same-arm link pairs excluded from the check (see the module docstring for the rule).

    Args:
        n_random_poses: Random joint states (uniform within the limits) that a grandparent pair
            must be in contact at, besides the zero pose, to be excluded.
        contact_tol: Distance [m] at or below which two links count as in contact.
        seed: Seed of the random poses (the set is reproducible).

    Returns:
        Alphabetical link pairs.
    """
    rng = np.random.default_rng(seed)
    out: set[LinkPair] = set()
    for arm in params.arms.values():
        meshes = arm_link_meshes(arm)
        gp = _geometric_parents(params, set(meshes))
        candidates = []
        for child, parent in gp.items():
            out.add(_pair(child, parent))
            if parent in gp:
                candidates.append((child, gp[parent]))
        states: list[dict[str, float]] = [{}] + [
            _random_state(params, arm.name, rng) for _ in range(n_random_poses)]
        frames = [arm_forward_kinematics(params, arm.name, s) for s in states]
        for a, b in candidates:
            if all(_mesh_distance(meshes[a], f[a], meshes[b], f[b]) <= contact_tol
                   for f in frames):
                out.add(_pair(a, b))
    return frozenset(out)


def _manager(parts: Mapping[str, trimesh.Trimesh]) -> CollisionManager:
    m = CollisionManager()
    for name, mesh in parts.items():
        m.add_object(name, mesh)
    return m


def _mesh_distance(ma: trimesh.Trimesh, Ta: np.ndarray, mb: trimesh.Trimesh,
                   Tb: np.ndarray) -> float:
    """Signed distance [m] between two posed link meshes (split into convex parts)."""
    a, b = CollisionManager(), CollisionManager()
    for k, p in enumerate(_convex_parts(ma)):
        a.add_object(f"a{k}", p, Ta)
    for k, p in enumerate(_convex_parts(mb)):
        b.add_object(f"b{k}", p, Tb)
    return float(a.min_distance_other(b))


class RobotCollisionChecker:
    """Collision and distance check of the full 3D robot model at joint states.

    Meshes and CollisionManagers are built once here; ``check`` only sets transforms.
    Not thread-safe (the managers hold the last checked pose).

    Args:
        params: The robot (``load_parameters()``).
        n_random_poses, contact_tol, seed: Passed to ``allowed_pairs``.
    """

    def __init__(self, params: RobotParams, n_random_poses: int = 8,
                 contact_tol: float = 1e-5, seed: int = 0) -> None:
        self.params = params
        self.joint_names: tuple[str, ...] = tuple(
            n for arm in params.arms.values() for n in arm.joint_names)
        self._joint_set = frozenset(self.joint_names)
        meshes = robot_link_meshes(params)
        self.links: tuple[str, ...] = tuple(meshes)
        self._arm_of = {link: link.split("_", 1)[0] for link in self.links}
        self.allowed: frozenset[LinkPair] = allowed_pairs(params, n_random_poses, contact_tol,
                                                          seed)
        # Part name "<link>#<k>" -> link; one manager for everything, one per arm, one per link.
        self._parts: dict[str, list[tuple[str, trimesh.Trimesh]]] = {
            link: [(f"{link}#{k}", p) for k, p in enumerate(_convex_parts(mesh))]
            for link, mesh in meshes.items()
        }
        self._part_link = {name: link for link, ps in self._parts.items() for name, _ in ps}
        self._all = _manager({n: p for ps in self._parts.values() for n, p in ps})
        self._arm_mgr = {
            arm: _manager({n: p for link, ps in self._parts.items() if self._arm_of[link] == arm
                           for n, p in ps})
            for arm in params.arms
        }
        self._link_mgr = {link: _manager(dict(ps)) for link, ps in self._parts.items()}
        self._env: CollisionManager | None = None  # set_environment() (e.g. keep-out zones)
        self._env_meshes: dict[str, trimesh.Trimesh] = {}
        self.environment: tuple[str, ...] = ()
        arms = list(params.arms)
        self._arm_pairs = [(a, b) for i, a in enumerate(arms) for b in arms[i + 1:]]
        self.same_arm_checked: tuple[LinkPair, ...] = tuple(sorted(
            _pair(a, b) for i, a in enumerate(self.links) for b in self.links[i + 1:]
            if self._arm_of[a] == self._arm_of[b] and _pair(a, b) not in self.allowed))

    def set_environment(self, objects: Mapping[str, trimesh.Trimesh]) -> None:
        """Replace the fixed environment objects (name -> convex mesh in the robot frame).

        They take no part in :meth:`check` / :meth:`check_trajectory`; see
        :meth:`check_environment`.
        """
        self._env = _manager(dict(objects)) if objects else None
        # The meshes too: path_check covers them with balls (robot_description.part_distance).
        self._env_meshes = dict(objects)
        self.environment = tuple(objects)

    def check_environment(
        self,
        joint_states: Sequence[JointState] | np.ndarray,
        links: Sequence[str] | None = None,
        joint_names: Sequence[str] | None = None,
    ) -> EnvironmentReport:
        """Check links against the environment objects at every sample.

        Args:
            joint_states: As for :meth:`check_trajectory`.
            links: The links to test (default: every link with geometry).
            joint_names: Column names of an array input.

        Raises:
            UnknownName: a link without geometry. InvalidPose: as check_trajectory.
        """
        states = _as_states(joint_states, joint_names)
        names = tuple(self.links if links is None else links)
        for link in names:
            if link not in self._link_mgr:
                raise UnknownName(f"link {link!r} has no geometry; valid: {self.links}")
        env = self._env
        if env is None or not names:
            return EnvironmentReport(len(states), None, (), math.inf, 0, ("", ""))
        first: int | None = None
        first_pairs: tuple[tuple[str, str], ...] = ()
        best, best_i, best_pair = math.inf, 0, ("", "")
        for i, s in enumerate(states):
            self._pose(s)
            touching = []
            for link in names:
                d, (obj, _) = env.min_distance_other(self._link_mgr[link], return_names=True)
                if d < best:
                    best, best_i, best_pair = float(d), i, (link, obj)
                if d <= 0.0:
                    touching.append((link, obj))
            if touching and first is None:
                first, first_pairs = i, tuple(sorted(set(touching)))
        return EnvironmentReport(len(states), first, first_pairs, best, best_i, best_pair)

    def _state(self, joint_state: JointState) -> dict[str, float]:
        for name in joint_state:
            if name not in self._joint_set:
                raise UnknownName(f"unknown joint {name!r}; valid: {self.joint_names}")
        return dict(joint_state)  # values are checked by forward_kinematics

    def _pose(self, joint_state: JointState) -> None:
        frames = forward_kinematics(self.params, self._state(joint_state))
        for link, parts in self._parts.items():
            T = frames[link]
            for name, _ in parts:
                self._all.set_transform(name, T)
                self._arm_mgr[self._arm_of[link]].set_transform(name, T)
                self._link_mgr[link].set_transform(name, T)

    def check(self, joint_state: JointState) -> CollisionReport:
        """Collision report of one joint state (full joint name -> value [m or rad]).

        Raises:
            UnknownName: a joint name the robot does not have.
            InvalidPose: a NaN/inf joint value.
        """
        self._pose(joint_state)
        _, names = self._all.in_collision_internal(return_names=True)
        found = {_pair(self._part_link[a], self._part_link[b]) for a, b in names}
        pairs = sorted(p for p in found if p[0] != p[1] and p not in self.allowed)
        best, best_pair = math.inf, ("", "")
        for a, b in self._arm_pairs:
            d, (na, nb) = self._arm_mgr[a].min_distance_other(self._arm_mgr[b],
                                                              return_names=True)
            if d < best:
                best, best_pair = float(d), _pair(self._part_link[na], self._part_link[nb])
        cross, cross_pair = best, best_pair
        for a, b in self.same_arm_checked:
            d = self._link_mgr[a].min_distance_other(self._link_mgr[b])
            if d < best:
                best, best_pair = float(d), (a, b)
        return CollisionReport(bool(pairs), tuple(pairs), best, best_pair, cross, cross_pair)

    def pair_distances(
        self, joint_state: JointState, pairs: Sequence[tuple[str, str]] | None = None
    ) -> dict[LinkPair, float]:
        """Signed distance [m] of each link pair at ``joint_state``, one fcl query per pair.

        Args:
            pairs: Link pairs (any, allowed or not); default: every checked pair.

        Returns:
            Alphabetical pair -> distance (negative when overlapping).
        """
        if pairs is None:
            pairs = [_pair(a, b) for i, a in enumerate(self.links) for b in self.links[i + 1:]
                     if _pair(a, b) not in self.allowed]
        for link in {x for p in pairs for x in p}:
            if link not in self._link_mgr:
                raise UnknownName(f"link {link!r} has no geometry; valid: {self.links}")
        self._pose(joint_state)
        return {_pair(a, b): float(self._link_mgr[a].min_distance_other(self._link_mgr[b]))
                for a, b in pairs}

    def distance_between(self, joint_state: JointState, link_a: str, link_b: str) -> float:
        """Signed distance [m] between two links at ``joint_state`` (any pair, allowed or not)."""
        return self.pair_distances(joint_state, [(link_a, link_b)])[_pair(link_a, link_b)]

    def check_trajectory(
        self,
        joint_states: Sequence[JointState] | np.ndarray,
        joint_names: Sequence[str] | None = None,
        stop_at_first: bool = False,
    ) -> TrajectoryReport:
        """Check a sampled trajectory (the samples only, see the module docstring).

        Args:
            joint_states: A sequence of joint states, or an (N, n_joints) array whose columns
                are ``joint_names`` [m or rad].
            joint_names: Column names of an array input (required for arrays).
            stop_at_first: Stop at the first colliding sample (the distance fields then cover
                the samples up to it).

        Raises:
            InvalidPose: no samples, or an array of the wrong shape / without joint names.
        """
        states = _as_states(joint_states, joint_names)
        first: int | None = None
        first_pairs: tuple[tuple[str, str], ...] = ()
        best, best_i, best_pair = math.inf, 0, ("", "")
        cross, cross_i = math.inf, 0
        for i, s in enumerate(states):
            r = self.check(s)
            if r.min_distance < best:
                best, best_i, best_pair = r.min_distance, i, r.closest_pair
            if r.cross_arm_distance < cross:
                cross, cross_i = r.cross_arm_distance, i
            if r.in_collision and first is None:
                first, first_pairs = i, r.pairs
                if stop_at_first:
                    break
        return TrajectoryReport(
            len(states), first, first_pairs, best, best_i, best_pair, cross, cross_i
        )


def _as_states(joint_states: Sequence[JointState] | np.ndarray,
               joint_names: Sequence[str] | None) -> list[JointState]:
    if isinstance(joint_states, np.ndarray):
        q = joint_states
        if joint_names is None:
            raise InvalidPose("an array of joint states needs joint_names (its columns)")
        if q.ndim != 2 or q.shape[1] != len(joint_names):
            raise InvalidPose(f"joint states must have shape (N, {len(joint_names)}), "
                              f"got {q.shape}")
        states: list[JointState] = [dict(zip(joint_names, map(float, row), strict=True))
                                    for row in q]
    else:
        states = list(joint_states)
    if not states:
        raise InvalidPose("a trajectory needs at least one joint state")
    return states


def samples_for_segment(
    q0: JointState, q1: JointState, max_step_rad: float, max_step_m: float = 0.002,
    params: RobotParams | None = None,
) -> list[dict[str, float]]:
    """Joint states along the straight joint-space segment q0 -> q1, both ends included.

    The number of samples is the smallest that keeps every revolute joint's step <=
    ``max_step_rad`` [rad] and every prismatic joint's step <= ``max_step_m`` [m] (a joint is
    prismatic when its name ends in ``_lift`` or ``_slide``, or per ``params`` when given).
    A joint missing from one end is 0 there.

    Raises:
        InvalidPose: a step that is not positive and finite.
    """
    for v in (max_step_rad, max_step_m):
        if not (math.isfinite(v) and v > 0):
            raise InvalidPose(f"max steps must be positive and finite, got {v!r}")
    prismatic: set[str] = set()
    if params is not None:
        prismatic = {j.name for a in params.arms.values() for j in a.joints
                     if j.kind == "prismatic"}
    names = sorted(set(q0) | set(q1))
    n = 1
    for name in names:
        delta = abs(float(q1.get(name, 0.0)) - float(q0.get(name, 0.0)))
        is_prism = name in prismatic or (params is None and name.endswith(("_lift", "_slide")))
        n = max(n, math.ceil(delta / (max_step_m if is_prism else max_step_rad)))
    a = np.array([float(q0.get(k, 0.0)) for k in names])
    b = np.array([float(q1.get(k, 0.0)) for k in names])
    return [dict(zip(names, map(float, a + (b - a) * t), strict=True))
            for t in np.linspace(0.0, 1.0, n + 1)]
