"""Tool-position IK with every joint but J2 and J3 held: the console's drag target.

The planar planner moves only J2 (shoulder) and J3 (elbow); J1 (lift), the wrist J4-J6 and the
passive joints stay where they are. Both J2 and J3 turn about vertical axes, so with the other
joints held the tool point keeps its height and, in the arm's planar C-space frame (origin on
the J2 axis, see kinematics.cspace_frame), moves as a two-link arm:

    p(t1, t2) = Rz(t1) [ (l1, 0) + Rz(t2) v ],   v = p(0, 0) - (l1, 0)

where ``v`` is the tool point's planar offset from the J3 axis in the forearm frame (it depends
on the held wrist and passive joints, and is found by forward kinematics at J2 = J3 = 0). With
``a = |v|`` and ``phi = atan2(v_y, v_x)`` the law of cosines gives the angle ``beta`` of ``v``
against the upper arm, ``cos(beta) = (r^2 - l1^2 - a^2) / (2 l1 a)`` for a target at distance
``r`` from the J2 axis, and then ``t2 = beta - phi`` and
``t1 = atan2(y, x) - atan2(a sin(beta), l1 + a cos(beta))``. Branch ``elbow_up`` takes
``beta >= 0``, ``elbow_down`` ``beta <= 0`` (the same as kinematics.solve_ik when the tool lies
on the forearm's axis, phi = 0). The two-link solve and the fitting of J2, J3 to their limits
are robot_description.two_link's, shared with kinematics.solve_ik. The tool's orientation
follows from the held joints; only its position is a target.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from robot_description.errors import InvalidPose
from robot_description.kinematics import (
    IKFailure,
    IKFailureKind,
    IKResult,
    IKSolution,
    arm_forward_kinematics,
    cspace_frame,
    tool_link,
)
from robot_description.parameters import RobotParams
from robot_description.two_link import BRANCHES, ReachFailure, fit_joint, solve_two_link
from robot_description.wrist import wrist_variant_of

HEIGHT_TOLERANCE_M = 5e-4
"""How far [m] a target may lie above or below the tool's fixed height and still count."""


def tool_position(params: RobotParams, arm_name: str,
                  joint_state: Mapping[str, float]) -> np.ndarray:
    """(3,) robot-frame position [m] of the arm's tool point at ``joint_state``."""
    arm = params.arm(arm_name)
    values = {n: float(joint_state.get(n, 0.0)) for n in arm.joint_names}
    return arm_forward_kinematics(params, arm_name, values)[tool_link(arm_name)][:3, 3].copy()


def solve_tool_position(
    params: RobotParams,
    arm_name: str,
    position: np.ndarray,
    joint_state: Mapping[str, float],
) -> IKResult:
    """(J2, J3) of both elbow branches that put the tool point at ``position``.

    Args:
        position: (3,) target tool point in the robot frame [m].
        joint_state: Full joint name -> value [m or rad]; the arm's J1, J4-J6 and passive joints
            are held at these values (missing ones are 0).

    Returns:
        IKResult; each solution's ``values`` are the arm's joints with J2 and J3 replaced.
        Failures: ``wrong_height`` (the target is off the tool's fixed height by more than
        HEIGHT_TOLERANCE_M), ``out_of_reach`` / ``too_close``, ``joint_limit``.

    Raises:
        InvalidPose: ``position`` is not 3 finite numbers. UnknownName: unknown arm.
    """
    arm = params.arm(arm_name)
    try:
        target = np.asarray(position, dtype=float).reshape(3)
    except (TypeError, ValueError) as exc:
        raise InvalidPose(f"tool position must be 3 numbers [m]: {exc}") from exc
    if not np.all(np.isfinite(target)):
        raise InvalidPose("tool position contains NaN or inf")
    n = arm.name
    j2_name, j3_name = f"{n}_j2_shoulder", f"{n}_j3_elbow"
    held = {name: float(joint_state.get(name, 0.0)) for name in arm.joint_names}
    held[j2_name] = held[j3_name] = 0.0
    Cinv = np.linalg.inv(cspace_frame(params, n, held[f"{n}_j1_lift"]))
    p0 = Cinv[:3, :3] @ tool_position(params, n, held) + Cinv[:3, 3]
    pt = Cinv[:3, :3] @ target + Cinv[:3, 3]
    l1 = arm.upper_arm.length
    v = p0[:2] - np.array([l1, 0.0])
    a, phi = float(np.hypot(*v)), float(math.atan2(v[1], v[0]))
    x, y = float(pt[0]), float(pt[1])
    wrist, singular = wrist_variant_of(held[f"{n}_j5_wrist_pitch"])

    def fail(kind: IKFailureKind, msg: str, distance: float, bound: float) -> IKResult:
        return IKResult(n, *(IKFailure(n, b, kind, msg, wrist=wrist,
                                       distance=distance, bound=bound) for b in BRANCHES))

    dz = float(pt[2] - p0[2])
    if abs(dz) > HEIGHT_TOLERANCE_M:
        return fail("wrong_height",
                    f"{n} tool height is fixed at z = {target[2] - dz:.4f} m by J1 and the wrist "
                    f"(target z = {target[2]:.4f} m); J2 and J3 only move it horizontally",
                    float(target[2]), float(target[2] - dz))
    planar = solve_two_link(l1, a, x, y, phi)
    if isinstance(planar, ReachFailure):
        r = planar.distance
        if planar.kind == "out_of_reach":
            return fail("out_of_reach", f"{n} tool target {r:.4f} m from the J2 axis is beyond "
                        f"the reach {planar.bound:.4f} m", r, planar.bound)
        return fail("too_close", f"{n} tool target {r:.4f} m from the J2 axis is inside the "
                    f"inner radius {planar.bound:.4f} m", r, planar.bound)
    j2, j3 = arm.joint("j2_shoulder"), arm.joint("j3_elbow")
    out: list[IKSolution | IKFailure] = []
    for branch, angles in zip(BRANCHES, planar, strict=True):
        (t1, bad1), (t2, bad2) = fit_joint(j2, angles.shoulder), fit_joint(j3, angles.elbow)
        if bad1 is not None or bad2 is not None:
            lim, q, msg = (j2, t1, bad1) if bad1 is not None else (j3, t2, bad2)
            out.append(IKFailure(n, branch, "joint_limit", str(msg), lim.name, q, lim.lower,
                                 lim.upper, wrist))
            continue
        values = dict(held)
        values[j2_name], values[j3_name] = t1, t2
        out.append(IKSolution(n, branch, arm.joint_names,
                              tuple(values[k] for k in arm.joint_names), wrist, singular))
    return IKResult(n, out[0], out[1])
