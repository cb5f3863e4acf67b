"""The console's guided procedure (paper section V.B) is feasible in sequence: every motion
plans with the other two arms as obstacles (5 mm margin), and every goal passes the 3D check."""

from __future__ import annotations

import math

import numpy as np

import planner
from app.console.procedure import SEPARATION_TIME_PROCEDURE
from robot_description.collision import RobotCollisionChecker
from robot_description.extraction import planar_scene
from robot_description.parameters import ARM_NAMES, load_parameters
from robot_description.presets import preset_state


def test_every_motion_of_the_procedure_plans_from_where_the_previous_one_ended() -> None:
    params = load_parameters()
    state = preset_state(params, "paper_v_a")
    checker = RobotCollisionChecker(params)
    motions = [m for step in SEPARATION_TIME_PROCEDURE for m in step.motions]
    assert len(SEPARATION_TIME_PROCEDURE) == 5 and len(motions) >= 5
    assert {m.arm for m in motions} == set(ARM_NAMES)
    for m in motions:
        arm, obstacles, start = planar_scene(params, state, m.arm)
        goal = np.radians([m.j2_deg, m.j3_deg])
        res = planner.plan(arm, obstacles, start, goal, planner.PlannerOptions(clearance=0.005))
        assert res.ok, (m, res.message)
        state = dict(state)
        state[f"{m.arm}_j2_shoulder"], state[f"{m.arm}_j3_elbow"] = goal
        report = checker.check(state)
        assert not report.in_collision and report.cross_arm_distance > 0.02, (m, report)
    # The middle arm carries the implant to the paper's target on the way.
    assert any(m.arm == "middle" and math.isclose(m.j2_deg, -32.13) for m in motions)
