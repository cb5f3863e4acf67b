"""Tests for pose_target.py: the console's full-pose target and its IK candidates.

Oracles independent of the code under test: scipy's Rotation for roll/pitch/yaw and
quaternions; yourdfpy's joint transforms of the generated URDF for the forward kinematics (as
tests/robot_description/test_ik_all.py, multiplied along the chain here); tests/oracle.py's
brute-force planar geometry for the collision verdict.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import collides
from scipy.spatial.transform import Rotation

from app.console.pose_target import (
    PoseTarget,
    _goal_scene,
    assess_pose,
    matrix_of_wxyz,
    rpy_of,
    wxyz_of,
)
from robot_description.extraction import planar_scene
from robot_description.generate import URDF_DIR
from robot_description.kinematics import rpy_matrix
from robot_description.parameters import load_parameters
from robot_description.presets import preset_state
from robot_description.zones import Zone

yourdfpy = pytest.importorskip("yourdfpy")

PARAMS = load_parameters()
ARM = "middle"
STATE = preset_state(PARAMS, "paper_v_a")
ACTIVE = tuple(j.name for j in PARAMS.arm(ARM).joints if not j.passive)
DEG = math.radians


@pytest.fixture(scope="module")
def urdf() -> Iterator[yourdfpy.URDF]:
    yield yourdfpy.URDF.load(str(URDF_DIR / "robot.urdf"), load_meshes=False)


def _urdf_tool(urdf: yourdfpy.URDF, values: dict[str, float]) -> np.ndarray:
    """(4, 4) world <- middle_tool by yourdfpy's joint transforms at ``values``."""
    by_child = {j.child: j for j in urdf.robot.joints}
    T, link = np.eye(4), f"{ARM}_tool"
    while link in by_child:
        j = by_child[link]
        q = float(values.get(j.name, 0.0)) if j.type != "fixed" else None
        T = urdf._forward_kinematics_joint(j, q=q)[0] @ T
        link = j.parent
    assert link == "world"
    return T


angles = st.floats(-math.pi, math.pi, allow_nan=False)
rpys = st.tuples(angles, st.floats(-math.pi / 2, math.pi / 2), angles)


@settings(max_examples=200, deadline=None)
@given(rpy=rpys)
def test_rpy_and_quaternion_agree_with_scipy(rpy: tuple[float, float, float]) -> None:
    R = Rotation.from_euler("xyz", rpy).as_matrix()  # extrinsic x, y, z: Rz Ry Rx
    np.testing.assert_allclose(rpy_matrix(rpy), R, atol=1e-12)
    np.testing.assert_allclose(rpy_matrix(tuple(rpy_of(R))), R, atol=1e-9)
    q = wxyz_of(R)
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    assert abs(abs(float(np.dot(q, [w, x, y, z]))) - 1.0) < 1e-9  # the same up to sign
    np.testing.assert_allclose(matrix_of_wxyz(q), R, atol=1e-9)
    target = PoseTarget.from_rpy((0.5, 0.0, 0.8), rpy)
    goal = target.service_goal()
    np.testing.assert_allclose(rpy_matrix(tuple(np.radians(goal["rpy_deg"]))), R, atol=1e-9)


def test_gimbal_lock_round_trips() -> None:
    for pitch in (math.pi / 2, -math.pi / 2):
        R = Rotation.from_euler("xyz", (0.3, pitch, -1.1)).as_matrix()
        r = rpy_of(R)
        assert r[0] == 0.0 and r[1] == pytest.approx(pitch)
        np.testing.assert_allclose(rpy_matrix(tuple(r)), R, atol=1e-9)


