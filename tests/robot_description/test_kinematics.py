"""Tests for kinematics.py: own FK vs yourdfpy, IK round trips, failure reasons, C-space maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_description.errors import InvalidPose, UnknownName
from robot_description.generate import URDF_DIR
from robot_description.kinematics import (
    IKFailure,
    IKSolution,
    arm_forward_kinematics,
    cspace_frame,
    forward_kinematics,
    planar_arm,
    solve_ik,
    to_cspace,
)
from robot_description.parameters import ARM_NAMES, load_parameters

yourdfpy = pytest.importorskip("yourdfpy")

PARAMS = load_parameters()
ALL_JOINTS = [j for arm in PARAMS.arms.values() for j in arm.joints]
_SETTINGS = settings(max_examples=60, deadline=None,
                     suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def urdf() -> yourdfpy.URDF:
    return yourdfpy.URDF.load(str(URDF_DIR / "robot.urdf"), load_meshes=False)


def _joint_values(draw: st.DrawFn, joints: list, j5_margin: float = 0.0) -> dict[str, float]:
    out = {}
    for j in joints:
        lo, hi = j.lower, j.upper
        if j.name.endswith("j5_wrist_pitch"):
            lo, hi = lo + j5_margin, hi - j5_margin
        out[j.name] = draw(st.floats(lo, hi, allow_nan=False))
    return out


@st.composite
def robot_values(draw: st.DrawFn) -> dict[str, float]:
    return _joint_values(draw, ALL_JOINTS)


@given(values=robot_values())
@_SETTINGS
def test_own_fk_matches_yourdfpy_for_every_link(urdf: yourdfpy.URDF, values: dict) -> None:
    urdf.update_cfg(values)
    own = forward_kinematics(PARAMS, values)
    assert set(own) == set(urdf.link_map)
    for link, T in own.items():
        # yourdfpy composes rotations with ~1e-8 round-off (seen at the passive joints).
        np.testing.assert_allclose(T, urdf.get_transform(link, "world"), atol=1e-7, err_msg=link)


@st.composite
def arm_values(draw: st.DrawFn) -> tuple[str, dict[str, float]]:
    arm = draw(st.sampled_from(ARM_NAMES))
    # Keep J5 away from +-90 deg (wrist singularity), and J3 away from 0 (branches coincide).
    values = _joint_values(draw, list(PARAMS.arm(arm).joints), j5_margin=math.radians(1.0))
    j3 = values[f"{arm}_j3_elbow"]
    if abs(j3) < 1e-3:
        values[f"{arm}_j3_elbow"] = 1e-3
    return arm, values


def _assert_pose_close(A: np.ndarray, B: np.ndarray) -> None:
    np.testing.assert_allclose(A[:3, 3], B[:3, 3], atol=1e-9)
    np.testing.assert_allclose(A[:3, :3], B[:3, :3], atol=1e-9)


@given(case=arm_values())
@_SETTINGS
def test_fk_of_ik_is_the_pose_on_both_branches(case: tuple[str, dict[str, float]]) -> None:
    arm, values = case
    target = forward_kinematics(PARAMS, values)[f"{arm}_tool"]
    passive = {n: v for n, v in values.items() if "passive" in n}
    result = solve_ik(PARAMS, arm, target, passive)
    own_branch = "elbow_up" if values[f"{arm}_j3_elbow"] > 0 else "elbow_down"
    sol = result.branch(own_branch)
    assert isinstance(sol, IKSolution), sol
    np.testing.assert_allclose(sol.values, [values[n] for n in sol.joint_names], atol=1e-7)
    for entry in (result.elbow_up, result.elbow_down):
        if isinstance(entry, IKSolution):
            assert all(PARAMS.arm(arm).joint(n).contains(v) for n, v in entry.as_dict().items())
            _assert_pose_close(forward_kinematics(PARAMS, entry.as_dict())[f"{arm}_tool"], target)
        else:
            assert entry.kind == "joint_limit"  # reachable pose: only limits can fail


@pytest.mark.parametrize("arm", ARM_NAMES)
def test_both_branches_solve_a_central_pose(arm: str) -> None:
    q = {f"{arm}_j1_lift": 0.12, f"{arm}_j2_shoulder": 0.4, f"{arm}_j3_elbow": 1.1,
         f"{arm}_j4_wrist_yaw": -0.5, f"{arm}_j5_wrist_pitch": 0.3, f"{arm}_j6_wrist_roll": 0.2}
    target = forward_kinematics(PARAMS, q)[f"{arm}_tool"]
    result = solve_ik(PARAMS, arm, target)
    assert len(result.solutions) == 2
    up, down = result.elbow_up, result.elbow_down
    assert up["j3_elbow"] == pytest.approx(1.1) and down["j3_elbow"] == pytest.approx(-1.1)
    for sol in result.solutions:
        _assert_pose_close(forward_kinematics(PARAMS, sol.as_dict())[f"{arm}_tool"], target)


def test_paper_target_gives_the_paper_joint_angles() -> None:
    """Section V.A: the middle arm's target P has (J2, J3) = (-32.13, 130.18) deg."""
    q = {"middle_j1_lift": 0.15, "middle_j2_shoulder": math.radians(-32.13),
         "middle_j3_elbow": math.radians(130.18), "middle_j4_wrist_yaw": math.radians(-60.0),
         "middle_j5_wrist_pitch": math.radians(20.0), "middle_j6_wrist_roll": 0.0}
    target = forward_kinematics(PARAMS, q)["middle_tool"]
    sol = solve_ik(PARAMS, "middle", target).elbow_up
    assert isinstance(sol, IKSolution)
    assert math.degrees(sol["j2_shoulder"]) == pytest.approx(-32.13, abs=1e-9)
    assert math.degrees(sol["j3_elbow"]) == pytest.approx(130.18, abs=1e-9)
    assert sol["j1_lift"] == pytest.approx(0.15)


