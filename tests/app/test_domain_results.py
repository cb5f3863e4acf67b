"""The service's SI results (app/service/results.py) and their conversion to the HTTP answers
(app/api/convert.py): the conversion on hand-made results, then through the real routes of a
live server, with the plan hash pinned to its value from before the results existed."""

from __future__ import annotations

import dataclasses
import math
import random
from collections.abc import Iterator
from datetime import UTC, datetime

import numpy as np
import pytest
from live_server import Server

from app.api.convert import (
    command_response,
    envelope_mm,
    plan_response,
    plan_status_response,
    robot_state_response,
    trajectory_response,
)
from app.api.responses import Plan
from app.core.units import chosen_deg, chosen_mm, mm
from app.service.envelope import Envelope
from app.service.results import (
    CommandOutcome,
    JointKind,
    MotionPlan,
    PlannerAttempt,
    PlannerReport,
    PlanStanding,
    RobotSnapshot,
    TrajectoryProfile,
    TrajectorySamples,
    VerificationResult,
)

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
SMALL = {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0}

SMALL_PLAN_HASH = "e535673ba75625f0c06d95c49834344cb930e5a32c1dcdba8bf378369d22504d"
"""The hash of the plan of the middle arm from the default start to SMALL at velocity scale 1
on the default simulated robot, computed before the service returned SI results (commit
5e45ef6). The hash covers the state, obstacles, zones, tracking limits, path [rad] and timing,
none of which the results changed; a change of the robot model or of the start preset changes
it too (then take the new value from a commit that leaves the planning alone)."""


# -- units -------------------------------------------------------------------------------------
def test_chosen_mm_gives_back_every_figure_of_up_to_nine_decimals() -> None:
    grid = [k / 100 for k in range(10_001)]  # the ladder's and the envelope floor's 0.01 mm
    rng = random.Random(10)
    requested = [round(rng.uniform(0.0, 100.0), rng.randint(0, 9)) for _ in range(20_000)]
    for x in grid + requested:
        assert chosen_mm(x / 1e3) == x, x
    assert mm(3.97 / 1e3) != 3.97  # why a plain product is not enough for chosen figures
    assert chosen_deg(math.radians(0.5)) == 0.5 and chosen_deg(math.radians(0.21)) == 0.21


# -- the conversion on hand-made results -------------------------------------------------------
NAMES = ("middle_j1_lift", "middle_j2_shoulder", "middle_j3_elbow")
KINDS: tuple[JointKind, ...] = ("prismatic", "revolute", "revolute")
ENVELOPE = Envelope(tracking=0.001, holding=0.0005, stopping=0.00397, calibration=0.002)


def _motion_plan(margin_m: float = 0.00397) -> MotionPlan:
    path = np.radians([[0.0, 0.0], [-4.0, 5.0], [-8.0, 8.0]])
    return MotionPlan(
        id="ab12", hash="f" * 64, arm="middle",
        created_at=datetime(2026, 1, 2, 3, 4, 5, 678901, tzinfo=UTC),
        goal_rad=(float(path[-1, 0]), float(path[-1, 1])), branch="elbow_up", path_rad=path,
        clearance_margin_m=margin_m,
        trajectory=TrajectoryProfile(
            duration_s=1.5, velocity_scale=0.25, dt_s=0.01, n_samples=151, joint_names=NAMES,
            joint_kinds=KINDS, waypoint_times_s=(0.0, 0.7, 1.5),
            peak_speeds=(0.0, 0.3, 0.2), speed_limits=(0.05, 0.5, 0.5)),
        verification=VerificationResult(
            passed=True, certified=True, n_samples=40, max_step_rad=0.05,
            min_cross_arm_clearance_m=0.0123, min_distance_m=0.0101,
            closest_pair=("middle_link3", "left_link2")),
        planner=PlannerReport(
            message="found", expanded=321, length_rad=0.25, resolution_rad=math.radians(1.0),
            map_s=0.002, search_s=0.003, shortcut_s=0.0005, total_s=0.0055,
            attempts=(PlannerAttempt("elbow_up", 0.02, "no_path", 0.0),
                      PlannerAttempt("elbow_up", margin_m, "ok", 0.25))),
        planning_time_s=0.0421, envelope=ENVELOPE)


