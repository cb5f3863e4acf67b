"""The console's pose target: a full tool pose (position and orientation), every IK candidate of
it (elbow branch x wrist solution, robot_description.kinematics.solve_ik_all), and each one
judged in the planner's planar model.

This is the console's quick preview only; the service decides (its own IK, the planner and the
certified 3D check). For each candidate the check is the planar one at the goal itself: the
signed clearance of the moving arm's two links at the goal's (J2, J3) to every obstacle the
other arms and the keep-out zones project into its plane, with the arm's lift and wrist as at
the goal (robot_description.planning_scene.planning_scene of the goal configuration, which
the service plans with too). The service plans the motion in a scene swept
over the whole lift and wrist motion, which contains this one (a larger band and a forearm
covering every wrist angle on the way), so a red ghost means the planner refuses that goal
too; a blue one only that the goal itself is free in the plane, not that a path exists or that
the 3D check passes.

Conventions: robot frame, metres and radians; orientations as 3x3 rotation matrices, roll /
pitch / yaw in the URDF convention R = Rz(yaw) Ry(pitch) Rx(roll) (kinematics.rpy_matrix, the
service's ``rpy_deg``), quaternions as viser's (w, x, y, z).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, cast, get_args

import numpy as np

from planner.distance import link_distances
from planner.obstacles import Obstacle, obstacle_arrays
from robot_description.kinematics import (
    IKFailure,
    IKSolution,
    forward_kinematics,
    rpy_matrix,
    solve_ik_all,
    tool_link,
)
from robot_description.parameters import ArmParams, JointLimits, RobotParams
from robot_description.planning_scene import planning_scene
from robot_description.zones import Zone

ElbowChoice = Literal["auto", "elbow_up", "elbow_down"]
ELBOW_CHOICES: tuple[str, ...] = get_args(ElbowChoice)
"""As the service's plan request: ``auto`` (every branch), or only ``elbow_up`` / ``elbow_down``."""

_ORTHO_TOL = 1e-6


def rpy_of(R: np.ndarray) -> np.ndarray:
    """(3,) roll, pitch, yaw [rad] of a (3, 3) rotation, R = Rz(yaw) Ry(pitch) Rx(roll).

    Pitch in [-pi/2, pi/2]; at pitch = +-pi/2 (roll and yaw about one axis) roll is 0 and yaw
    carries the whole turn, so ``rpy_matrix(rpy_of(R))`` is R to round-off everywhere.
    """
    R = np.asarray(R, dtype=float)
    c = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], c)
    if c < 1e-9:
        return np.array([0.0, pitch, math.atan2(-R[0, 1], R[1, 1])])
    return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z), w >= 0, of a (3, 3) rotation."""
    R = np.asarray(R, dtype=float)
    t = float(np.trace(R))
    if t > 0.0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    else:
        k = int(np.argmax(np.diag(R)))
        i, j = (k + 1) % 3, (k + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[k, k] - R[i, i] - R[j, j], 0.0))
        q = np.empty(4)
        q[0] = (R[j, i] - R[i, j]) / s
        q[1 + k] = 0.25 * s
        q[1 + i] = (R[i, k] + R[k, i]) / s
        q[1 + j] = (R[j, k] + R[k, j]) / s
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def matrix_of_wxyz(wxyz: Sequence[float] | np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a quaternion (w, x, y, z) (normalised here; not zero)."""
    q = np.asarray(wxyz, dtype=float).reshape(4)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"orientation quaternion must be finite and non-zero, got {q.tolist()}")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@dataclass(frozen=True)
