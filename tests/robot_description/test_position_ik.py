"""solve_tool_position against forward kinematics (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_description.errors import InvalidPose
from robot_description.kinematics import IKSolution
from robot_description.parameters import ARM_NAMES, load_parameters
from robot_description.position_ik import solve_tool_position, tool_position
from robot_description.presets import preset_state

PARAMS = load_parameters()
STATE = preset_state(PARAMS, "paper_v_a")
LIM = math.radians(165.0)


@settings(max_examples=150, deadline=None)
@given(arm=st.sampled_from(ARM_NAMES), t1=st.floats(-LIM, LIM), t2=st.floats(-LIM, LIM),
       wrist=st.floats(-1.5, 1.5), pitch=st.floats(0.2, 1.5))
def test_both_branches_reach_the_target_and_one_is_the_source(
        arm: str, t1: float, t2: float, wrist: float, pitch: float) -> None:
    state = dict(STATE)
    state[f"{arm}_j2_shoulder"], state[f"{arm}_j3_elbow"] = t1, t2
    state[f"{arm}_j4_wrist_yaw"], state[f"{arm}_j5_wrist_pitch"] = wrist, pitch
    target = tool_position(PARAMS, arm, state)
    ik = solve_tool_position(PARAMS, arm, target, state)
    assert ik.solutions, (ik.elbow_up, ik.elbow_down)
    found = []
    for sol in ik.solutions:
        got = dict(state) | sol.as_dict()
        np.testing.assert_allclose(tool_position(PARAMS, arm, got), target, atol=1e-9)
        for name in sol.joint_names:  # only J2 and J3 changed
            if not name.endswith(("j2_shoulder", "j3_elbow")):
                assert got[name] == state[name]
        found.append((sol[f"{arm}_j2_shoulder"], sol[f"{arm}_j3_elbow"]))
    assert any(abs(a - t1) < 1e-7 and abs(b - t2) < 1e-7 for a, b in found), found


def test_height_reach_and_bad_input_are_refused_with_reasons() -> None:
    p = tool_position(PARAMS, "middle", STATE)
    up = solve_tool_position(PARAMS, "middle", p + np.array([0, 0, 0.01]), STATE).elbow_up
    assert not isinstance(up, IKSolution) and up.kind == "wrong_height"
    assert "height" in up.message
    far = solve_tool_position(PARAMS, "middle", p + np.array([5.0, 0, 0]), STATE).elbow_down
    assert not isinstance(far, IKSolution) and far.kind == "out_of_reach"
    for bad in ([math.nan, 0, 0], [0, 0], "x"):
        with pytest.raises(InvalidPose):
            solve_tool_position(PARAMS, "middle", bad, STATE)  # type: ignore[arg-type]


def test_the_paper_target_round_trips() -> None:
    from robot_description.presets import PAPER_TARGET_DEG
    state = dict(STATE)
    state["middle_j2_shoulder"], state["middle_j3_elbow"] = map(math.radians, PAPER_TARGET_DEG)
    ik = solve_tool_position(PARAMS, "middle", tool_position(PARAMS, "middle", state), STATE)
    sol = ik.elbow_up
    assert isinstance(sol, IKSolution)
    assert math.degrees(sol["j2_shoulder"]) == pytest.approx(PAPER_TARGET_DEG[0], abs=1e-6)
    assert math.degrees(sol["j3_elbow"]) == pytest.approx(PAPER_TARGET_DEG[1], abs=1e-6)
