"""Forward and analytic inverse kinematics of the three arms (numpy, 4x4 homogeneous transforms).

Conventions: all poses are 4x4 transforms in the robot frame (``world`` link), lengths in
metres, angles in radians. Joint values are addressed by full joint name
(e.g. ``"middle_j2_shoulder"``); a joint that is not given is 0.

IK of one arm (``solve_ik_all``, ``solve_ik``): the wrist is spherical (J5, J6 axes meet at the
wrist centre on the J4 axis), so with the passive joints held at given values the target tool
pose fixes the wrist-centre frame ``W = T_target @ inv(M)`` (``M``: wrist roll link -> tool,
through the passive joints). Then ``J1 = W_z - W_z(q = 0)``; the J4 axis point in the arm's
planar C-space frame gives (J2, J3) by the two-link law of cosines with link lengths ``l1`` and
``forearm.wrist_axis`` (robot_description.two_link, both elbow branches); and
``R_W = Rz(J2 + J3 + J4) Ry(J5) Rx(J6)`` in the arm frame gives the wrist angles, two
solutions for a generic R (robot_description.wrist: ``no_flip`` with cos(J5) >= 0, ``flip``
with cos(J5) <= 0), one family at J5 = +-90 deg. Every revolute value is fitted to its limits
by two_link.fit_angle.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from planner.arm import PlanarArm
from robot_description.errors import InvalidPose, UnknownName
from robot_description.parameters import ArmParams, RobotParams
from robot_description.structure import WORLD, JointSpec, arm_joints, robot_joints
from robot_description.two_link import BRANCHES, Branch, ReachFailure, fit_joint, solve_two_link
from robot_description.wrist import WRIST_VARIANTS, WristVariant, split_singular, wrist_solutions

# BRANCHES (from two_link): ``elbow_up`` has J3 (planner theta2) >= 0, ``elbow_down`` J3 <= 0.
# WRIST_VARIANTS (from wrist): ``no_flip`` has cos(J5) >= 0, ``flip`` cos(J5) <= 0.

_ORTHO_TOL = 1e-6


def rotation_about(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """(3, 3) rotation about a unit axis [rad] (Rodrigues, written out: FK runs it for every
    joint of every verification sample)."""
    x, y, z = (float(a) for a in axis)
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def rpy_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    """(3, 3) URDF roll-pitch-yaw rotation Rz(yaw) Ry(pitch) Rx(roll) [rad]."""
    r, p, y = rpy
    return (rotation_about((0, 0, 1), y) @ rotation_about((0, 1, 0), p)
            @ rotation_about((1, 0, 0), r))


@lru_cache(maxsize=4096)
def _origin_of(rpy: tuple[float, ...], xyz: tuple[float, ...]) -> np.ndarray:
    """(4, 4) joint origin transform, computed once per origin (read-only: shared)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix((rpy[0], rpy[1], rpy[2]))
    T[:3, 3] = xyz
    T.setflags(write=False)
    return T


def _origin(j: JointSpec) -> np.ndarray:
    return _origin_of(tuple(map(float, j.rpy)), tuple(map(float, j.xyz)))


def joint_transform(j: JointSpec, q: float) -> np.ndarray:
    """(4, 4) parent-link -> child-link transform of joint ``j`` at value ``q`` [m or rad]."""
    T = _origin(j)
    if j.kind == "revolute":
        M = np.eye(4)
        M[:3, :3] = rotation_about(j.axis, q)
        return T @ M
    if j.kind == "prismatic":
        M = np.eye(4)
        M[:3, 3] = np.asarray(j.axis) * q
        return T @ M
    return T.copy()


def _check_values(values: Mapping[str, float], valid: set[str]) -> None:
    for name, v in values.items():
        if name not in valid:
            raise UnknownName(f"unknown joint {name!r}; valid: {sorted(valid)}")
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise InvalidPose(f"joint {name} value must be a finite number, got {v!r}")