class PoseTarget:
    """A target pose of an arm's tool frame (``<arm>_tool``) in the robot frame.

    Attributes:
        position: (3,) tool origin [m].
        rotation: (3, 3) tool orientation (robot frame <- tool frame).

    Raises:
        ValueError: a position that is not 3 finite numbers, or a rotation that is not a
            proper rotation (orthonormal, det +1, to 1e-6).
    """

    position: np.ndarray
    rotation: np.ndarray

    def __post_init__(self) -> None:
        p = np.array(self.position, dtype=float).reshape(-1)
        R = np.array(self.rotation, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"target position must be 3 finite numbers [m], got {p.tolist()}")
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise ValueError("target orientation must be a finite 3x3 rotation")
        err = float(np.max(np.abs(R.T @ R - np.eye(3))))
        if err > _ORTHO_TOL or np.linalg.det(R) < 0.0:
            raise ValueError(f"target orientation is not a rotation (max |R^T R - I| = "
                             f"{err:.3g})")
        p.setflags(write=False)
        R.setflags(write=False)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "rotation", R)

    @classmethod
    def from_rpy(cls, position: Sequence[float] | np.ndarray,
                 rpy: Sequence[float] | np.ndarray) -> PoseTarget:
        """From a position [m] and roll, pitch, yaw [rad] (R = Rz(yaw) Ry(pitch) Rx(roll))."""
        r = np.asarray(rpy, dtype=float).reshape(-1)
        if r.shape != (3,) or not np.all(np.isfinite(r)):
            raise ValueError(f"roll, pitch, yaw must be 3 finite numbers [rad], got {r.tolist()}")
        return cls(np.asarray(position, dtype=float), rpy_matrix(tuple(r)))

    @classmethod
    def from_wxyz(cls, position: Sequence[float] | np.ndarray,
                  wxyz: Sequence[float] | np.ndarray) -> PoseTarget:
        """From a position [m] and a quaternion (w, x, y, z), as a viser gizmo reports them."""
        return cls(np.asarray(position, dtype=float), matrix_of_wxyz(wxyz))

    @classmethod
    def of_tool(cls, params: RobotParams, arm: str,
                joint_state: Mapping[str, float]) -> PoseTarget:
        """The tool pose of ``arm`` at ``joint_state`` (joints [m or rad] by full name)."""
        names = params.arm(arm).joint_names
        T = forward_kinematics(params, {n: float(joint_state.get(n, 0.0)) for n in names})
        return cls(T[tool_link(arm)][:3, 3], T[tool_link(arm)][:3, :3])

    @property
    def rpy(self) -> np.ndarray:
        """(3,) roll, pitch, yaw [rad] (:func:`rpy_of`)."""
        return rpy_of(self.rotation)

    @property
    def wxyz(self) -> np.ndarray:
        """(4,) quaternion (w, x, y, z)."""
        return wxyz_of(self.rotation)

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform robot frame <- tool frame [m]."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position
        return T

    def with_position(self, position: Sequence[float] | np.ndarray) -> PoseTarget:
        """The same orientation at ``position`` [m]."""
        return PoseTarget(np.asarray(position, dtype=float), self.rotation)

    def service_goal(self) -> dict[str, object]:
        """The service's pose goal: ``{"kind": "pose", "position_m", "rpy_deg"}``."""
        return {"kind": "pose", "position_m": [float(v) for v in self.position],
                "rpy_deg": [math.degrees(float(a)) for a in self.rpy]}


@dataclass(frozen=True)
class PoseCandidate:
    """One IK candidate of a pose target.

    Attributes:
        branch: ``"elbow_up"`` or ``"elbow_down"``.
        wrist: ``"no_flip"`` (cos J5 >= 0) or ``"flip"`` (cos J5 <= 0).
        joints: The arm's six active joints J1..J6 by full name [m, rad], or None when the
            IK has no solution within the limits.
        ok: Reachable and, in the planar model, collision-free at the goal.
        reason: Why not, for the operator ("" when ok): the joint, its needed value and its
            limits (mm, deg), how far the target lies beyond the reach (mm), or what the arm
            hits.
        clearance_m: Planar clearance of the goal to the nearest obstacle [m] (nan without a
            solution, inf without obstacles).
    """

    branch: str
    wrist: str
    joints: Mapping[str, float] | None
    ok: bool
    reason: str
    clearance_m: float

    @property
    def label(self) -> str:
        """``"elbow_up"``, or ``"elbow_up (wrist flipped)"``."""
        return self.branch if self.wrist == "no_flip" else f"{self.branch} (wrist flipped)"

    @property
    def q2(self) -> np.ndarray | None:
        """(2,) (J2, J3) of the solution [rad], or None."""
        if self.joints is None:
            return None
        j = [v for n, v in self.joints.items() if n.endswith(("j2_shoulder", "j3_elbow"))]
        return np.array(j, dtype=float)


