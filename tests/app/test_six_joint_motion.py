"""Motions that move J1 to J6 together (issue 12): a pose goal that needs the lift and the
wrist, planned, executed on the simulated bridge and checked with the URDF's FK; a lift that
brings another arm into the moving arm's band; the paper experiment still plans."""

from __future__ import annotations

import dataclasses
import itertools
import math
import warnings
from collections.abc import Iterator

import numpy as np
import pytest
from live_server import Server
from scipy.spatial.transform import Rotation

import planner
from app.bridge.base import TrackingLimits
from app.service.models import PoseGoal
from app.service.options import ServiceOptions
from app.service.planning import PlanComputer, PlanInputs
from robot_description.collision import RobotCollisionChecker, samples_for_segment
from robot_description.extraction import planar_scene
from robot_description.generate import URDF_DIR
from robot_description.kinematics import forward_kinematics
from robot_description.parameters import load_parameters
from robot_description.path_check import check_path
from robot_description.presets import PAPER_TARGET_DEG, preset_state

yourdfpy = pytest.importorskip("yourdfpy")

TOKEN = "six-joint-token"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
PARAMS = load_parameters()
ARM = "middle"
NAMES = tuple(j.name for j in PARAMS.arm(ARM).joints if not j.passive)
DEG = math.radians


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("six"), TOKEN)
    yield s
    s.stop()


def _pose_goal(state: dict[str, float]) -> tuple[dict, np.ndarray]:
    """The HTTP pose goal of the middle tool at ``state``, and that pose (4, 4)."""
    T = forward_kinematics(PARAMS, state)[f"{ARM}_tool"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    return {"kind": "pose", "position_m": T[:3, 3].tolist(), "rpy_deg": rpy.tolist()}, T


def test_pose_goal_moving_the_lift_and_the_wrist_plans_executes_and_reaches_the_pose(
        srv: Server) -> None:
    c = srv.client
    start = c.get("/api/state").json()
    q0 = {**start["positions"], **start["passive"]}
    goal_state = dict(q0)
    goal_state[f"{ARM}_j1_lift"] += 0.040
    goal_state[f"{ARM}_j2_shoulder"] += DEG(-8.0)
    goal_state[f"{ARM}_j3_elbow"] += DEG(8.0)
    goal_state[f"{ARM}_j4_wrist_yaw"] += DEG(15.0)
    goal_state[f"{ARM}_j5_wrist_pitch"] += DEG(-10.0)
    goal_state[f"{ARM}_j6_wrist_roll"] += DEG(25.0)
    goal, target = _pose_goal(goal_state)
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal,
                                                  "velocity_scale": 1.0})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert {x["branch"] for x in plan["planner"]["candidates"]} == {"elbow_up", "elbow_down"}
    assert plan["verification"]["certified"]
    # The full goal and path, SI by name, and the old (J2, J3) fields beside them.
    assert tuple(plan["joint_names"]) == NAMES
    assert plan["goal_joints"][f"{ARM}_j1_lift"] == pytest.approx(goal_state[f"{ARM}_j1_lift"],
                                                                  abs=1e-9)
    path = np.array(plan["joint_path"])
    assert path.shape == (len(plan["path_deg"]), 6)
    np.testing.assert_allclose(np.degrees(path[:, 1:3]), plan["path_deg"], atol=1e-9)
    np.testing.assert_allclose(path[0], [q0[n] for n in NAMES], atol=1e-12)
    assert plan["goal_deg"] == pytest.approx(np.degrees(path[-1, 1:3]), abs=1e-9)
    for k in (0, 3, 4, 5):  # every one of J1, J4-J6 changes, and monotonically
        assert path[-1, k] != path[0, k]
        assert np.all(np.diff(path[:, k]) * np.sign(path[-1, k] - path[0, k]) >= 0)
    assert plan["trajectory"]["peak_speeds"][f"{ARM}_j1_lift"] > 0

    assert c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]},
                  headers=AUTH).status_code == 200
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 202, r.text
    deadline = plan["trajectory"]["duration_s"] + 15
    import time
    t0 = time.monotonic()
    while (st := c.get("/api/state").json())["state"] not in ("DONE", "FAULT", "ESTOP",
                                                              "STOPPED"):
        assert time.monotonic() - t0 < deadline
        time.sleep(0.05)
    assert st["state"] == "DONE", st
    # Reached: the URDF's FK of the final joint state.
    urdf = yourdfpy.URDF.load(str(URDF_DIR / "robot.urdf"), load_meshes=False)
    urdf.update_cfg({**st["positions"], **st["passive"]})
    T = urdf.get_transform(f"{ARM}_tool", "world")
    assert np.linalg.norm(T[:3, 3] - target[:3, 3]) <= 1e-3
    angle = Rotation.from_matrix(T[:3, :3].T @ target[:3, :3]).magnitude()
    assert math.degrees(angle) <= 0.5
    assert st["positions"][f"{ARM}_j1_lift"] == pytest.approx(goal_state[f"{ARM}_j1_lift"],
                                                              abs=1e-4)