def _fk(joints: tuple[JointSpec, ...], values: Mapping[str, float]) -> dict[str, np.ndarray]:
    moving = {j.name for j in joints if j.kind != "fixed"}
    _check_values(values, moving)
    frames = {WORLD: np.eye(4)}
    for j in joints:
        frames[j.child] = frames[j.parent] @ joint_transform(j, float(values.get(j.name, 0.0)))
    return frames


def forward_kinematics(
    params: RobotParams, values: Mapping[str, float] | None = None
) -> dict[str, np.ndarray]:
    """Pose of every link of every arm.

    Args:
        values: Joint name -> value [m or rad]; missing joints are 0.

    Returns:
        Link name -> (4, 4) transform robot frame <- link frame (includes ``"world"``).

    Raises:
        UnknownName: a joint name the robot does not have.
        InvalidPose: a NaN/inf joint value.
    """
    return _fk(robot_joints(params), values or {})


def arm_forward_kinematics(
    params: RobotParams, arm: str, values: Mapping[str, float] | None = None
) -> dict[str, np.ndarray]:
    """Like ``forward_kinematics`` for the links of one arm only (plus ``"world"``)."""
    return _fk(arm_joints(params.arm(arm)), values or {})


def tool_link(arm: str) -> str:
    """Name of the link whose pose IK solves for (the tool point, ``"<arm>_tool"``)."""
    return f"{arm}_tool"


def planar_arm(params: RobotParams, arm_name: str) -> PlanarArm:
    """The planner's two-link model of an arm: l1, w1, l2, w2 [m] and J2/J3 limits [rad]."""
    arm = params.arm(arm_name)
    j2, j3 = arm.joint("j2_shoulder"), arm.joint("j3_elbow")
    return PlanarArm(
        l1=arm.upper_arm.length,
        w1=arm.upper_arm.width,
        l2=arm.forearm.length,
        w2=arm.forearm.width,
        limits=((j2.lower, j2.upper), (j3.lower, j3.upper)),
    )


def cspace_frame(params: RobotParams, arm_name: str, lift: float = 0.0) -> np.ndarray:
    """(4, 4) transform robot frame <- the arm's planar C-space frame.

    Origin on the J2 axis at the bottom face of the upper arm for lift ``lift`` [m]; +X is the
    arm's zero direction (J2 = J3 = 0), +Z up. A robot-frame point p maps to planar (x, y) as
    ``(inv(T) @ [p, 1])[:2]``.
    """
    if not math.isfinite(lift):
        raise InvalidPose(f"lift must be finite, got {lift!r}")
    params.arm(arm_name)  # raises UnknownName for a bad arm
    frames = arm_forward_kinematics(params, arm_name, {f"{arm_name}_j1_lift": lift})
    return frames[f"{arm_name}_upper_arm"].copy()


def to_cspace(params: RobotParams, arm_name: str, points: np.ndarray) -> np.ndarray:
    """Map robot-frame points (N, 3) [m] to the arm's planar frame (N, 3): (x, y, height)."""
    T = np.linalg.inv(cspace_frame(params, arm_name))
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class IKSolution:
    """One IK solution of one arm.

    Attributes:
        arm: Arm name.
        branch: ``"elbow_up"`` (J3 >= 0) or ``"elbow_down"`` (J3 <= 0).
        joint_names: Full joint names, chain order (active J1-J6, then passive).
        values: Joint values [m or rad], same order; passive joints as given.
        wrist: Wrist solution: ``"no_flip"`` (cos(J5) >= 0) or ``"flip"`` (cos(J5) <= 0).
        wrist_singular: J5 = +-90 deg (J4 and J6 axes aligned): only ``J4 - sign(sin J5) J6``
            is fixed by the pose; this solution keeps J6 as near 0 as J4's limits allow.
    """

    arm: str
    branch: Branch
    joint_names: tuple[str, ...]
    values: tuple[float, ...]
    wrist: WristVariant = "no_flip"
    wrist_singular: bool = False

    @property
    def ok(self) -> bool:
        """Always True (a solution); IKFailure.ok is False."""
        return True

    def as_dict(self) -> dict[str, float]:
        """Joint name -> value [m or rad]."""
        return dict(zip(self.joint_names, self.values, strict=True))

    def __getitem__(self, name: str) -> float:
        """Value of the joint with full name or suffix ``name`` (e.g. ``"j2_shoulder"``)."""
        for n, v in zip(self.joint_names, self.values, strict=True):
            if name in (n, n.removeprefix(f"{self.arm}_")):
                return v
        raise UnknownName(f"no joint {name!r}; valid: {self.joint_names}")