@dataclass(frozen=True)
class PoseAssessment:
    """A pose target and what each IK candidate makes of it.

    Attributes:
        arm: The moving arm.
        target: The pose.
        elbow: The elbow choice the candidates were limited to.
        candidates: In solve_ik_all's order (elbow_up no_flip, flip, elbow_down ...), only the
            chosen branch's unless ``elbow`` is ``"auto"``.
        preferred: The valid candidate the ghost shows, or None: the one the service's
            clearance ladder reaches first (the largest margin its planar goal clearance
            exceeds), of those the nearest the current (J2, J3), then the smallest motion of
            J1 and J4-J6.
    """

    arm: str
    target: PoseTarget
    elbow: str
    candidates: tuple[PoseCandidate, ...]
    preferred: PoseCandidate | None

    @property
    def ok(self) -> bool:
        """At least one candidate is reachable and collision-free (planar model)."""
        return self.preferred is not None

    @property
    def reason(self) -> str:
        """The candidates' verdicts for the panel, one per distinct verdict."""
        groups: dict[str, list[PoseCandidate]] = {}
        for c in self.candidates:
            text = f"free, {c.clearance_m * 1e3:.0f} mm clearance" if c.ok else c.reason
            groups.setdefault(text, []).append(c)
        if not groups:
            return "no IK candidate"
        return "; ".join(f"{candidates_text(cs)}: {text}" for text, cs in groups.items())

    def goals(self) -> dict[str, np.ndarray]:
        """Branch -> (2,) (J2, J3) [rad] for the map: per branch the preferred candidate if it
        is that branch's, else its first solution (valid or not)."""
        out: dict[str, np.ndarray] = {}
        order = ([self.preferred] if self.preferred is not None else []) + list(self.candidates)
        for c in order:
            if c.q2 is not None and c.branch not in out:
                out[c.branch] = c.q2
        return out

    def goal_valid(self) -> dict[str, bool]:
        """Branch -> whether the candidate :meth:`goals` shows for it is valid."""
        g = self.goals()
        return {b: any(c.ok and c.q2 is not None and np.array_equal(c.q2, q)
                       for c in self.candidates if c.branch == b) for b, q in g.items()}


def candidates_text(cands: Sequence[PoseCandidate]) -> str:
    """The candidates a verdict belongs to: ``"elbow_up and elbow_down"``, with ``"(wrist
    flipped)"`` or ``", either wrist solution"`` when that holds for every branch named."""
    pairs = [(c.branch, c.wrist) for c in cands]
    branches = list(dict.fromkeys(b for b, _ in pairs))
    wrists = {w for _, w in pairs}
    if set(pairs) != {(b, w) for b in branches for w in wrists}:
        return " and ".join(c.label for c in cands)
    names = " and ".join(branches)
    if wrists == {"no_flip", "flip"}:
        return f"{names}, either wrist solution"
    return names + (" (wrist flipped)" if wrists == {"flip"} else "")


def _display(lim: JointLimits, value: float) -> str:
    return f"{value * 1e3:.1f}" if lim.kind == "prismatic" else f"{math.degrees(value):.1f}"


