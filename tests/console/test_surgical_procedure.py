"""The separation-time procedure built from a surgical plan file (app.console.surgical_procedure):
its targets are the registered plan poses, every motion plans in sequence through the service's
own planning pipeline and reaches its target, the first motion needs real avoidance, and bad
plans are refused with a clear message."""

from __future__ import annotations

import copy
import itertools
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.bridge.base import TrackingLimits
from app.console.surgical_procedure import (
    CLEAR_DEG,
    ClearPosition,
    Confirmation,
    Motion,
    ProcedureError,
    ProcedureRun,
    ToolPose,
    build_procedure,
    load_procedure,
    procedure_from_text,
    reached,
)
from app.service.models import JointGoal, PoseGoal
from app.service.options import ServiceOptions
from app.service.planning import PlanComputer, PlanInputs
from robot_description.collision import RobotCollisionChecker, samples_for_segment
from robot_description.errors import PlanError, RegistrationError
from robot_description.kinematics import rpy_matrix
from robot_description.parameters import ARM_NAMES, load_parameters
from robot_description.path_check import check_path
from robot_description.plan_file import load_plan
from robot_description.presets import preset_state
from robot_description.registration import RegistrationLimits

PARAMS = load_parameters()
ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "plans" / "mandible_reconstruction.json"


def _doc() -> dict:
    return json.loads(EXAMPLE.read_text())


def _active(arm: str) -> tuple[str, ...]:
    return tuple(j.name for j in PARAMS.arm(arm).joints if not j.passive)


def test_the_targets_are_the_registered_plan_poses_and_carrying_motions_are_their_own() -> None:
    plan = load_plan(EXAMPLE)
    proc = build_procedure(plan, str(EXAMPLE))
    assert [s.title[:2] for s in proc.steps] == ["1.", "2.", "3.", "4.", "5."]
    assert proc.registration.summary() == plan.registration.summary()
    motions = proc.motions
    assert len(motions) == 12 and {m.arm for m in motions} == set(ARM_NAMES)
    poses = [m for m in motions if isinstance(m.target, ToolPose)]
    used = {(m.target.plan_step, m.arm) for m in poses}
    assert used == {(s.name, a) for s in plan.steps for a in s.arms}  # every target, no other
    for m in poses:
        np.testing.assert_array_equal(m.target.pose, plan.step(m.target.plan_step)
                                      .target(m.arm).pose)
        goal = m.target.goal()
        assert goal["kind"] == "pose"
        np.testing.assert_allclose(goal["position_m"], m.target.pose[:3, 3], atol=1e-12)
        R = rpy_matrix(tuple(math.radians(a) for a in goal["rpy_deg"]))
        np.testing.assert_allclose(R, m.target.pose[:3, :3], atol=1e-9)
        PoseGoal.model_validate(goal)  # the service's goal model accepts it
    for m in motions:
        if isinstance(m.target, ClearPosition):
            g = m.target.goal()
            assert (g["j2_deg"], g["j3_deg"]) == pytest.approx(CLEAR_DEG[m.arm])
            JointGoal.model_validate(g)
    # Steps 2 and 5 carry the bone segments in motions of their own, after the fixing.
    carrying = [(k, a) for k, a in proc.actions if isinstance(a, Motion) and a.carrying]
    assert [(k, a.arm, a.target.plan_step) for k, a in carrying  # type: ignore[union-attr]
            ] == [(1, "left", "reduce_segments"), (1, "right", "reduce_segments"),
                  (2, "middle", "place_implant"), (4, "left", "fix_left")]
    step2 = proc.steps[1].actions
    fixed = step2.index(Confirmation("Left end effector fixed to the left bone segment"))
    assert isinstance(step2[fixed - 1], Motion) and step2[fixed - 1].arm == "left"
    assert all(isinstance(a, Motion) and a.carrying for a in step2[-2:])
    # Confirmations say what is confirmed.
    texts = [a.text for _, a in proc.actions if isinstance(a, Confirmation)]
    assert "Implant nailed to the right bone segment" in texts and len(texts) == 8
    assert all(len(t.split()) >= 4 for t in texts)


def _sim_tracking() -> TrackingLimits:
    """The simulated bridge's tracking limits at its defaults (app.bridge.sim.SimOptions)."""
    names = [n for a in ARM_NAMES for n in _active(a)]
    return TrackingLimits({n: (2e-4 if "lift" in n else math.radians(0.1)) for n in names},
                          1.0 / 200.0, {n: math.inf for n in names})