IKFailureKind = Literal["out_of_reach", "too_close", "joint_limit", "wrong_height"]
"""Why a branch has no IK solution (IKFailure.kind)."""


@dataclass(frozen=True)
class IKFailure:
    """Why a branch (and wrist solution) has no solution.

    Attributes:
        kind: ``"out_of_reach"`` (wrist centre farther than l1 + a2), ``"too_close"``
            (nearer than |l1 - a2|), ``"joint_limit"``, or ``"wrong_height"`` (a tool position
            whose height J2 and J3 cannot change; see robot_description.position_ik).
        message: Human-readable reason (names the joint, value and limits for joint_limit).
        joint: Full joint name for ``"joint_limit"``, else None.
        value, lower, upper: The offending value and its limits [m or rad] (joint_limit only;
            a revolute value is reported as its principal angle in (-pi, pi]).
        wrist: The wrist solution the failure belongs to (``"no_flip"`` or ``"flip"``).
        distance, bound: For ``out_of_reach`` / ``too_close``: the wrist centre's (or tool
            point's) distance from the J2 axis and the reach it exceeds or the inner radius it
            is inside [m]; for ``wrong_height``: the target's height and the tool's fixed
            height [m]. None otherwise.
    """

    arm: str
    branch: Branch
    kind: IKFailureKind
    message: str
    joint: str | None = None
    value: float | None = None
    lower: float | None = None
    upper: float | None = None
    wrist: WristVariant = "no_flip"
    distance: float | None = None
    bound: float | None = None

    @property
    def ok(self) -> bool:
        """Always False."""
        return False


@dataclass(frozen=True)
class IKResult:
    """IK of one arm: one entry per branch (solution or failure)."""

    arm: str
    elbow_up: IKSolution | IKFailure
    elbow_down: IKSolution | IKFailure

    @property
    def solutions(self) -> tuple[IKSolution, ...]:
        """The branches that have a solution."""
        return tuple(b for b in (self.elbow_up, self.elbow_down) if isinstance(b, IKSolution))

    def branch(self, name: Branch) -> IKSolution | IKFailure:
        """The entry of branch ``name``."""
        if name not in BRANCHES:
            raise UnknownName(f"unknown branch {name!r}; valid: {BRANCHES}")
        return self.elbow_up if name == "elbow_up" else self.elbow_down