def failure_text(arm: ArmParams, f: IKFailure) -> str:
    """An IK failure as the panel says it: mm for the lift and for distances, deg for angles."""
    if f.kind == "joint_limit" and f.joint is not None and f.value is not None:
        lim = arm.joint(f.joint)
        unit = "mm" if lim.kind == "prismatic" else "deg"
        return (f"{f.joint} needs {_display(lim, f.value)} {unit}, limit "
                f"[{_display(lim, lim.lower)}, {_display(lim, lim.upper)}] {unit}")
    if f.distance is not None and f.bound is not None:
        d, b = f.distance * 1e3, f.bound * 1e3
        if f.kind == "out_of_reach":
            return f"wrist centre {d:.0f} mm from the J2 axis, beyond the reach {b:.0f} mm"
        if f.kind == "too_close":
            return f"wrist centre {d:.0f} mm from the J2 axis, inside the inner radius {b:.0f} mm"
    return f.message


def _goal_scene(params: RobotParams, goal_state: Mapping[str, float], arm: str,
                zones: Sequence[Zone]) -> tuple[object, tuple[Obstacle, ...]]:
    """The planar arm and obstacles of ``arm`` at ``goal_state`` (its lift and wrist held
    there), keep-out zones over its band included."""
    scene = planning_scene(params, goal_state, arm, zones)
    return scene.arm, scene.obstacles


def _judge(parm: object, obstacles: Sequence[Obstacle], q: np.ndarray) -> tuple[bool, str, float]:
    """(ok, reason, clearance [m]) of the planar goal ``q`` (2,) [rad]."""
    if not obstacles:
        return True, "", math.inf
    a, b, r = obstacle_arrays(obstacles)
    upper, fore = link_distances(parm, a, b, q[None, :])  # type: ignore[arg-type]
    gaps = np.minimum(upper, fore)[0] - r
    k = int(np.argmin(gaps))
    gap = float(gaps[k])
    if gap <= 0.0:
        what = obstacles[k].tag or "an obstacle"
        link = "upper arm" if upper[0, k] - r[k] <= 0.0 else "forearm"
        return False, f"{link} collides with {what}", gap
    return True, "", gap


LADDER_M = (0.020, 0.010, 0.005, 0.002, 0.0)
"""The service's default clearance ladder [m] (app.service.options), for ranking candidates."""


def assess_pose(params: RobotParams, joint_state: Mapping[str, float], arm: str,
                target: PoseTarget, elbow: str = "auto", zones: Sequence[Zone] = (),
                ladder_m: Sequence[float] = LADDER_M) -> PoseAssessment:
    """Every IK candidate of ``target`` for ``arm`` at ``joint_state``, each judged.

    Args:
        joint_state: All joints (active and passive) [m or rad]; the passive ones are held.
        target: The tool pose.
        elbow: ``"auto"``, ``"elbow_up"`` or ``"elbow_down"`` (as the plan request).
        zones: The keep-out zones (robot frame).
        ladder_m: The clearance margins [m] the service will try, largest first (one for an
            explicit margin): they rank the valid candidates for the ghost.

    Raises:
        ValueError: an unknown elbow choice.
        robot_description.errors.RobotDescriptionError: a joint state the scene cannot be built
            from (missing joints, bad passive values).
    """
    if elbow not in ELBOW_CHOICES:
        raise ValueError(f"elbow must be one of {', '.join(ELBOW_CHOICES)}; got {elbow!r}")
    a = params.arm(arm)
    active = [j.name for j in a.joints if not j.passive]
    passive = {j.name: float(joint_state.get(j.name, 0.0)) for j in a.joints if j.passive}
    ik = solve_ik_all(params, arm, target.matrix(), passive=passive)
    current = np.array([float(joint_state[n]) for n in active])
    out: list[PoseCandidate] = []
    seen: list[np.ndarray] = []
    for c in ik.candidates:
        if elbow != "auto" and c.branch != elbow:
            continue
        if isinstance(c, IKFailure):
            out.append(PoseCandidate(c.branch, c.wrist, None, False, failure_text(a, c),
                                     math.nan))
            continue
        assert isinstance(c, IKSolution)
        q = np.array([float(c[n]) for n in active])
        if any(np.allclose(q, s, atol=1e-12, rtol=0.0) for s in seen):
            continue  # the other branch of a stretched or folded elbow: the same solution
        seen.append(q)
        joints = dict(zip(active, q.tolist(), strict=True))
        parm, obstacles = _goal_scene(params, {**joint_state, **joints}, arm, zones)
        ok, reason, gap = _judge(parm, obstacles, q[1:3])
        out.append(PoseCandidate(c.branch, c.wrist, joints, ok, reason, gap))
    valid = [c for c in out if c.ok and c.joints is not None]

    rungs = sorted((float(m) for m in ladder_m), reverse=True) or [0.0]

    def distance(c: PoseCandidate) -> tuple[int, float, float]:
        rung = next((k for k, m in enumerate(rungs) if c.clearance_m > m), len(rungs))
        q = np.array([c.joints[n] for n in active])  # type: ignore[index]
        d = np.abs(q - current)
        return rung, float(np.hypot(d[1], d[2])), float(d[[0, 3, 4, 5]].sum())

    preferred = min(valid, key=distance, default=None)
    return PoseAssessment(arm, target, elbow, tuple(out), preferred)