def _tool_at(arm: str, xy: tuple[float, float], lift: float = 0.1) -> np.ndarray:
    """Tool pose whose wrist centre is at planar (x, y) [m] of the arm's C-space frame."""
    zero = arm_forward_kinematics(PARAMS, arm, {f"{arm}_j1_lift": lift})
    C = cspace_frame(PARAMS, arm)
    W = np.linalg.inv(C) @ zero[f"{arm}_wrist_roll_link"]
    W[0, 3], W[1, 3] = xy
    M = np.linalg.inv(zero[f"{arm}_wrist_roll_link"]) @ zero[f"{arm}_tool"]
    return C @ W @ M


def test_unreachable_poses_give_the_reason() -> None:
    far = solve_ik(PARAMS, "middle", _tool_at("middle", (0.58, 0.0)))
    assert isinstance(far.elbow_up, IKFailure) and far.elbow_up.kind == "out_of_reach"
    assert far.elbow_down.kind == "out_of_reach"  # type: ignore[union-attr]
    assert "beyond the reach l1 + a2 = 0.570000 m" in far.elbow_up.message
    near = solve_ik(PARAMS, "left", _tool_at("left", (0.03, 0.02)))
    assert near.solutions == () and near.elbow_up.kind == "too_close"  # type: ignore[union-attr]
    edge = solve_ik(PARAMS, "middle", _tool_at("middle", (0.57, 0.0)))  # fully stretched
    assert len(edge.solutions) == 2