def test_plan_response_is_in_degrees_and_millimetres() -> None:
    plan = _motion_plan()
    body = plan_response(plan)
    assert isinstance(body, Plan)
    assert body.goal_deg == (math.degrees(plan.goal_rad[0]), math.degrees(plan.goal_rad[1]))
    assert body.goal_deg == pytest.approx((-8.0, 8.0), abs=1e-12)
    assert body.path_deg == tuple((math.degrees(a), math.degrees(b)) for a, b in plan.path_rad)
    assert body.clearance_margin_mm == 3.97  # the chosen figure, not 3.9700000000000006
    assert body.created_at == "2026-01-02T03:04:05.678+00:00"
    assert body.branch == "elbow_up" and body.hash == plan.hash and body.arm == "middle"
    speeds = body.trajectory.peak_speeds
    assert list(speeds) == list(NAMES)  # in the joints' order, as before
    assert speeds["middle_j1_lift"] == 0.0  # the lift stays in m/s
    assert speeds["middle_j2_shoulder"] == math.degrees(0.3)  # revolute: deg/s
    assert body.trajectory.speed_limits["middle_j1_lift"] == 0.05
    assert body.verification.step_deg == math.degrees(0.05)
    assert body.verification.min_cross_arm_clearance_mm == 0.0123 * 1e3
    assert body.verification.min_distance_mm == 0.0101 * 1e3
    assert body.planner.length_deg == math.degrees(0.25)
    assert body.planner.resolution_deg == 1.0
    assert body.planner.total_ms == pytest.approx(5.5)
    assert [(c.clearance_mm, c.status) for c in body.planner.candidates] == [
        (20.0, "no_path"), (3.97, "ok")]
    assert body.planning_ms == pytest.approx(42.1)
    assert list(body.envelope) == ["tracking_mm", "holding_mm", "stopping_mm",
                                   "calibration_mm", "total_mm"]
    assert body.envelope["stopping_mm"] == 0.00397 * 1e3
    assert body.envelope["total_mm"] == ENVELOPE.total * 1e3
    standing = plan_status_response(PlanStanding(plan, latest_for_arm=True, approved=False))
    assert standing.plan == body and standing.latest_for_arm and not standing.approved


def test_trajectory_response_keeps_the_lift_in_metres() -> None:
    q = np.array([[0.1, 0.0, 0.0], [0.1, -0.05, 0.06], [0.1, -0.1, 0.12]])
    samples = TrajectorySamples("ab12", NAMES, KINDS, np.array([0.0, 0.5, 1.0]), q)
    body = trajectory_response(samples)
    assert body.units == ("m", "deg", "deg")
    assert body.times_s == (0.0, 0.5, 1.0)
    assert [row[0] for row in body.positions] == [0.1, 0.1, 0.1]
    assert [row[1:] for row in body.positions] == [
        tuple(float(v) for v in np.degrees(row[1:])) for row in q]


def test_robot_state_response_reports_the_envelopes_in_millimetres() -> None:
    snap = RobotSnapshot(
        state="IDLE", reason="", last_event=None, positions={"middle_j2_shoulder": 0.1},
        velocities={"middle_j2_shoulder": 0.0}, moving=False, estop_latched=False, fault=None,
        latest_plans={}, approved_plan=None, executing_plan=None, passive={},
        envelopes={"middle": ENVELOPE}, recovery=None)
    body = robot_state_response(snap)
    assert body.positions == {"middle_j2_shoulder": 0.1}  # joints stay SI (rad)
    assert body.envelope_mm == {"middle": envelope_mm(ENVELOPE)}
    assert command_response(CommandOutcome("STOPPED", "nothing moving")).model_dump() == {
        "state": "STOPPED", "detail": "nothing moving"}


def test_results_are_frozen_and_their_arrays_read_only() -> None:
    plan = _motion_plan()
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.clearance_margin_m = 0.0  # type: ignore[misc]
    assert not plan.path_rad.flags.writeable
    with pytest.raises(ValueError):
        plan.path_rad[0, 0] = 1.0
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        dataclasses.replace(plan, path_rad=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="positions must be"):
        TrajectorySamples("ab12", NAMES, KINDS, np.zeros(4), np.zeros((3, 3)))


# -- through the real routes -------------------------------------------------------------------
@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("results"), TOKEN, lease_timeout_s=60.0)
    yield s
    s.stop()