# -- the panel ------------------------------------------------------------------------------------
def md_escape(text: str) -> str:
    """``text`` shown literally in viser's markdown (joint names hold ``_``)."""
    return "".join(f"\\{c}" if c in "\\`*_{}[]()#+-.!|<>~" else c for c in text)


def _joint_values(params_arm: ArmParams, joints: Mapping[str, float]) -> str:
    """``"(J2 -32.1 deg, J3 130.2 deg; J1 100.0 mm, J4 -98.1, J5 90.0, J6 0.0 deg)"``: the
    planned joints first, then the lift and the wrist."""
    named = {k: (n, v) for k, (n, v) in enumerate(joints.items(), start=1)}

    def one(k: int) -> str:
        n, v = named[k]
        if params_arm.joint(n).kind == "prismatic":
            return f"J{k} {v * 1e3:.1f} mm"
        return f"J{k} {math.degrees(v):.1f}"
    rest = [one(k) for k in sorted(named) if k not in (2, 3)]
    return (f"({one(2)} deg, {one(3)} deg; {', '.join(rest)} deg)" if 2 in named and 3 in named
            else f"({', '.join(rest)})")


def describe_assessment(params: RobotParams, a: PoseAssessment,
                        joint_state: Mapping[str, float]) -> str:
    """The target's verdict for the panel (markdown): the ghost's candidate and its six joints,
    each candidate's verdict (the joint, value and limit of an unreachable one), and what the
    preview does not check."""
    arm = params.arm(a.arm)
    verdicts = md_escape(a.reason)
    if a.preferred is not None and a.preferred.joints is not None:
        c, joints = a.preferred, a.preferred.joints
        moved = [f"J{k}" for k, (n, v) in enumerate(joints.items(), start=1)
                 if k not in (2, 3) and abs(v - float(joint_state[n])) > 1e-4]
        lines = [f"**Target ok** - ghost: {md_escape(c.label)} "
                 f"{md_escape(_joint_values(arm, joints))}", verdicts]
        if moved:
            lines.append(f"This goal moves {', '.join(moved)} too; the map shows them where "
                         "they are now.")
        lines.append("Quick planar check of the goal only: the service plans the motion and "
                     "checks it in 3D.")
        return "  \n".join(lines)
    return ("<span style='color:#c00'>**Target not reachable collision-free**</span>  \n"
            + verdicts)


def trajectory_si(traj: Mapping[str, object]) -> tuple[list[str], np.ndarray]:
    """(joint names, (K, J) positions [m, rad]) of a GET /api/plans/{id}/trajectory answer,
    whose columns are in deg (revolute) and m (the lift)."""
    names = [str(n) for n in cast(Iterable[object], traj["joint_names"])]
    units = [str(u) for u in cast(Iterable[object], traj["units"])]
    rows = np.asarray(traj["positions"], dtype=float).reshape(-1, len(names))
    for k, unit in enumerate(units):
        if unit == "deg":
            rows[:, k] = np.radians(rows[:, k])
        elif unit != "m":
            raise ValueError(f"unknown unit {unit!r} of {names[k]}")
    return names, rows
