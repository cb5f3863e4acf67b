"""Integration tests: the real server (uvicorn on a free port) driven over HTTP with httpx.

Most tests run uvicorn in a thread of this process (so a test can also reach the simulated
robot behind the API, e.g. to move an arm "by hand" and make a plan stale). The restart test
runs ``python -m app`` as a subprocess and kills it with SIGKILL.

The tests of the motion itself (plan, approve, execute to DONE, stop mid-motion, e-stop) take
``any_srv`` and run on both bridges: the simulator and the CANopen bridge in front of its
simulated drives (service_bridges.py).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from live_server import Server as LiveServer
from live_server import free_port
from scipy.spatial.transform import Rotation
from service_bridges import BRIDGES, VELOCITY_SCALE, service_settings

from robot_description.kinematics import forward_kinematics
from robot_description.parameters import load_parameters
from robot_description.presets import PAPER_TARGET_DEG, preset_state

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
REPO = Path(__file__).resolve().parents[2]
TARGET = {"kind": "joints", "j2_deg": PAPER_TARGET_DEG[0], "j3_deg": PAPER_TARGET_DEG[1]}
SMALL = {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0}  # a short, direct move of the middle arm


class Server(LiveServer):
    """The live server with this module's token."""

    def __init__(self, data_dir: Path, lease_timeout_s: float = 60.0,
                 bridge: str = "sim") -> None:
        # These tests do not renew the operator-presence lease; a long timeout keeps their
        # motions running (the lease itself is tested in test_lease_telemetry.py).
        super().__init__(data_dir, TOKEN, lease_timeout_s, **service_settings(bridge, data_dir))
        self.bridge = bridge
        self.scale = VELOCITY_SCALE[bridge]  # the velocity scale this bridge's plans use


@pytest.fixture
def srv(tmp_path: Path) -> Iterator[Server]:
    s = Server(tmp_path)
    yield s
    s.stop()


@pytest.fixture(params=BRIDGES)
def any_srv(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Server]:
    """The server on either bridge: the simulator, or the CANopen bridge on simulated drives."""
    s = Server(tmp_path, bridge=request.param)
    yield s
    s.stop()


def _state(c: httpx.Client) -> dict:
    r = c.get("/api/state")
    assert r.status_code == 200
    return r.json()


