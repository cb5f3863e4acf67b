"""The kinematic tree of the robot (links, joints, joint origins) built from RobotParams.

One tree is shared by the URDF generator and the own forward kinematics, so both describe the
same robot. Frames follow URDF: a joint's origin is given in its parent link's frame, the joint
moves along/about ``axis`` in the joint (= child link) frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from robot_description.parameters import ArmParams, RobotParams

WORLD = "world"
"""Name of the root link (the robot frame)."""

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class JointSpec:
    """One URDF joint.

    Attributes:
        name: Joint name, e.g. ``"middle_j2_shoulder"``.
        kind: ``"fixed"``, ``"prismatic"`` or ``"revolute"``.
        parent, child: Link names.
        xyz: Origin translation in the parent link frame [m].
        rpy: Origin rotation (roll, pitch, yaw, URDF convention Rz Ry Rx) [rad].
        axis: Unit motion axis in the child frame (``(0, 0, 0)`` for fixed joints).
    """

    name: str
    kind: Literal["fixed", "prismatic", "revolute"]
    parent: str
    child: str
    xyz: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 = (0.0, 0.0, 0.0)


def link_names(arm: str, passive_kind: str) -> tuple[str, ...]:
    """Link names of one arm in chain order (base first, tool frame last)."""
    passive = (
        () if passive_kind == "prismatic" else (f"{arm}_passive_link1", f"{arm}_passive_link2")
    )
    implant = (f"{arm}_implant",) if arm == "middle" else ()
    return (
        f"{arm}_base",
        f"{arm}_carriage",
        f"{arm}_upper_arm",
        f"{arm}_forearm",
        f"{arm}_wrist_yaw_link",
        f"{arm}_wrist_pitch_link",
        f"{arm}_wrist_roll_link",
        *passive,
        f"{arm}_end_effector",
        f"{arm}_tool",
        *implant,
    )


def arm_joints(arm: ArmParams) -> tuple[JointSpec, ...]:
    """The joints of one arm, from the world link to the tool frame, in chain order.

    Geometry (lengths [m]): the J2 axis is the column axis; J2 sits ``column.height +
    column.carriage_height`` above the base at zero lift; J3 is ``upper_arm.length`` along the
    upper arm and ``upper_arm.thickness + forearm.elbow_gap`` higher (forearm above the upper
    arm); J4 is ``forearm.wrist_axis`` along the forearm at the forearm's bottom; J5 and J6
    meet at the wrist centre ``wrist.drop`` below J4; the passive joint is ``wrist.roll_length``
    along the tool axis (+X) from the wrist centre; the tool point is ``end_effector.length``
    further.
    """
    n = arm.name
    m, c, u, f = arm.mount, arm.column, arm.upper_arm, arm.forearm
    w, e = arm.wrist, arm.end_effector
    y, z = (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    joints = [
        JointSpec(f"{n}_mount", "fixed", WORLD, f"{n}_base", (m.x, m.y, m.z), (0.0, 0.0, m.yaw)),
        JointSpec(f"{n}_j1_lift", "prismatic", f"{n}_base", f"{n}_carriage", (0.0, 0.0, c.height),
                  axis=z),
        JointSpec(f"{n}_j2_shoulder", "revolute", f"{n}_carriage", f"{n}_upper_arm",
                  (0.0, 0.0, c.carriage_height), axis=z),
        JointSpec(f"{n}_j3_elbow", "revolute", f"{n}_upper_arm", f"{n}_forearm",
                  (u.length, 0.0, u.thickness + f.elbow_gap), axis=z),
        JointSpec(f"{n}_j4_wrist_yaw", "revolute", f"{n}_forearm", f"{n}_wrist_yaw_link",
                  (f.wrist_axis, 0.0, 0.0), axis=z),
        JointSpec(f"{n}_j5_wrist_pitch", "revolute", f"{n}_wrist_yaw_link",
                  f"{n}_wrist_pitch_link", (0.0, 0.0, -w.drop), axis=y),
        JointSpec(f"{n}_j6_wrist_roll", "revolute", f"{n}_wrist_pitch_link",
                  f"{n}_wrist_roll_link", (0.0, 0.0, 0.0), axis=(1.0, 0.0, 0.0)),
    ]
    roll = f"{n}_wrist_roll_link"
    at_passive = (w.roll_length, 0.0, 0.0)
    if arm.passive_kind == "prismatic":
        joints.append(JointSpec(f"{n}_passive_slide", "prismatic", roll, f"{n}_end_effector",
                                at_passive, axis=(1.0, 0.0, 0.0)))
    else:
        chain = [roll, f"{n}_passive_link1", f"{n}_passive_link2", f"{n}_end_effector"]
        for k, (ax, vec) in enumerate(
            (("x", (1.0, 0.0, 0.0)), ("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0)))
        ):
            joints.append(JointSpec(f"{n}_passive_r{ax}", "revolute", chain[k], chain[k + 1],
                                    at_passive if k == 0 else (0.0, 0.0, 0.0), axis=vec))
    joints.append(JointSpec(f"{n}_tool_joint", "fixed", f"{n}_end_effector", f"{n}_tool",
                            (e.length, 0.0, 0.0)))
    if n == "middle":
        joints.append(JointSpec(f"{n}_implant_joint", "fixed", f"{n}_tool", f"{n}_implant",
                                (0.0, 0.0, 0.0)))
    return tuple(joints)


def robot_joints(params: RobotParams) -> tuple[JointSpec, ...]:
    """All joints of the robot, arm by arm in ARM_NAMES order (parents before children)."""
    return tuple(j for arm in params.arms.values() for j in arm_joints(arm))


def robot_links(params: RobotParams) -> tuple[str, ...]:
    """All link names: the world link, then each arm's links in chain order."""
    return (
        WORLD,
        *(n for arm in params.arms.values() for n in link_names(arm.name, arm.passive_kind)),
    )