# -- a lift that changes what is in the band -----------------------------------------------------
def _lift_scene() -> tuple[dict[str, float], dict[str, float]]:
    """The paper scene with the middle arm 0.3 m lower than the left arm at the start (the left
    arm's links and wrist above the middle band) and lifted to its height at the goal."""
    state = preset_state(PARAMS, "paper_v_a")
    state[f"{ARM}_j1_lift"] = 0.0
    state["left_j1_lift"] = 0.3
    goal = dict(state)
    goal[f"{ARM}_j1_lift"] = 0.3
    goal[f"{ARM}_j2_shoulder"], goal[f"{ARM}_j3_elbow"] = map(DEG, PAPER_TARGET_DEG)
    return state, goal


def _dense_collides(checker: RobotCollisionChecker, state: dict[str, float],
                    path: np.ndarray) -> bool:
    states: list[dict[str, float]] = []
    for a, b in itertools.pairwise(path):
        seg = samples_for_segment(dict(zip(NAMES, a, strict=True)),
                                  dict(zip(NAMES, b, strict=True)), 0.002, 0.0005, PARAMS)
        states += [{**state, **s} for s in (seg[1:] if states else seg)]
    return checker.check_trajectory(states).in_collision


def test_lift_into_another_arms_band_is_planned_around_it() -> None:
    state, goal_state = _lift_scene()
    checker = RobotCollisionChecker(PARAMS)
    checker.set_environment({})
    start6 = np.array([state[n] for n in NAMES])
    goal6 = np.array([goal_state[n] for n in NAMES])
    # With the start's band alone the left arm's links are no obstacles ...
    parm, obstacles, start = planar_scene(PARAMS, state, ARM)
    _, swept, _ = planar_scene(PARAMS, state, ARM, goal={f"{ARM}_j1_lift": 0.3})
    entering = {o.tag for o in swept} - {o.tag for o in obstacles}
    assert {"left forearm", "left wrist housing", "left wrist pitch"} <= entering
    naive = planner.plan(parm, obstacles, start, goal6[1:3])
    assert naive.ok
    naive6 = PlanComputer.joint_path(start6, goal6, naive.path)
    # ... and that path, at the lift values it passes through, hits the left arm in 3D.
    rep = check_path(checker, ARM, state, naive6)
    assert not rep.certified and rep.in_collision
    assert any("left" in a or "left" in b for a, b in rep.first_collision_pairs)
    assert _dense_collides(checker, state, naive6)
    # The service's plan sweeps the band over the lift: certified free in 3D.
    computer = PlanComputer(PARAMS, ServiceOptions(), checker)
    goal, _ = _pose_goal(goal_state)
    tracking = TrackingLimits(windows={}, trip_delay_s=0.0, stop_decel={})
    active = {k: v for k, v in state.items() if "passive" not in k}
    passive = {k: v for k, v in state.items() if "passive" in k}
    out = computer.compute(PlanInputs(ARM, PoseGoal(**goal), 1.0, None, active, passive, (),
                                      tracking, 0.0))
    plan = out.plan
    assert plan.verification.certified and plan.joint_path is not None
    assert plan.joint_path[-1, 0] == pytest.approx(0.3, abs=1e-9)
    again = check_path(checker, ARM, state, plan.joint_path)
    assert again.certified
    assert not _dense_collides(checker, state, plan.joint_path)
    if out.branch == "elbow_up":  # the naive path's branch: it went around the left arm
        assert plan.planner.length_rad > naive.length + 1e-3


def test_a_lift_beyond_its_limit_is_refused_with_the_joint_and_its_limits(srv: Server) -> None:
    st = srv.client.get("/api/state").json()
    q = {**st["positions"], **st["passive"]}
    q[f"{ARM}_j1_lift"] = 0.35  # 5 cm above the lift's upper limit (0.30 m)
    goal, _ = _pose_goal(q)
    r = srv.client.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert r.json()["error"] == "goal_unreachable"
    # The joint, the value it needs and its limits, in mm (the console's unit), said once.
    # (both wrist solutions when J5 is off +-90 deg, after the earlier test's motion)
    assert detail in tuple(
        f"no IK solution reaches the pose: {ARM}_j1_lift needs 350.00 mm, outside its limits "
        f"[0.00, 300.00] mm (elbow_up and elbow_down{w})" for w in ("", ", either wrist solution"))


def test_approve_and_execute_check_the_start_of_the_full_path(srv: Server) -> None:
    c = srv.client
    st = c.get("/api/state").json()
    q = {**st["positions"], **st["passive"]}
    q[f"{ARM}_j2_shoulder"] += DEG(-5.0)
    q[f"{ARM}_j4_wrist_yaw"] += DEG(10.0)
    goal, _ = _pose_goal(q)
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal,
                                                  "velocity_scale": 1.0})
    assert r.status_code == 201, r.text
    plan = r.json()
    # A record whose trajectory starts where the robot is not (the wrist 1 mrad off), with
    # the recorded state unchanged: only the check of the path's start can see it.
    store = srv.app.state.service._store
    rec = store._plans[plan["id"]]
    pos = np.array(rec.traj.positions)
    pos[0, list(rec.traj.joint_names).index(f"{ARM}_j4_wrist_yaw")] += 1e-3
    pos.setflags(write=False)
    store._plans[plan["id"]] = dataclasses.replace(
        rec, traj=dataclasses.replace(rec.traj, positions=pos))
    # Approve (and execute) re-check the robot against the plan: refused, the path's start named.
    r = c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
    assert r.status_code == 409, r.text
    assert r.json()["error"] == "stale_plan" and "path starts at" in r.json()["detail"]
    assert f"{ARM}_j4_wrist_yaw" in r.json()["detail"]