@pytest.mark.parametrize(("position", "rotation", "message"), [
    ((0.5, math.nan, 0.8), np.eye(3), "target position must be 3 finite numbers"),
    ((0.5, 0.0), np.eye(3), "target position must be 3 finite numbers"),
    ((0.5, 0.0, 0.8), np.diag([1.0, 1.0, -1.0]), "target orientation is not a rotation"),
    ((0.5, 0.0, 0.8), 2.0 * np.eye(3), "target orientation is not a rotation"),
])
def test_bad_targets_are_refused(position: tuple, rotation: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PoseTarget(np.array(position), rotation)
    with pytest.raises(ValueError, match="non-zero"):
        PoseTarget.from_wxyz((0.5, 0.0, 0.8), (0.0, 0.0, 0.0, 0.0))


configs = st.tuples(
    st.floats(0.0, 0.3),  # J1 [m]
    st.floats(DEG(-150.0), DEG(150.0)), st.floats(DEG(-150.0), DEG(150.0)),
    st.floats(DEG(-165.0), DEG(165.0)), st.floats(DEG(-85.0), DEG(85.0)),
    st.floats(DEG(-165.0), DEG(165.0)))


def _within_limits(q: tuple[float, ...]) -> bool:
    arm = PARAMS.arm(ARM)
    return all(arm.joint(n).contains(v) for n, v in zip(ACTIVE, q, strict=True))


@settings(max_examples=60, deadline=None)
@given(q=configs)
def test_every_candidate_reaches_the_pose_and_the_source_is_among_them(
        urdf: yourdfpy.URDF, q: tuple[float, ...]) -> None:
    assert _within_limits(q)  # the strategies stay inside the limits
    state = {**STATE, **dict(zip(ACTIVE, q, strict=True))}
    T = _urdf_tool(urdf, state)
    target = PoseTarget(T[:3, 3], T[:3, :3])
    a = assess_pose(PARAMS, STATE, ARM, target)
    solved = [c for c in a.candidates if c.joints is not None]
    assert solved, a.reason
    for c in solved:
        np.testing.assert_allclose(_urdf_tool(urdf, {**STATE, **c.joints}), T, atol=1e-9)
    assert any(np.allclose([c.joints[n] for n in ACTIVE], q, atol=1e-7) for c in solved)


def test_the_elbow_choice_keeps_only_that_branch(urdf: yourdfpy.URDF) -> None:
    state = dict(STATE)
    state[f"{ARM}_j2_shoulder"], state[f"{ARM}_j3_elbow"] = DEG(-20.0), DEG(60.0)
    T = _urdf_tool(urdf, state)
    target = PoseTarget(T[:3, 3], T[:3, :3])
    both = assess_pose(PARAMS, STATE, ARM, target, "auto")
    assert {c.branch for c in both.candidates} == {"elbow_up", "elbow_down"}
    for elbow in ("elbow_up", "elbow_down"):
        one = assess_pose(PARAMS, STATE, ARM, target, elbow)
        assert {c.branch for c in one.candidates} == {elbow}
        assert one.preferred is None or one.preferred.branch == elbow
        j3 = [c.joints[f"{ARM}_j3_elbow"] for c in one.candidates if c.joints]
        assert j3 and all((v >= 0) if elbow == "elbow_up" else (v <= 0) for v in j3)
    with pytest.raises(ValueError, match="elbow must be one of auto, elbow_up, elbow_down"):
        assess_pose(PARAMS, STATE, ARM, target, "sideways")


def test_an_unreachable_pose_names_the_joint_its_value_and_limit_in_mm(
        urdf: yourdfpy.URDF) -> None:
    state = dict(STATE)
    state[f"{ARM}_j1_lift"] = 0.35  # 50 mm above the lift's upper limit
    T = _urdf_tool(urdf, state)
    a = assess_pose(PARAMS, STATE, ARM, PoseTarget(T[:3, 3], T[:3, :3]))
    assert not a.ok and a.preferred is None
    assert a.reason == ("elbow_up and elbow_down: middle_j1_lift needs 350.0 mm, limit "
                        "[0.0, 300.0] mm")
    far = assess_pose(PARAMS, STATE, ARM, PoseTarget(np.array([3.0, 0.0, 0.8]), np.eye(3)))
    assert not far.ok
    assert "mm from the J2 axis, beyond the reach" in far.reason and " m " not in far.reason


@settings(max_examples=40, deadline=None)
@given(q=configs)
def test_the_planar_verdict_agrees_with_the_brute_force_oracle(
        urdf: yourdfpy.URDF, q: tuple[float, ...]) -> None:
    """Each candidate's verdict is the oracle's on the planar scene of its goal configuration
    (the lift and wrist at the goal), a keep-out zone included."""
    assert _within_limits(q)  # the strategies stay inside the limits
    state = {**STATE, **dict(zip(ACTIVE, q, strict=True))}
    T = _urdf_tool(urdf, state)
    zone = Zone.model_validate({"id": "z1", "created_at": "2026-12-17T00:00:00Z", "zone": {
        "shape": "cylinder", "center_m": [0.45, -0.15, 0.9], "radius_m": 0.05,
        "height_m": 0.4}})
    a = assess_pose(PARAMS, STATE, ARM, PoseTarget(T[:3, 3], T[:3, :3]), zones=(zone,))
    for c in a.candidates:
        if c.joints is None:
            continue
        goal = {**STATE, **c.joints}
        parm, obstacles, _ = planar_scene(PARAMS, goal, ARM)
        _, with_zone = _goal_scene(PARAMS, goal, ARM, (zone,))
        assert len(with_zone) >= len(obstacles)
        t1, t2 = c.q2
        assert c.ok == (not collides(parm, with_zone, float(t1), float(t2))), c


def test_the_ghost_candidate_is_the_one_the_clearance_ladder_reaches_first() -> None:
    """elbow_down is nearer the current joints but 16 mm from the left arm, elbow_up 76 mm:
    at the service's 20 mm rung only elbow_up is a valid goal, so the ghost shows it; with a
    0 mm margin the nearer one."""
    goal = dict(STATE)
    goal[f"{ARM}_j1_lift"] += 0.03
    goal[f"{ARM}_j2_shoulder"] -= 0.15
    goal[f"{ARM}_j3_elbow"] += 0.2
    goal[f"{ARM}_j4_wrist_yaw"] += 0.3
    goal[f"{ARM}_j5_wrist_pitch"] -= 0.2
    target = PoseTarget.of_tool(PARAMS, ARM, goal)
    a = assess_pose(PARAMS, STATE, ARM, target)
    gaps = {c.branch: c.clearance_m for c in a.candidates if c.ok}
    assert gaps["elbow_down"] < 0.02 < gaps["elbow_up"]
    assert a.preferred is not None and a.preferred.branch == "elbow_up"
    assert a.preferred.joints == pytest.approx({n: goal[n] for n in ACTIVE}, abs=1e-9)
    nearest = assess_pose(PARAMS, STATE, ARM, target, ladder_m=(0.0,))
    assert nearest.preferred is not None and nearest.preferred.branch == "elbow_down"


@settings(max_examples=30, deadline=None)
@given(lift=st.floats(0.0, 0.3), j2=st.floats(DEG(-60.0), DEG(60.0)),
       j3=st.floats(DEG(-90.0), DEG(90.0)), j4=st.floats(DEG(-20.0), DEG(20.0)))
def test_a_red_goal_is_red_in_the_scene_the_service_plans_in(
        lift: float, j2: float, j3: float, j4: float) -> None:
    """The service plans in the scene swept over the lift and wrist motion from the start; it
    contains the goal's, so a goal the preview calls colliding collides there too (brute-force
    oracle on the service's scene)."""
    goal = {**STATE, f"{ARM}_j1_lift": lift, f"{ARM}_j2_shoulder": j2, f"{ARM}_j3_elbow": j3,
            f"{ARM}_j4_wrist_yaw": STATE[f"{ARM}_j4_wrist_yaw"] + j4}
    a = assess_pose(PARAMS, STATE, ARM, PoseTarget.of_tool(PARAMS, ARM, goal))
    for c in a.candidates:
        if c.joints is None or c.ok:
            continue
        moving = {n: v for n, v in c.joints.items()
                  if not n.endswith(("j2_shoulder", "j3_elbow")) and v != STATE[n]}
        parm, obstacles, _ = planar_scene(PARAMS, STATE, ARM, goal=moving or None)
        t1, t2 = c.q2
        assert collides(parm, obstacles, float(t1), float(t2)), c
