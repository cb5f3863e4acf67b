"""Pose goals over HTTP on the real server: every IK candidate (elbow branch x wrist solution)
is tried, the request's elbow choice is honoured, and an unreachable pose is refused with the
joint, the value it needs and its limits (mm, deg), changing nothing.

The wrist flip (J4 + 180 deg, 180 deg - J5, J6 + 180 deg) needs cos(J5) < 0; the real robot's
J5 is limited to [-90, 90] deg, so there it exists only at the J5 = +-90 deg singularity, where
it is part of the default family. The flip test therefore runs a service whose robot.toml has
J5 in [-170, 170] deg (everything else as shipped), loaded by the service itself.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from live_server import Server
from scipy.spatial.transform import Rotation

import robot_description.parameters as parameters
from robot_description.kinematics import forward_kinematics
from robot_description.parameters import DEFAULT_PATH, load_parameters

TOKEN = "pose-candidates-token"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
PARAMS = load_parameters()
ARM = "middle"
DEG = math.radians


def _pose(state: dict[str, float]) -> dict:
    """The HTTP pose goal of the middle tool at ``state`` (URDF rpy, R = Rz Ry Rx)."""
    T = forward_kinematics(PARAMS, state)[f"{ARM}_tool"]
    with warnings.catch_warnings():  # J5 = +-90 deg is a gimbal lock of rpy: harmless
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    return {"kind": "pose", "position_m": T[:3, 3].tolist(), "rpy_deg": rpy.tolist()}


def _flip_only_state(q0: dict[str, float]) -> dict[str, float]:
    """A configuration whose wrist is flipped (J5 = 100 deg): its default twin needs
    J6 = 175 deg (limits +-170 deg), so only the flipped wrist reaches its pose."""
    g = dict(q0)
    g[f"{ARM}_j2_shoulder"] += DEG(-6.0)
    g[f"{ARM}_j3_elbow"] += DEG(6.0)
    g[f"{ARM}_j4_wrist_yaw"] = DEG(20.0)
    g[f"{ARM}_j5_wrist_pitch"] = DEG(100.0)
    g[f"{ARM}_j6_wrist_roll"] = DEG(-5.0)
    return g


def _standing(c) -> dict:
    """What a refused request must leave as it was."""
    st = c.get("/api/state").json()
    return {k: st[k] for k in ("state", "latest_plans", "approved_plan", "positions")}


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("pose"), TOKEN)
    yield s
    s.stop()


@pytest.fixture
def wide_srv(tmp_path: Path) -> Iterator[Server]:
    """The service (control in a thread, so every part loads the same file) of a robot whose
    J5 turns through [-170, 170] deg; the shipped robot.toml is the default again after it."""
    tmp = tmp_path
    text = DEFAULT_PATH.read_text()
    data = tomllib.loads(text)
    for arm in data["arms"].values():
        assert arm["joints"]["j5_wrist_pitch"]["lower_deg"] == -90.0
    text = text.replace("[arms.middle.joints.j5_wrist_pitch]\nlower_deg = -90.0\nupper_deg = 90.0",
                        "[arms.middle.joints.j5_wrist_pitch]\nlower_deg = -170.0\n"
                        "upper_deg = 170.0")
    path = Path(tmp) / "robot.toml"
    path.write_text(text)
    assert parameters.load_parameters(path).arm(ARM).joint("j5_wrist_pitch").upper == \
        pytest.approx(DEG(170.0))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(parameters, "DEFAULT_PATH", path)
        s = Server(tmp, TOKEN, control_mode="thread")
        try:
            yield s
        finally:
            s.stop()
    assert parameters.DEFAULT_PATH == DEFAULT_PATH


def test_a_pose_only_the_flipped_wrist_reaches_plans(wide_srv: Server) -> None:
    c = wide_srv.client
    st = c.get("/api/state").json()
    q0 = {**st["positions"], **st["passive"]}
    goal_state = _flip_only_state(q0)
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": _pose(goal_state)})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["wrist"] == "flip" and plan["branch"] in ("elbow_up", "elbow_down")
    assert {x["wrist"] for x in plan["planner"]["candidates"]} == {"flip"}
    for suffix, want_deg in (("j5_wrist_pitch", 100.0), ("j6_wrist_roll", -5.0)):  # J4: branch
        assert math.degrees(plan["goal_joints"][f"{ARM}_{suffix}"]) == pytest.approx(
            want_deg, abs=1e-6)
    assert plan["verification"]["certified"]
    # The plan's goal is the pose asked for (this project's FK of the goal joints).
    reached = forward_kinematics(PARAMS, {**q0, **plan["goal_joints"]})[f"{ARM}_tool"]
    want = forward_kinematics(PARAMS, goal_state)[f"{ARM}_tool"]
    np.testing.assert_allclose(reached, want, atol=1e-9)


def test_the_elbow_choice_is_honoured(srv: Server) -> None:
    c = srv.client
    st = c.get("/api/state").json()
    q0 = {**st["positions"], **st["passive"]}
    g = dict(q0)
    g[f"{ARM}_j2_shoulder"] += DEG(-8.0)
    g[f"{ARM}_j3_elbow"] += DEG(10.0)
    goal = _pose(g)
    branches = {}
    for elbow in ("elbow_up", "elbow_down", "auto"):
        r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal, "elbow": elbow})
        assert r.status_code == 201, (elbow, r.text)
        plan = r.json()
        tried = {x["branch"] for x in plan["planner"]["candidates"]}
        j3 = plan["goal_joints"][f"{ARM}_j3_elbow"]
        if elbow != "auto":
            assert plan["branch"] == elbow and tried == {elbow}
            assert (j3 >= 0.0) if elbow == "elbow_up" else (j3 <= 0.0)
        else:
            assert tried == {"elbow_up", "elbow_down"}
        branches[elbow] = plan["goal_joints"]
    assert branches["elbow_up"][f"{ARM}_j3_elbow"] == pytest.approx(q0[f"{ARM}_j3_elbow"]
                                                                    + DEG(10.0), abs=1e-9)
    assert branches["auto"] in (branches["elbow_up"], branches["elbow_down"])
    # Without a choice the request is what it always was: auto.
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal})
    assert r.status_code == 201 and r.json()["goal_joints"] == branches["auto"]
    # A position goal (orientation left to the held joints) takes the choice too.
    position = {"kind": "position", "position_m": goal["position_m"]}
    for elbow in ("elbow_up", "elbow_down"):
        r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": position,
                                                      "elbow": elbow})
        assert r.status_code == 201, (elbow, r.text)
        assert r.json()["branch"] == elbow
        assert {x["branch"] for x in r.json()["planner"]["candidates"]} == {elbow}


def test_bad_elbow_choices_are_refused_and_change_nothing(srv: Server) -> None:
    c = srv.client
    before = _standing(c)
    st = c.get("/api/state").json()
    goal = _pose({**st["positions"], **st["passive"]})
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal, "elbow": "sideways"})
    assert r.status_code == 422 and "elbow" in r.text
    r = c.post("/api/plans", headers=AUTH, json={
        "arm": ARM, "goal": {"kind": "joints", "j2_deg": -5.0, "j3_deg": 5.0},
        "elbow": "elbow_down"})
    assert r.status_code == 422, r.text
    assert r.json()["detail"] == ("elbow 'elbow_down' applies to pose and position goals; a "
                                  "joint goal fixes the elbow branch by the sign of J3")
    assert _standing(c) == before


def test_an_unreachable_pose_names_each_joint_and_limit_once_and_changes_nothing(
        srv: Server) -> None:
    c = srv.client
    st = c.get("/api/state").json()
    q0 = {**st["positions"], **st["passive"]}
    goal = _pose(_flip_only_state(q0))  # on the real robot: J6 or J5 beyond its limits
    before = _standing(c)
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal})
    assert r.status_code == 422, r.text
    assert r.json()["error"] == "goal_unreachable"
    assert r.json()["detail"] == (
        "no IK solution reaches the pose: elbow_up and elbow_down: middle_j6_wrist_roll needs "
        "175.00 deg, outside its limits [-170.00, 170.00] deg; elbow_up and elbow_down (wrist "
        "flipped): middle_j5_wrist_pitch needs 100.00 deg, outside its limits [-90.00, 90.00] "
        "deg")
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal,
                                                  "elbow": "elbow_down"})
    assert r.status_code == 422
    assert r.json()["detail"].startswith(
        "no IK solution reaches the pose with the elbow down branch: elbow_down: "
        "middle_j6_wrist_roll needs 175.00 deg, outside its limits [-170.00, 170.00] deg; "
        "elbow_down (wrist flipped): middle_j5_wrist_pitch needs 100.00 deg")
    # Out of reach: the wrist centre's distance and the reach, in mm.
    far = {"kind": "pose", "position_m": [3.0, 0.0, 0.5], "rpy_deg": [0.0, 0.0, 0.0]}
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": far})
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert "the wrist centre is " in detail and " mm from the J2 axis, beyond the reach " in detail
    assert " m " not in detail + " " and detail.count("beyond the reach") == 1
    # A position goal off the tool's height: both heights in mm, once.
    tool = forward_kinematics(PARAMS, q0)[f"{ARM}_tool"][:3, 3]
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": {
        "kind": "position", "position_m": [tool[0], tool[1], tool[2] + 0.05]}})
    assert r.status_code == 422 and r.json()["error"] == "goal_unreachable"
    assert r.json()["detail"] == (
        f"no IK solution reaches the position: the tool height is fixed at z = "
        f"{tool[2] * 1e3:.1f} mm by J1 and the wrist (target z = {tool[2] * 1e3 + 50:.1f} mm); "
        "a position goal moves only J2 and J3 (elbow_up and elbow_down)")
    assert _standing(c) == before
