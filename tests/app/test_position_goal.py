"""The console's goal kind (tool position, orientation free) and the trajectory endpoint, over
HTTP on the real server."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import numpy as np
import pytest
from live_server import Server

from robot_description.parameters import load_parameters
from robot_description.position_ik import tool_position
from robot_description.presets import PAPER_TARGET_DEG, preset_state

TOKEN = "position-goal-token"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
PARAMS = load_parameters()


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("pos"), TOKEN)
    yield s
    s.stop()


def _paper_target_position() -> list[float]:
    state = preset_state(PARAMS, "paper_v_a")
    state["middle_j2_shoulder"], state["middle_j3_elbow"] = map(math.radians, PAPER_TARGET_DEG)
    return [float(v) for v in tool_position(PARAMS, "middle", state)]


def test_position_goal_tries_both_branches_and_reaches_the_point(srv: Server) -> None:
    r = srv.client.post("/api/plans", headers=AUTH, json={
        "arm": "middle", "goal": {"kind": "position", "position_m": _paper_target_position()}})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["branch"] in ("elbow_up", "elbow_down")
    assert {c["branch"] for c in plan["planner"]["candidates"]} == {"elbow_up", "elbow_down"}
    state = preset_state(PARAMS, "paper_v_a")
    state["middle_j2_shoulder"], state["middle_j3_elbow"] = map(math.radians, plan["goal_deg"])
    np.testing.assert_allclose(tool_position(PARAMS, "middle", state),
                               _paper_target_position(), atol=1e-6)

    tr = srv.client.get(f"/api/plans/{plan['id']}/trajectory", params={"max_samples": 40})
    assert tr.status_code == 200, tr.text
    traj = tr.json()
    assert traj["joint_names"][:3] == ["middle_j1_lift", "middle_j2_shoulder", "middle_j3_elbow"]
    assert traj["units"][:2] == ["m", "deg"]
    times = traj["times_s"]
    assert times[0] == 0.0 and times[-1] == pytest.approx(plan["trajectory"]["duration_s"])
    assert all(b > a for a, b in itertools.pairwise(times))
    # 40 evenly spread samples plus the waypoint instants, nothing more.
    assert len(times) <= 40 + len(plan["trajectory"]["waypoint_times_s"])
    first, last = traj["positions"][0], traj["positions"][-1]
    assert first[1:3] == pytest.approx([0.0, 0.0], abs=1e-9)
    assert last[1:3] == pytest.approx(plan["goal_deg"], abs=1e-6)


@pytest.mark.parametrize(("delta", "needle"), [
    ([0.0, 0.0, 0.05], "height"), ([3.0, 0.0, 0.0], "reach")])
def test_unreachable_positions_are_refused_with_the_reason(
        srv: Server, delta: list[float], needle: str) -> None:
    before = srv.client.get("/api/state").json()
    pos = [a + b for a, b in zip(_paper_target_position(), delta, strict=True)]
    r = srv.client.post("/api/plans", headers=AUTH,
                        json={"arm": "middle", "goal": {"kind": "position", "position_m": pos}})
    assert r.status_code == 422, r.text
    assert r.json()["error"] == "goal_unreachable" and needle in r.json()["detail"]
    after = srv.client.get("/api/state").json()
    assert after["state"] == before["state"] and after["latest_plans"] == before["latest_plans"]


def test_trajectory_of_an_unknown_plan_is_404_and_bad_sizes_422(srv: Server) -> None:
    assert srv.client.get("/api/plans/abc123/trajectory").status_code == 404
    assert srv.client.get("/api/plans/abc123/trajectory",
                          params={"max_samples": 1}).status_code == 422
