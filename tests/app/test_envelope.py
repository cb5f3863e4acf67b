"""The tracking envelope over HTTP: plans keep it free, a wider following-error window refuses
what a narrower one accepts, and the real (lagging) arm stays clear.

The 3D distances here come from an oracle of the test's own: the project's forward kinematics
and link meshes in a trimesh CollisionManager, none of the certified checker's code."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from live_server import Server

from robot_description.kinematics import forward_kinematics
from robot_description.meshes import robot_link_meshes
from robot_description.parameters import ARM_NAMES

TOKEN = "test-token-envelope-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
# Found on the model (preset paper_v_a): with 0.05 deg windows the plan keeps ~17.8 mm from the
# left arm; with 0.3 deg windows the envelope is ~21 mm, so the same goal is refused.
TIGHT_GOAL = {"kind": "joints", "j2_deg": -30.0, "j3_deg": 90.0}
CALIBRATION_MM = 2.0


class CrossArmOracle:
    """Smallest distance [m] between the moving arm's links (everything J2 carries) and the
    other arms' links, at a full joint state."""

    def __init__(self, params: Any, arm: str) -> None:
        self.params = params
        meshes = robot_link_meshes(params)
        fixed = {f"{arm}_base", f"{arm}_carriage"}
        self.mine = trimesh.collision.CollisionManager()
        self.theirs = trimesh.collision.CollisionManager()
        self.names: dict[str, trimesh.collision.CollisionManager] = {}
        for name, mesh in meshes.items():
            if name.startswith(f"{arm}_"):
                if name in fixed:
                    continue
                self.mine.add_object(name, mesh)
                self.names[name] = self.mine
            elif any(name.startswith(f"{a}_") for a in ARM_NAMES):
                self.theirs.add_object(name, mesh)
                self.names[name] = self.theirs

    def distance(self, state: dict[str, float]) -> float:
        frames = forward_kinematics(self.params, state)
        for name, mgr in self.names.items():
            mgr.set_transform(name, frames[name])
        if self.mine.in_collision_other(self.theirs):
            return 0.0
        return float(self.mine.min_distance_other(self.theirs))


def _server(tmp: Path, window_deg: float) -> Server:
    return Server(tmp, TOKEN, lease_timeout_s=60.0, sim_following_error_deg=window_deg,
                  calibration_margin_mm=CALIBRATION_MM)


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = _server(tmp_path_factory.mktemp("env"), 0.1)
    yield s
    s.stop()


def _plan(c: httpx.Client, goal: dict[str, Any], **extra: Any) -> httpx.Response:
    return c.post("/api/plans", json={"arm": "middle", "goal": goal, **extra}, headers=AUTH)


def test_a_wider_window_refuses_what_a_narrower_one_accepts(tmp_path: Path) -> None:
    wide = _server(tmp_path / "wide", 0.3)
    try:
        env = wide.client.get("/api/state").json()["envelope_mm"]["middle"]
        assert env["total_mm"] > 18.0, env
        r = _plan(wide.client, TIGHT_GOAL)
        assert r.status_code == 409, r.text
        assert "tracking envelope" in r.json()["detail"], r.text
        assert wide.client.get("/api/state").json()["state"] == "IDLE"  # nothing changed
    finally:
        wide.stop()
    narrow = _server(tmp_path / "narrow", 0.05)
    try:
        r = _plan(narrow.client, TIGHT_GOAL)
        assert r.status_code == 201, r.text
        plan = r.json()
        total = plan["envelope"]["total_mm"]
        assert total < plan["verification"]["min_cross_arm_clearance_mm"] < 18.0 + 5.0
        assert plan["clearance_margin_mm"] >= total - 0.01
        parts = plan["envelope"]
        assert parts["calibration_mm"] == pytest.approx(CALIBRATION_MM)
        assert total == pytest.approx(parts["tracking_mm"] + parts["holding_mm"]
                                      + parts["stopping_mm"] + parts["calibration_mm"])
    finally:
        narrow.stop()


def test_an_explicit_margin_below_the_envelope_is_refused(srv: Server) -> None:
    env = srv.client.get("/api/state").json()["envelope_mm"]["middle"]["total_mm"]
    r = _plan(srv.client, {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0},
              clearance_mm=max(0.0, env - 1.0))
    assert r.status_code == 422 and r.json()["error"] == "invalid_goal", r.text
    assert "tracking envelope" in r.json()["detail"]
    r = _plan(srv.client, {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0},
              clearance_mm=math.ceil(env) + 1.0)
    assert r.status_code == 201, r.text