def _post_plan(srv: Server, **body: object) -> dict:
    r = srv.client.post("/api/plans", json={"arm": "middle", **body}, headers=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


def test_the_plan_hash_is_what_it_was_before_the_results(srv: Server) -> None:
    # Nothing has moved on this server: the plan starts from the default start.
    plan = _post_plan(srv, goal=SMALL, velocity_scale=1.0)
    assert plan["hash"] == SMALL_PLAN_HASH
    assert srv.app.state.service.get_plan(plan["id"]).plan.hash == SMALL_PLAN_HASH


def test_the_http_plan_is_the_services_si_plan_converted(srv: Server) -> None:
    body = _post_plan(srv, goal=SMALL, velocity_scale=1.0)
    standing = srv.app.state.service.get_plan(body["id"])
    assert isinstance(standing, PlanStanding) and isinstance(standing.plan, MotionPlan)
    plan = standing.plan
    assert body["goal_deg"] == [math.degrees(plan.goal_rad[0]), math.degrees(plan.goal_rad[1])]
    assert body["goal_deg"] == pytest.approx([-8.0, 8.0], abs=1e-9)
    assert body["path_deg"] == [[math.degrees(a), math.degrees(b)] for a, b in plan.path_rad]
    assert body["clearance_margin_mm"] == pytest.approx(1000 * plan.clearance_margin_m)
    assert body["clearance_margin_mm"] == 20.0  # the ladder's first rung, exactly
    v = plan.verification
    assert body["verification"]["min_cross_arm_clearance_mm"] == 1000 * \
        v.min_cross_arm_clearance_m
    assert body["verification"]["step_deg"] == math.degrees(v.max_step_rad)
    assert body["planner"]["length_deg"] == math.degrees(plan.planner.length_rad)
    assert body["envelope"]["total_mm"] == 1000 * plan.envelope.total
    assert body["planning_ms"] == 1000 * plan.planning_time_s
    assert body == plan_response(plan).model_dump(mode="json")
    got = srv.client.get(f"/api/plans/{body['id']}").json()
    assert got == {"plan": body, "latest_for_arm": True, "approved": False}


def test_a_requested_margin_comes_back_as_asked(srv: Server) -> None:
    body = _post_plan(srv, goal={"kind": "joints", "j2_deg": -20.0, "j3_deg": 25.0},
                      clearance_mm=11.37)
    plan = srv.app.state.service.get_plan(body["id"]).plan
    assert plan.clearance_margin_m == pytest.approx(0.01137, abs=1e-15)
    assert body["clearance_margin_mm"] == 11.37
    assert [c["clearance_mm"] for c in body["planner"]["candidates"]] == [11.37]
    record = srv.client.get("/api/log", params={"limit": 1}).json()["records"][0]
    assert record["kind"] == "plan" and record["plan_id"] == body["id"]
    assert record["detail"]["clearance_mm"] == 11.37
    assert record["detail"]["goal_deg"] == body["goal_deg"]


def test_the_http_trajectory_is_the_services_samples_converted(srv: Server) -> None:
    body = _post_plan(srv, goal=SMALL, velocity_scale=1.0)
    samples = srv.app.state.service.trajectory(body["id"], 50)
    got = srv.client.get(f"/api/plans/{body['id']}/trajectory",
                         params={"max_samples": 50}).json()
    assert got["joint_names"] == list(samples.joint_names)
    assert got["units"] == ["m" if k == "prismatic" else "deg" for k in samples.joint_kinds]
    assert got["times_s"] == samples.times_s.tolist()
    q = np.array(got["positions"])
    for c, kind in enumerate(samples.joint_kinds):
        want = samples.positions[:, c]
        assert np.array_equal(q[:, c], want if kind == "prismatic" else np.degrees(want))


def test_the_http_state_reports_the_services_envelopes_in_millimetres(srv: Server) -> None:
    snap = srv.app.state.service.state()
    assert isinstance(snap, RobotSnapshot)
    got = srv.client.get("/api/state").json()
    assert got["positions"] == dict(snap.positions)
    assert list(got["envelope_mm"]) == list(snap.envelopes)
    for arm, env in snap.envelopes.items():
        assert got["envelope_mm"][arm]["total_mm"] == 1000 * env.total
        assert got["envelope_mm"][arm]["tracking_mm"] == 1000 * env.tracking
