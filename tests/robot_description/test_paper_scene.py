"""The paper's experiment (section V.A) on our model: a detour round the left arm, checked in 3D."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import plan
from planner.certify import SegmentChecker
from robot_description.collision import RobotCollisionChecker
from robot_description.extraction import planar_scene
from robot_description.kinematics import forward_kinematics, solve_ik, tool_link
from robot_description.parameters import load_parameters
from robot_description.presets import PAPER_TARGET_DEG, preset_names, preset_state

PARAMS = load_parameters()


def _states(state: dict[str, float], path: np.ndarray, n: int = 120) -> list[dict[str, float]]:
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    out = []
    for t in np.linspace(0.0, s[-1], n):
        q = dict(state)
        q["middle_j2_shoulder"] = float(np.interp(t, s, path[:, 0]))
        q["middle_j3_elbow"] = float(np.interp(t, s, path[:, 1]))
        out.append(q)
    return out


def test_the_target_pose_has_the_papers_ik_solution() -> None:
    state = preset_state(PARAMS, "paper_v_a")
    target = dict(state)
    target["middle_j2_shoulder"], target["middle_j3_elbow"] = np.radians(PAPER_TARGET_DEG)
    pose = forward_kinematics(PARAMS, target)[tool_link("middle")]
    angles = [np.degrees(s.values[1:3]) for s in solve_ik(PARAMS, "middle", pose).solutions]
    assert any(np.allclose(a, PAPER_TARGET_DEG, atol=1e-6) for a in angles)


def test_left_arm_blocks_the_straight_motion_and_the_plan_goes_round_it() -> None:
    state = preset_state(PARAMS, "paper_v_a")
    arm, obstacles, start = planar_scene(PARAMS, state, "middle")
    goal = np.radians(PAPER_TARGET_DEG)
    assert any(o.tag.startswith("left") for o in obstacles)
    checker = SegmentChecker(arm, obstacles)
    assert not checker.segment_free(start, goal)
    result = plan(arm, obstacles, start, goal).raise_for_status()
    # The detour: the upper arm turns past the goal angle, then back (the paper's Fig. 14).
    assert result.path[:, 0].min() < goal[0] - math.radians(2)
    collider = RobotCollisionChecker(PARAMS)
    straight = collider.check_trajectory(_states(state, np.stack([start, goal])))
    assert straight.first_collision_index is not None
    assert any("left" in a or "left" in b for a, b in straight.first_collision_pairs)
    avoid = collider.check_trajectory(_states(state, result.path))
    assert avoid.first_collision_index is None and avoid.min_distance > 0


@pytest.mark.parametrize("name", preset_names())
def test_presets_are_collision_free(name: str) -> None:
    assert not RobotCollisionChecker(PARAMS).check(preset_state(PARAMS, name)).in_collision