@dataclass(frozen=True)
class IKCandidates:
    """Every IK candidate of one arm's tool pose: elbow branch x wrist solution.

    Attributes:
        arm: Arm name.
        candidates: A solution or a failure per candidate, in the order (elbow_up, no_flip),
            (elbow_up, flip), (elbow_down, no_flip), (elbow_down, flip); without the ``flip``
            entries when ``wrist_singular`` (the flip is then part of the no_flip family).
        wrist_singular: The pose needs J5 = +-90 deg (J4 and J6 axes aligned).
    """

    arm: str
    candidates: tuple[IKSolution | IKFailure, ...]
    wrist_singular: bool

    @property
    def solutions(self) -> tuple[IKSolution, ...]:
        """The candidates that are solutions, in candidate order, without repeats.

        Two candidates repeat when all their joint values agree to 1e-12 (both elbow branches
        at a fully stretched or folded elbow, J3 = 0 or +-180 deg).
        """
        out: list[IKSolution] = []
        for c in self.candidates:
            if isinstance(c, IKSolution) and not any(
                    max(abs(a - b) for a, b in zip(c.values, o.values, strict=True)) <= 1e-12
                    for o in out):
                out.append(c)
        return tuple(out)

    @property
    def failures(self) -> tuple[IKFailure, ...]:
        """The candidates that failed, in candidate order."""
        return tuple(c for c in self.candidates if isinstance(c, IKFailure))

    def candidate(self, branch: Branch, wrist: WristVariant) -> IKSolution | IKFailure | None:
        """The entry of (``branch``, ``wrist``); None for ``"flip"`` when ``wrist_singular``."""
        if branch not in BRANCHES:
            raise UnknownName(f"unknown branch {branch!r}; valid: {BRANCHES}")
        if wrist not in WRIST_VARIANTS:
            raise UnknownName(f"unknown wrist solution {wrist!r}; valid: {WRIST_VARIANTS}")
        return next((c for c in self.candidates if c.branch == branch and c.wrist == wrist),
                    None)

    def as_result(self) -> IKResult:
        """The ``no_flip`` entries as an IKResult (what ``solve_ik`` returns)."""
        up, down = (self.candidate(b, "no_flip") for b in BRANCHES)
        assert up is not None and down is not None  # no_flip is always a candidate
        return IKResult(self.arm, up, down)