def _wait_state(c: httpx.Client, wanted: set[str], timeout: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        st = _state(c)
        if st["state"] in wanted or time.monotonic() > deadline:
            return st
        time.sleep(0.05)


def _plan(c: httpx.Client, goal: dict, arm: str = "middle", scale: float = 1.0) -> dict:
    r = c.post("/api/plans", json={"arm": arm, "goal": goal, "velocity_scale": scale},
               headers=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


def _approve(c: httpx.Client, plan: dict) -> httpx.Response:
    return c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)


def _log_kinds(c: httpx.Client) -> list[str]:
    r = c.get("/api/log", params={"limit": 500})
    assert r.status_code == 200
    # The service's own start record comes first in every fresh log; these tests are about
    # the commands after it.
    return [rec["kind"] for rec in reversed(r.json()["records"])
            if rec["kind"] not in ("service_start", "service_stop")]


# -- the whole flow --------------------------------------------------------------------------
def test_plan_approve_execute_done_to_the_paper_target(any_srv: Server) -> None:
    c = any_srv.client
    assert _state(c)["state"] == "IDLE"
    plan = _plan(c, TARGET, scale=any_srv.scale)
    assert plan["arm"] == "middle"
    assert len(plan["hash"]) == 64
    assert plan["goal_deg"] == pytest.approx(PAPER_TARGET_DEG, abs=1e-9)
    assert plan["path_deg"][0] == pytest.approx([0.0, 0.0])
    # A rung of the clearance ladder, or its last one: the tracking envelope (rounded up to
    # 0.01 mm; the CANopen bridge's, with its trip delay and quick-stop ramp, is over 20 mm).
    margin, envelope_mm = plan["clearance_margin_mm"], plan["envelope"]["total_mm"]
    assert margin in (20.0, 10.0, 5.0, 2.0, 0.0) or margin == pytest.approx(
        math.ceil(envelope_mm * 100) / 100, abs=0.011)
    assert margin >= envelope_mm - 0.01
    assert plan["verification"]["passed"] and plan["verification"]["certified"]
    assert plan["verification"]["min_cross_arm_clearance_mm"] > 0
    traj = plan["trajectory"]
    assert traj["velocity_scale"] == any_srv.scale and traj["duration_s"] > 0
    for name, peak in traj["peak_speeds"].items():
        assert peak <= traj["speed_limits"][name] * (1 + 1e-9)
    got = c.get(f"/api/plans/{plan['id']}").json()
    assert got == {"plan": plan, "latest_for_arm": True, "approved": False}
    assert _state(c)["state"] == "PLANNED"

    r = _approve(c, plan)
    assert r.status_code == 200, r.text
    assert r.json()["approved"] is True
    assert _state(c)["state"] == "APPROVED"

    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 202, r.text
    assert r.json()["state"] == "EXECUTING"
    st = _wait_state(c, {"DONE", "FAULT", "ESTOP", "STOPPED"}, timeout=traj["duration_s"] + 10)
    assert st["state"] == "DONE", st
    q = st["positions"]
    assert math.degrees(q["middle_j2_shoulder"]) == pytest.approx(PAPER_TARGET_DEG[0], abs=0.05)
    assert math.degrees(q["middle_j3_elbow"]) == pytest.approx(PAPER_TARGET_DEG[1], abs=0.05)
    assert not st["moving"]
    # Executing it again is refused (DONE: plan again).
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 409 and r.json()["error"] == "illegal_transition"
    kinds = _log_kinds(c)
    assert kinds[:4] == ["plan", "approve", "execute_start", "execute_end"]
    recs = c.get("/api/log").json()["records"]
    end = next(x for x in recs if x["kind"] == "execute_end")
    assert end["detail"]["outcome"] == "done" and end["plan_hash"] == plan["hash"]
    start = next(x for x in recs if x["kind"] == "execute_start")
    assert start["client"] == "pytest" and start["plan_id"] == plan["id"]


def test_pose_goal_uses_ik_and_reaches_the_same_joints(srv: Server) -> None:
    params = load_parameters()
    state = preset_state(params, "paper_v_a")
    state["middle_j2_shoulder"], state["middle_j3_elbow"] = map(math.radians, PAPER_TARGET_DEG)
    T = forward_kinematics(params, state)["middle_tool"]
    with warnings.catch_warnings():  # J5 = 90 deg is a gimbal lock of roll/pitch/yaw: harmless
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    goal = {"kind": "pose", "position_m": T[:3, 3].tolist(), "rpy_deg": rpy.tolist()}
    plan = _plan(srv.client, goal)
    assert plan["branch"] == "elbow_up"
    assert plan["goal_deg"] == pytest.approx(PAPER_TARGET_DEG, abs=1e-4)
    # A pose out of reach: 422 with the IK's reason, nothing planned.
    far = {"kind": "pose", "position_m": [3.0, 0.0, 0.5], "rpy_deg": [0, 0, 0]}
    r = srv.client.post("/api/plans", json={"arm": "middle", "goal": far}, headers=AUTH)
    assert r.status_code == 422 and r.json()["error"] == "goal_unreachable"
    assert "reach" in r.json()["detail"]
    assert _state(srv.client)["latest_plans"] == {"middle": plan["id"]}


# -- refusals --------------------------------------------------------------------------------
def test_approve_with_wrong_hash_is_refused(srv: Server) -> None:
    c = srv.client
    plan = _plan(c, SMALL)
    r = c.post(f"/api/plans/{plan['id']}/approve", json={"hash": "0" * 64}, headers=AUTH)
    assert r.status_code == 409
    assert r.json()["error"] == "hash_mismatch"
    assert _state(c)["state"] == "PLANNED"
    assert c.get(f"/api/plans/{plan['id']}").json()["approved"] is False
    refused = c.get("/api/log").json()["records"][0]
    assert refused["kind"] == "refused" and refused["detail"]["error"] == "hash_mismatch"


def test_superseded_plan_cannot_be_approved(srv: Server) -> None:
    c = srv.client
    old = _plan(c, SMALL)
    new = _plan(c, {"kind": "joints", "j2_deg": -5.0, "j3_deg": 5.0})
    r = _approve(c, old)
    assert r.status_code == 409 and r.json()["error"] == "plan_superseded"
    assert _approve(c, new).status_code == 200


def test_execute_without_approval_is_refused(srv: Server) -> None:
    c = srv.client
    plan = _plan(c, SMALL)
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 409
    assert r.json()["error"] == "illegal_transition"
    assert "approve" in r.json()["detail"]
    st = _state(c)
    assert st["state"] == "PLANNED" and not st["moving"]
    r = c.post("/api/plans/ffff/execute", headers=AUTH)
    assert r.status_code == 404 and r.json()["error"] == "plan_not_found"


def test_estop_mid_motion_latches_until_reset(any_srv: Server) -> None:
    c = any_srv.client
    plan = _plan(c, TARGET, scale=any_srv.scale)
    assert _approve(c, plan).status_code == 200
    assert c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH).status_code == 202
    time.sleep(0.6)
    assert _state(c)["moving"]
    r = c.post("/api/estop", headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "ESTOP"
    st1 = _state(c)
    assert st1["state"] == "ESTOP" and st1["estop_latched"]
    if any_srv.bridge == "sim":
        assert not st1["moving"]  # the simulator halts at once
    else:  # the drives quick-stop, each on its own ramp (category 1), then disable
        deadline = time.monotonic() + 5.0
        while st1["moving"] and time.monotonic() < deadline:
            time.sleep(0.05)
            st1 = _state(c)
        assert st1["state"] == "ESTOP" and st1["estop_latched"] and not st1["moving"], st1
    time.sleep(0.2)
    st2 = _state(c)
    assert st2["positions"] == st1["positions"]  # halted, nothing drifts
    assert abs(st1["positions"]["middle_j2_shoulder"]) > 1e-3  # it had moved, not reached
    # Everything but reset is refused while latched.
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 409 and "ESTOP" in r.json()["detail"]
    r = c.post("/api/plans", json={"arm": "middle", "goal": SMALL}, headers=AUTH)
    assert r.status_code == 409 and "e-stop" in r.json()["detail"]
    assert c.post("/api/stop", headers=AUTH).json()["state"] == "ESTOP"
    r = c.post("/api/estop/reset", headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "IDLE"
    assert c.post("/api/estop/reset", headers=AUTH).status_code == 409  # nothing to reset
    # The old plan is gone for good; a new plan from where the arm halted works.
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 409
    again = _plan(c, SMALL, scale=any_srv.scale)
    assert again["path_deg"][0] == pytest.approx(
        [math.degrees(st1["positions"]["middle_j2_shoulder"]),
         math.degrees(st1["positions"]["middle_j3_elbow"])], abs=1e-6)
    kinds = _log_kinds(c)
    assert "estop" in kinds and "reset" in kinds
    end = next(x for x in c.get("/api/log").json()["records"] if x["kind"] == "execute_end")
    assert end["detail"]["outcome"] == "estop"


def test_controlled_stop_mid_motion(any_srv: Server) -> None:
    c = any_srv.client
    plan = _plan(c, TARGET, scale=any_srv.scale)
    assert _approve(c, plan).status_code == 200
    assert c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH).status_code == 202
    time.sleep(0.5)
    assert _state(c)["moving"]
    assert c.post("/api/stop", headers=AUTH).status_code == 200
    st = _wait_state(c, {"STOPPED", "DONE", "FAULT"}, timeout=10)
    assert st["state"] == "STOPPED" and not st["moving"]
    assert all(v == 0.0 for v in st["velocities"].values())
    time.sleep(0.2)
    assert _state(c)["positions"] == st["positions"]  # at rest, short of the goal
    assert math.degrees(st["positions"]["middle_j2_shoulder"]) != pytest.approx(
        PAPER_TARGET_DEG[0], abs=0.5)
    end = next(x for x in c.get("/api/log").json()["records"] if x["kind"] == "execute_end")
    assert end["detail"]["outcome"] == "stopped"


def test_injected_fault_ends_execution_in_fault_until_reset(srv: Server) -> None:
    c = srv.client
    plan = _plan(c, TARGET)
    assert _approve(c, plan).status_code == 200
    srv.app.state.bridge.inject_fault("joint_stuck", "middle_j2_shoulder")
    assert c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH).status_code == 202
    st = _wait_state(c, {"FAULT", "DONE"}, timeout=10)
    assert st["state"] == "FAULT" and "middle_j2_shoulder" in st["fault"]
    r = c.post("/api/plans", json={"arm": "middle", "goal": SMALL}, headers=AUTH)
    assert r.status_code == 409 and "fault" in r.json()["detail"]
    srv.app.state.bridge.clear_injected_faults()
    r = c.post("/api/fault/reset", headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "IDLE"
    kinds = _log_kinds(c)
    assert "fault" in kinds and kinds[-1] == "reset"


def test_stale_plan_is_refused_after_another_arm_moved(srv: Server) -> None:
    c = srv.client
    plan = _plan(c, SMALL)
    assert _approve(c, plan).status_code == 200
    # Someone moves the right arm's wrist roll (e.g. by hand or another controller).
    bridge = srv.app.state.bridge
    q0 = bridge.read_state().positions["right_j6_wrist_roll"]
    bridge.execute(np.array([0.0, 0.5]), np.array([[q0], [q0 + 0.05]]), ["right_j6_wrist_roll"])
    assert bridge.wait(5.0) is not None
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 409
    body = r.json()
    assert body["error"] == "stale_plan" and "right_j6_wrist_roll" in body["detail"]
    st = _state(c)
    assert st["state"] == "APPROVED" and not st["moving"]
    assert st["positions"]["middle_j2_shoulder"] == 0.0  # the middle arm never moved
    # Re-planning from the new state works end to end.
    fresh = _plan(c, SMALL)
    assert fresh["hash"] != plan["hash"]
    assert _approve(c, fresh).status_code == 200
    assert c.post(f"/api/plans/{fresh['id']}/execute", headers=AUTH).status_code == 202
    assert _wait_state(c, {"DONE", "FAULT"}, 10)["state"] == "DONE"


def test_two_clients_racing_to_execute_exactly_one_wins(srv: Server) -> None:
    c = srv.client
    plan = _plan(c, SMALL)
    assert _approve(c, plan).status_code == 200
    barrier = threading.Barrier(4)
    codes: list[int] = []

    def go() -> None:
        with httpx.Client(base_url=srv.url, timeout=30) as own:
            barrier.wait()
            codes.append(own.post(f"/api/plans/{plan['id']}/execute", headers=AUTH).status_code)

    threads = [threading.Thread(target=go) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(codes) == [202, 409, 409, 409]
    assert _wait_state(c, {"DONE", "FAULT"}, 10)["state"] == "DONE"
    assert _log_kinds(c).count("execute_start") == 1


BAD_BODIES = [
    pytest.param(b"{not json", id="malformed-json"),
    pytest.param(b'{"arm": "middle", "goal": {"kind": "joints", "j2_deg": NaN, "j3_deg": 1}}',
                 id="nan"),
    pytest.param(b'{"arm": "middle", "goal": {"kind": "joints", "j2_deg": Infinity, '
                 b'"j3_deg": 1}}', id="inf"),
    pytest.param(b'{"arm": "top", "goal": {"kind": "joints", "j2_deg": 1, "j3_deg": 1}}',
                 id="unknown-arm"),
    pytest.param(b'{"arm": "middle", "goal": {"kind": "joints", "j2_deg": 1, "j3_deg": 175}}',
                 id="out-of-limit"),
    pytest.param(b'{"arm": "middle", "goal": {"kind": "joints", "j2_deg": 1, "j3_deg": 1e9}}',
                 id="absurd-angle"),
    pytest.param(b'{"arm": "middle", "goal": {"kind": "joints", "j2_deg": 1, "j3_deg": 1}, '
                 b'"velocity_scale": 0}', id="zero-speed"),
    pytest.param(b'{"arm": "middle", "goal": {"kind": "joints", "j2_deg": 1, "j3_deg": 1}, '
                 b'"clearance_mm": -1}', id="negative-clearance"),
    pytest.param(b'{"arm": "middle", "goal": {"kind": "joints", "j2_deg": "1", "j3_deg": 1}, '
                 b'"speed": 1}', id="unknown-field"),
    pytest.param(b'{"arm": "middle"}', id="no-goal"),
    pytest.param(b'{"arm": "middle", "goal": {"kind": "pose", "position_m": [0, 0], '
                 b'"rpy_deg": [0, 0, 0]}}', id="short-position"),
    pytest.param(b"[]", id="array"),
]


@pytest.mark.parametrize("body", BAD_BODIES)
def test_bad_plan_requests_are_4xx_and_change_nothing(srv: Server, body: bytes) -> None:
    c = srv.client
    before = _state(c)
    r = c.post("/api/plans", content=body,
               headers={**AUTH, "Content-Type": "application/json"})
    assert 400 <= r.status_code < 500, r.text
    data = r.json()
    assert set(data) == {"error", "detail"} and data["detail"]
    assert "Traceback" not in r.text
    after = _state(c)
    assert after["state"] == before["state"] == "IDLE"
    assert after["latest_plans"] == {} and after["positions"] == before["positions"]
    last = c.get("/api/log").json()["records"][0]
    assert last["kind"] == "refused" and last["client"] == "pytest"


def test_out_of_limit_goal_message_names_the_limits(srv: Server) -> None:
    r = srv.client.post("/api/plans", json={"arm": "middle", "goal": {
        "kind": "joints", "j2_deg": 0, "j3_deg": 175}}, headers=AUTH)
    assert r.status_code == 422
    assert r.json() == {"error": "invalid_goal", "detail": r.json()["detail"]}
    assert "middle_j3_elbow" in r.json()["detail"] and "170" in r.json()["detail"]


def test_other_bad_inputs(srv: Server) -> None:
    c = srv.client
    plan = _plan(c, SMALL)
    bad = [
        c.post(f"/api/plans/{plan['id']}/approve", content=b"{", headers={
            **AUTH, "Content-Type": "application/json"}),
        c.post(f"/api/plans/{plan['id']}/approve", json={"hash": "xyz"}, headers=AUTH),
        c.post(f"/api/plans/{plan['id']}/approve", json={}, headers=AUTH),
        c.post("/api/plans/not-hex!/approve", json={"hash": plan["hash"]}, headers=AUTH),
        c.get("/api/plans/0123abcd"),
        c.get("/api/log", params={"limit": 0}),
        c.get("/api/log", params={"limit": "many"}),
        c.get("/api/log", params={"before_id": -3}),
        c.get("/api/nothing-here"),
        c.delete("/api/state"),
    ]
    for r in bad:
        assert 400 <= r.status_code < 500, (r.request.url, r.text)
        assert set(r.json()) == {"error", "detail"}
    assert _state(c)["state"] == "PLANNED"


def test_unexpected_errors_answer_500_without_a_traceback(srv: Server,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    def broken() -> None:
        raise RuntimeError("secret internals")

    monkeypatch.setattr(srv.app.state.service, "state", broken)
    r = srv.client.get("/api/state")
    assert r.status_code == 500
    assert r.json() == {"error": "internal_error",
                        "detail": "internal error; it was logged on the server"}
    assert "secret" not in r.text


# -- auth ------------------------------------------------------------------------------------
COMMANDS = ["/api/plans", "/api/plans/abc/approve", "/api/plans/abc/execute", "/api/stop",
            "/api/estop", "/api/estop/reset", "/api/fault/reset"]


def test_commands_need_the_token_reads_do_not(srv: Server) -> None:
    c = srv.client
    for path in COMMANDS:
        r = c.post(path, json={})
        assert r.status_code == 401, path
        assert r.json()["error"] == "unauthorized"
        assert r.headers["www-authenticate"] == "Bearer"
        r = c.post(path, json={}, headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 403, path
        assert r.json()["error"] == "forbidden"
        r = c.post(path, json={}, headers={"Authorization": f"Basic {TOKEN}"})
        assert r.status_code in (401, 403), path
    st = _state(c)
    assert st["state"] == "IDLE" and not st["estop_latched"]  # the refused e-stop did nothing
    assert c.get("/api/log").status_code == 200
    assert c.get("/docs").status_code == 200
    assert "/api/plans" in c.get("/openapi.json").json()["paths"]


# -- restart ---------------------------------------------------------------------------------
def _spawn(data_dir: Path, port: int) -> subprocess.Popen:
    env = {**os.environ, "MANDIBLE_TOKEN": TOKEN, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-m", "app", "--no-console", "--port", str(port), "--data-dir",
         str(data_dir)],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _wait_up(url: str, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 120  # a wait, not a timing: start-up at load 9 took > 30 s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        try:
            if httpx.get(f"{url}/api/state", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            time.sleep(0.1)
    raise AssertionError("server did not come up")


def test_killed_server_restarts_with_its_audit_log(tmp_path: Path) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = _spawn(tmp_path, port)
    try:
        _wait_up(url, proc)
        with httpx.Client(base_url=url, timeout=30) as c:
            plan = _plan(c, SMALL)
            assert c.post("/api/stop", headers=AUTH).status_code == 200
            before = c.get("/api/log").json()["records"]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    life = ("service_start", "service_stop")
    assert [r["kind"] for r in before if r["kind"] not in life] == ["stop", "plan"]
    assert [r["kind"] for r in before][-1] == "service_start"
    plan_rec = next(r for r in before if r["kind"] == "plan")
    assert plan_rec["plan_id"] == plan["id"]

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = _spawn(tmp_path, port)
    try:
        _wait_up(url, proc)
        with httpx.Client(base_url=url, timeout=30) as c:
            after = c.get("/api/log").json()["records"]
            # The old records are all there, unchanged, below this run's start record; the
            # kill was an unclean end, and the service says so.
            assert after[0]["kind"] == "service_start"
            assert after[0]["detail"]["recovery"] is not None
            assert after[1:] == before
            assert c.get("/api/state").json()["state"] == "RECOVERY"
            assert c.post("/api/estop", headers=AUTH).status_code == 200
            page = c.get("/api/log", params={"limit": 3}).json()
            assert [r["kind"] for r in page["records"]] == ["estop", "service_start", "stop"]
            older = c.get("/api/log", params={"before_id": page["next_before_id"]}).json()
            assert [r["kind"] for r in older["records"]] == ["plan", "service_start"]
            assert older["records"][0]["id"] < page["records"][-1]["id"]
    finally:
        proc.terminate()
        proc.wait(10)


# -- Host check (DNS rebinding) ------------------------------------------------------------
def test_a_foreign_host_header_gets_403_on_every_route_and_commands_nothing(
        tmp_path: Path) -> None:
    """A DNS-rebinding page reaches 127.0.0.1 with its own name in Host: it must not read the
    state or the audit trail, nor reach any route (docs, 404s) behind the check."""
    srv = LiveServer(tmp_path, TOKEN, allowed_hosts=("or-pc.local",))
    try:
        c, port = srv.client, srv.port
        before = c.get("/api/log").json()["records"]
        for host in ("evil.example", f"evil.example:{port}", "127.0.0.1", f"127.0.0.1:{port + 1}",
                     f"or-pc.local:{port + 1}", f"localhost.:{port}", "[::1]"):
            for path in ("/api/state", "/api/log", "/docs", "/openapi.json", "/api/control",
                         "/api/zones", "/no/such/route"):
                r = c.get(path, headers={"Host": host})
                assert r.status_code == 403, (host, path)
                assert r.json()["error"] == "forbidden_host"
            r = c.post("/api/estop", headers={**AUTH, "Host": host})
            assert r.status_code == 403 and r.json()["error"] == "forbidden_host"
        assert not _state(c)["estop_latched"]
        assert c.get("/api/log").json()["records"] == before  # nothing was commanded or logged
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}",
                     f"LOCALHOST:{port}", f"or-pc.local:{port}"):
            assert c.get("/api/state", headers={"Host": host}).status_code == 200, host
    finally:
        srv.stop()


def test_the_cross_arm_clearance_names_its_own_pair_of_arms(srv: Server) -> None:
    # The plan's cross-arm clearance is between links of two different arms; closest_pair
    # belongs to min_distance_mm (which may be two links of one arm): the console showed
    # that pair beside the cross-arm figure (issue 13, defect 2).
    v = _plan(srv.client, TARGET)["verification"]
    a, b = v["cross_arm_pair"]
    assert a.split("_")[0] != b.split("_")[0], v
    assert {a.split("_")[0], b.split("_")[0]} >= {"middle"}
    assert v["min_cross_arm_clearance_mm"] >= v["min_distance_mm"]