def _record_actual(srv: Server, until: threading.Event, out: list[dict[str, float]]) -> None:
    """Sample the arm's actual joints from the control process's shared state."""
    control = srv.app.state.control
    while not until.is_set():
        out.append(dict(control.read_state().positions))
        time.sleep(0.004)


def _execute_lagging(srv: Server, goal: dict[str, Any], lags: dict[str, float],
                     velocity_scale: float = 1.0) -> tuple[dict[str, Any], list[dict]]:
    """Plan and execute ``goal`` with the simulated joints lagging by ``lags`` [rad]; the plan
    and the actual joint states sampled during the motion."""
    c = srv.client
    control = srv.app.state.control
    r = _plan(c, goal, velocity_scale=velocity_scale)
    if r.status_code != 201:  # refused (e.g. no path, already there): nothing moves
        return {"refused": r.json()}, []
    plan = r.json()
    c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
    for joint, offset in lags.items():
        control.inject_lag(joint, offset)
    samples: list[dict[str, float]] = []
    done = threading.Event()
    rec = threading.Thread(target=_record_actual, args=(srv, done, samples))
    rec.start()
    try:
        r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
        assert r.status_code == 202, r.text
        deadline = time.monotonic() + plan["trajectory"]["duration_s"] + 10
        while c.get("/api/state").json()["state"] == "EXECUTING":
            assert time.monotonic() < deadline
            time.sleep(0.02)
    finally:
        done.set()
        rec.join()
        control.clear_injected_faults()
    st_ = c.get("/api/state").json()
    assert st_["state"] == "DONE", st_  # the lag stayed inside the window: no trip
    return plan, samples


def test_a_joint_lagging_just_under_its_window_stays_clear(srv: Server) -> None:
    """The tight goal, both J2 and J3 lagging by 95 % of their window (in either direction)
    for the whole motion: the independent mesh distance of the actual positions never
    reaches contact, nor the calibration margin."""
    c = srv.client
    oracle = CrossArmOracle(srv.app.state.service.params, "middle")
    passive = srv.app.state.service.passive_state
    window = math.radians(0.1)
    start = {"kind": "joints", "j2_deg": 0.0, "j3_deg": 0.0}
    for sign in (1.0, -1.0):
        back, _ = _execute_lagging(srv, start, {})  # from wherever the last test left it
        assert "refused" not in back or back["refused"]["error"] == "invalid_goal", back
        plan, samples = _execute_lagging(
            srv, TIGHT_GOAL, {"middle_j2_shoulder": sign * 0.95 * window,
                              "middle_j3_elbow": sign * 0.95 * window})
        assert "refused" not in plan, plan
        assert len(samples) > 50
        closest = min(oracle.distance({**s, **passive}) for s in samples[::2])
        assert closest > CALIBRATION_MM / 1e3, (sign, closest)
    assert c.get("/api/state").json()["fault"] is None


@settings(max_examples=10, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(j2=st.floats(-40.0, 30.0), j3=st.floats(-110.0, 110.0),
       lag2=st.floats(-0.95, 0.95), lag3=st.floats(-0.95, 0.95))
def test_executed_trajectories_keep_the_calibration_margin(
        srv: Server, j2: float, j3: float, lag2: float, lag3: float) -> None:
    """Random goals, random lags within the windows: along what the simulated arm actually did,
    the independent mesh distance to the other arms never drops below the calibration
    margin (plans that are refused are refused; nothing is executed for them)."""
    oracle = CrossArmOracle(srv.app.state.service.params, "middle")
    passive = srv.app.state.service.passive_state
    window = math.radians(0.1)
    plan, samples = _execute_lagging(
        srv, {"kind": "joints", "j2_deg": j2, "j3_deg": j3},
        {"middle_j2_shoulder": lag2 * window, "middle_j3_elbow": lag3 * window})
    if "refused" in plan:
        REFUSED.append((j2, j3, plan["refused"]["detail"][:200]))
        assert plan["refused"]["error"] in {"no_path", "goal_in_collision",
                                            "start_in_collision", "verification_failed",
                                            "invalid_goal"}
        return
    closest = min(oracle.distance({**s, **passive}) for s in samples[::3])
    assert closest >= CALIBRATION_MM / 1e3, (j2, j3, closest)
    EXECUTED.append(closest)


EXECUTED: list[float] = []
REFUSED: list[tuple[float, float, str]] = []


def test_the_property_test_executed_motions() -> None:
    """The property test above is not vacuous: at least three of its random goals were executed."""
    assert len(EXECUTED) >= 3, (EXECUTED, REFUSED)