def test_out_of_limit_pose_names_the_joint() -> None:
    high = solve_ik(PARAMS, "middle", _tool_at("middle", (0.4, 0.1), lift=0.35))
    for entry in (high.elbow_up, high.elbow_down):
        assert isinstance(entry, IKFailure) and entry.kind == "joint_limit"
        assert entry.joint == "middle_j1_lift" and entry.value == pytest.approx(0.35)
        assert entry.message == "middle_j1_lift = 0.35 m outside its limits [0, 0.3] m"
    # Behind the shoulder: elbow_up would need J2 = -185 deg (= 175 deg), beyond +-170 deg.
    a = math.radians(-152.7)
    xy = (0.4527 * math.cos(a), 0.4527 * math.sin(a))
    back = solve_ik(PARAMS, "middle", _tool_at("middle", xy))
    up = back.elbow_up
    assert isinstance(up, IKFailure) and up.joint == "middle_j2_shoulder"
    assert up.message.startswith("middle_j2_shoulder = 174.9")
    assert up.message.endswith("deg outside its limits [-170, 170] deg")
    assert isinstance(back.elbow_down, IKSolution)


@pytest.mark.parametrize(
    ("target", "match"),
    [
        (np.full((4, 4), np.nan), "NaN or inf"),
        (np.eye(3), r"shape \(4, 4\)"),
        ([[1, 0, 0, np.inf], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "NaN or inf"),
        (np.diag([2.0, 1.0, 1.0, 1.0]), "orthonormal"),
        (np.diag([-1.0, 1.0, 1.0, 1.0]), "det"),
        ([["a"] * 4] * 4, "4x4 array of numbers"),
    ],
)
def test_malformed_targets_are_rejected(target: object, match: str) -> None:
    with pytest.raises(InvalidPose, match=match):
        solve_ik(PARAMS, "middle", target)  # type: ignore[arg-type]


def test_bad_names_and_passive_values() -> None:
    with pytest.raises(UnknownName, match="valid: \\('middle', 'left', 'right'\\)"):
        solve_ik(PARAMS, "centre", np.eye(4))
    with pytest.raises(UnknownName, match="not a passive joint"):
        solve_ik(PARAMS, "left", np.eye(4), {"passive_slide": 0.0})
    with pytest.raises(InvalidPose, match="outside its limits"):
        solve_ik(PARAMS, "middle", np.eye(4), {"passive_slide": 0.5})
    with pytest.raises(InvalidPose, match="finite"):
        forward_kinematics(PARAMS, {"left_j2_shoulder": math.nan})
    with pytest.raises(UnknownName, match="unknown joint"):
        forward_kinematics(PARAMS, {"left_j9": 0.0})


@pytest.mark.parametrize("arm", ARM_NAMES)
def test_planar_arm_and_cspace_frame(arm: str) -> None:
    pa = planar_arm(PARAMS, arm)
    assert (pa.l1, pa.w1, pa.l2, pa.w2) == (0.32, 0.07, 0.28, 0.06)
    np.testing.assert_allclose(pa.limits, [[-math.radians(170), math.radians(170)]] * 2)
    m = PARAMS.arm(arm).mount
    C = cspace_frame(PARAMS, arm)
    np.testing.assert_allclose(C[:2, 3], [m.x, m.y], atol=1e-12)
    np.testing.assert_allclose(C[:2, 0], [math.cos(m.yaw), math.sin(m.yaw)], atol=1e-12)
    # The elbow and J4 axis land where the planar model puts them.
    t1, t2 = 0.7, -1.2
    frames = forward_kinematics(PARAMS, {f"{arm}_j2_shoulder": t1, f"{arm}_j3_elbow": t2})
    elbow = to_cspace(PARAMS, arm, frames[f"{arm}_forearm"][:3, 3])[0]
    np.testing.assert_allclose(elbow[:2], [pa.l1 * math.cos(t1), pa.l1 * math.sin(t1)],
                               atol=1e-12)
    tip = to_cspace(PARAMS, arm, (frames[f"{arm}_forearm"] @ [pa.l2, 0, 0, 1])[:3])[0]
    np.testing.assert_allclose(
        tip[:2], elbow[:2] + pa.l2 * np.array([math.cos(t1 + t2), math.sin(t1 + t2)]), atol=1e-12
    )