def _as_pose(target: object) -> np.ndarray:
    try:
        T = np.array(target, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidPose(f"target pose must be a 4x4 array of numbers: {exc}") from exc
    if T.shape != (4, 4):
        raise InvalidPose(f"target pose must have shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InvalidPose("target pose contains NaN or inf")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=_ORTHO_TOL):
        raise InvalidPose(f"target pose last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > _ORTHO_TOL or np.linalg.det(R) < 0:
        raise InvalidPose(
            f"target rotation must be orthonormal with det +1 (max |R^T R - I| = {err:.3g})"
        )
    return T


def _passive_values(arm: ArmParams, passive: Mapping[str, float] | None) -> dict[str, float]:
    names = [j.name for j in arm.joints if j.passive]
    given = dict(passive or {})
    out: dict[str, float] = {}
    for key, v in given.items():
        full = key if key in names else f"{arm.name}_{key}"
        if full not in names:
            raise UnknownName(f"{key!r} is not a passive joint of {arm.name}; valid: {names}")
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise InvalidPose(f"passive joint {full} value must be finite, got {v!r}")
        lim = arm.joint(full)
        if not lim.contains(float(v)):
            raise InvalidPose(
                f"passive joint {full} = {v} outside its limits [{lim.lower}, {lim.upper}]"
            )
        out[full] = float(v)
    return {n: out.get(n, 0.0) for n in names}


def _reach_message(arm: str, f: ReachFailure) -> str:
    return (f"{arm} wrist centre at {f.distance:.6f} m from the J2 axis: "
            + (f"beyond the reach l1 + a2 = {f.bound:.6f} m" if f.kind == "out_of_reach"
               else f"inside the inner radius |l1 - a2| = {f.bound:.6f} m"))


def solve_ik_all(
    params: RobotParams,
    arm_name: str,
    target: np.ndarray,
    passive: Mapping[str, float] | None = None,
) -> IKCandidates:
    """Analytic IK of ``arm_name``'s tool frame: both elbow branches x both wrist solutions.

    Args:
        target: (4, 4) desired pose of the ``"<arm>_tool"`` link in the robot frame [m].
        passive: Passive joint values (full name or suffix) [m or rad]; missing ones are 0.

    Returns:
        IKCandidates: per candidate a solution (joint values fitted to the limits by
        two_link.fit_angle) or the reason it has none: ``out_of_reach`` / ``too_close`` (all
        candidates), or ``joint_limit`` naming the first joint in chain order that cannot
        take its value. ``.solutions`` are the poses' solutions the joint limits allow.

    Raises:
        InvalidPose: target not a finite 4x4 rigid transform, or bad passive values.
        UnknownName: unknown arm or passive joint name.
    """
    arm = params.arm(arm_name)
    T = _as_pose(target)
    pas = _passive_values(arm, passive)
    n = arm.name
    joints = arm_joints(arm)
    # Wrist roll link -> tool transform through the passive joints (constant for this IK call).
    frames = _fk(joints, pas)
    roll_link, tool = f"{n}_wrist_roll_link", tool_link(n)
    M = np.linalg.inv(frames[roll_link]) @ frames[tool]
    W = T @ np.linalg.inv(M)
    # Express the wrist-centre frame in the arm's C-space frame at zero lift.
    C0 = cspace_frame(params, n, 0.0)
    Wc = np.linalg.inv(C0) @ W
    # The roll link lies before the passive joints: its zero-pose frame ignores them.
    zero = np.linalg.inv(C0) @ frames[roll_link]
    lift = float(Wc[2, 3] - zero[2, 3])
    wrist = wrist_solutions(Wc[:3, :3])
    planar = solve_two_link(arm.upper_arm.length, arm.forearm.wrist_axis,
                            float(Wc[0, 3]), float(Wc[1, 3]))
    names = arm.joint_names
    lims = arm.joints[:6]
    out: list[IKSolution | IKFailure] = []
    for k, branch in enumerate(BRANCHES):
        for w in wrist.variants:
            if isinstance(planar, ReachFailure):
                out.append(IKFailure(n, branch, planar.kind, _reach_message(n, planar),
                                     wrist=w.variant, distance=planar.distance,
                                     bound=planar.bound))
                continue
            t1, t2 = planar[k].shoulder, planar[k].elbow
            raw = [lift, t1, t2, w.yaw - t1 - t2, w.pitch, w.roll]
            if wrist.singular:
                split = split_singular(raw[3], wrist.sign, lims[3], lims[5])
                if split is None:
                    lim, (value, msg) = lims[3], fit_joint(lims[3], raw[3])
                    out.append(IKFailure(
                        n, branch, "joint_limit",
                        f"{msg}; at J5 = {math.degrees(w.pitch):+.0f} deg J4 and J6 share one "
                        "axis and no split of the angle fits both", lim.name, value, lim.lower,
                        lim.upper, w.variant))
                    continue
                raw[3], raw[5] = split
            values: list[float] = []
            failure: IKFailure | None = None
            for lim, q in zip(lims, raw, strict=True):
                value, msg = fit_joint(lim, q)
                if msg is not None:
                    failure = IKFailure(n, branch, "joint_limit", msg, lim.name, value,
                                        lim.lower, lim.upper, w.variant)
                    break
                values.append(value)
            if failure is not None:
                out.append(failure)
                continue
            values += [pas[nm] for nm in names[6:]]
            out.append(IKSolution(n, branch, names, tuple(values), w.variant, wrist.singular))
    return IKCandidates(n, tuple(out), wrist.singular)


def solve_ik(
    params: RobotParams,
    arm_name: str,
    target: np.ndarray,
    passive: Mapping[str, float] | None = None,
) -> IKResult:
    """Analytic IK of ``arm_name``'s tool frame for both elbow branches, wrist ``no_flip``.

    The ``no_flip`` entries of ``solve_ik_all`` (J5 in [-90, 90] deg); ``solve_ik_all`` also
    has the ``flip`` wrist solutions.

    Args:
        target: (4, 4) desired pose of the ``"<arm>_tool"`` link in the robot frame [m].
        passive: Passive joint values (full name or suffix) [m or rad]; missing ones are 0.

    Returns:
        IKResult with a solution or a reason per branch.

    Raises:
        InvalidPose: target not a finite 4x4 rigid transform, or bad passive values.
        UnknownName: unknown arm or passive joint name.
    """
    return solve_ik_all(params, arm_name, target, passive).as_result()