def _dense_collides(checker: RobotCollisionChecker, state: dict[str, float], arm: str,
                    path: np.ndarray) -> bool:
    """Independent of path_check: the path sampled every 0.1 deg / 0.5 mm, each sample checked."""
    names = _active(arm)
    states: list[dict[str, float]] = []
    for a, b in itertools.pairwise(path):
        seg = samples_for_segment(dict(zip(names, a, strict=True)),
                                  dict(zip(names, b, strict=True)), math.radians(0.1), 0.0005,
                                  PARAMS)
        states += [{**state, **s} for s in (seg[1:] if states else seg)]
    return checker.check_trajectory(states, stop_at_first=True).in_collision


def test_every_motion_plans_in_sequence_reaches_its_target_and_the_first_avoids_the_left_arm(
        ) -> None:
    proc = load_procedure(EXAMPLE)
    checker = RobotCollisionChecker(PARAMS)
    checker.set_environment({})
    computer = PlanComputer(PARAMS, ServiceOptions(), checker)
    state = preset_state(PARAMS, "paper_v_a")  # where the simulated robot starts
    passive = {k: v for k, v in state.items() if "passive" in k}
    tracking = _sim_tracking()
    for k, m in enumerate(proc.motions):
        goal = (PoseGoal.model_validate(m.target.goal()) if isinstance(m.target, ToolPose)
                else JointGoal.model_validate(m.target.goal()))
        active = {n: v for n, v in state.items() if "passive" not in n}
        out = computer.compute(PlanInputs(m.arm, goal, 0.25, None, active, passive, (),
                                          tracking, ServiceOptions().calibration_margin_m))
        plan = out.plan
        assert plan.verification.passed and plan.verification.certified, (k, m.label)
        path = plan.joint_path if plan.joint_path is not None else None
        assert path is not None and path.shape[1] == 6
        if k == 0:
            # The middle arm folds in while the left arm stands in its way (the paper's V.A):
            # the straight joint-space motion collides, the planned one goes round.
            assert m.arm == "middle" and isinstance(m.target, ClearPosition)
            straight = np.vstack([path[0], path[-1]])
            rep = check_path(checker, m.arm, state, straight)
            assert rep.in_collision and not rep.certified
            assert any("left" in a or "left" in b for a, b in rep.first_collision_pairs)
            assert _dense_collides(checker, state, m.arm, straight)
            assert len(path) > 2 and plan.planner.length_rad > np.linalg.norm(
                straight[1, 1:3] - straight[0, 1:3]) + 1e-3
            assert check_path(checker, m.arm, state, path).certified
            assert not _dense_collides(checker, state, m.arm, path)
        state = {**state, **dict(zip(_active(m.arm), map(float, path[-1]), strict=True))}
        ok, off = reached(PARAMS, m, state)
        assert ok, (k, m.label, off)
        assert not checker.check(state).in_collision, (k, m.label)


def test_reached_judges_the_tool_pose_and_the_joints() -> None:
    proc = load_procedure(EXAMPLE)
    pose_motion = next(m for m in proc.motions if isinstance(m.target, ToolPose))
    clear_motion = proc.motions[0]
    from robot_description.kinematics import solve_ik
    sol = solve_ik(PARAMS, pose_motion.arm, pose_motion.target.pose).elbow_down
    state = {**preset_state(PARAMS, "paper_v_a"), **sol.as_dict()}  # type: ignore[union-attr]
    assert reached(PARAMS, pose_motion, state)[0]
    state[f"{pose_motion.arm}_j1_lift"] += 0.002  # 2 mm up: not there
    ok, off = reached(PARAMS, pose_motion, state)
    assert not ok and off.startswith("2.00 mm")
    state[f"{pose_motion.arm}_j1_lift"] -= 0.002
    state[f"{pose_motion.arm}_j6_wrist_roll"] += math.radians(1.0)  # 1 deg about the tool axis
    ok, off = reached(PARAMS, pose_motion, state)
    assert not ok and off.endswith("1.00 deg off")
    s = preset_state(PARAMS, "paper_v_a")
    s["middle_j2_shoulder"], s["middle_j3_elbow"] = map(math.radians, CLEAR_DEG["middle"])
    assert reached(PARAMS, clear_motion, s)[0]
    s["middle_j3_elbow"] += math.radians(0.2)
    assert not reached(PARAMS, clear_motion, s)[0]


def test_a_plan_with_a_bad_fiducial_or_above_the_configured_limit_is_refused() -> None:
    doc = _doc()
    doc["fiducials"][3]["robot_mm"][2] += 6.0  # angle_R measured 6 mm off
    with pytest.raises(RegistrationError,
                       match=r"registration refused: FRE .* mm RMS.*angle_R above the single-"
                             r"fiducial limit 3 mm; check fiducial angle_R"):
        procedure_from_text(json.dumps(doc), "upload.json")
    # The example's FRE (0.21 mm) passes the defaults and is refused under a 0.1 mm limit.
    assert load_procedure(EXAMPLE).registration.fre_rms_mm == pytest.approx(0.21, abs=0.01)
    with pytest.raises(RegistrationError, match=r"FRE 0\.21 mm RMS.*RMS above the limit 0\.1 mm"):
        load_procedure(EXAMPLE, RegistrationLimits(max_rms_mm=0.1))


def test_a_plan_that_does_not_fit_the_procedure_is_refused_naming_what() -> None:
    doc = _doc()
    doc["steps"] = [s for s in doc["steps"] if s["name"] != "fix_left"]
    with pytest.raises(ProcedureError, match=r"lacks targets .* needs: fix_left \(left\); "
                                             r"it has grasp_segments \(left, right\)"):
        procedure_from_text(json.dumps(doc), "x")
    doc = _doc()
    doc["steps"][2]["targets"]["right"] = copy.deepcopy(doc["steps"][1]["targets"]["right"])
    with pytest.raises(ProcedureError, match=r"does not use: place_implant \(right\)"):
        procedure_from_text(json.dumps(doc), "x")
    doc = _doc()
    doc["steps"].append({"name": "extra", "targets": doc["steps"][0]["targets"]})
    with pytest.raises(ProcedureError, match=r"does not use: extra \(left, right\)"):
        procedure_from_text(json.dumps(doc), "x")
    with pytest.raises(PlanError, match="NaN is not a number"):
        procedure_from_text(EXAMPLE.read_text().replace("560.0", "NaN", 1), "x")


def test_actions_are_done_in_order_until_complete() -> None:
    run = ProcedureRun(load_procedure(EXAMPLE))
    n = len(run.procedure.actions)
    assert n == 20
    cur = run.current()
    assert cur is not None and cur[0] == 0 and cur[1] == 0 and not run.complete
    with pytest.raises(ProcedureError, match="action 2 is not the current one"):
        run.done(1)
    for k in range(n):
        run.done(k, f"note {k}")
        assert run.is_done(k)
        with pytest.raises(ProcedureError):
            run.done(k)
    assert run.complete and run.current() is None and run.notes[3] == "note 3"


def test_a_pose_goal_needs_a_proper_rotation() -> None:
    bad = np.eye(4)
    bad[:3, :3] = np.diag([1.0, 1.0, -1.0])  # a reflection
    with pytest.raises(ProcedureError, match="rotation is not proper"):
        ToolPose(bad, "x").goal()
    good = np.eye(4)
    good[:3, :3] = Rotation.from_euler("xyz", [10, 90, 0], degrees=True).as_matrix()  # gimbal
    g = ToolPose(good, "x").goal()
    np.testing.assert_allclose(rpy_matrix(tuple(math.radians(a) for a in g["rpy_deg"])),
                               good[:3, :3], atol=1e-9)


def test_a_plan_with_an_unreachable_target_is_refused_when_the_robot_is_given() -> None:
    doc = _doc()
    doc["steps"][2]["targets"]["middle"]["position_mm"][0] += 1000.0  # 1 m off in the image
    text = json.dumps(doc)
    assert procedure_from_text(text, "x").plan_name  # the plan itself is well formed
    with pytest.raises(ProcedureError, match=r"cannot reach: place_implant \(middle\): "
                                             r"elbow_up: .*; elbow_down: ") as info:
        procedure_from_text(text, "x", params=PARAMS)
    # mm like the rest of the console, not the IK's own "0.750500 m ... reach 0.570000 m"
    # (issue 13 defect 5)
    why = str(info.value)
    assert re.search(r"\d+ mm from the J2 axis, beyond the reach \d+ mm", why), why
    assert not re.search(r"\d m\b", why), why
    assert load_procedure(EXAMPLE, params=PARAMS).motions  # the example's targets all reach
