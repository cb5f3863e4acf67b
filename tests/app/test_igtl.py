"""OpenIGTLink (issue 17): a pyigtl client against the running service's OpenIGTLink server:
targets and fiducials in (proposed targets, never a motion), tool poses and state out, and
malformed or unknown messages refused without harm."""

from __future__ import annotations

import json
import math
import os
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from live_server import Server, free_port
from pyigtl import OpenIGTLinkClient, PointMessage, StringMessage, TransformMessage
from scipy.spatial.transform import Rotation

from app.igtl.bridge import STALE_AFTER_S, IgtlBridge, IgtlOptions
from robot_description.generate import URDF_DIR

yourdfpy = pytest.importorskip("yourdfpy")

TOKEN = "igtl-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
RATE_HZ = 20.0
# A made-up image frame: rotated 30 deg about z and shifted (mm on the wire, m in the API).
T_IMG = np.eye(4)
T_IMG[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
T_IMG[:3, 3] = [0.12, -0.05, 0.03]


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, IgtlBridge]]:
    srv = Server(tmp_path_factory.mktemp("igtl"), TOKEN)
    bridge = IgtlBridge(srv.url, TOKEN, IgtlOptions(port=0, rate_hz=RATE_HZ))
    bridge.start()
    yield srv, bridge
    bridge.stop()
    srv.stop()


@pytest.fixture
def client(rig: tuple[Server, IgtlBridge]) -> Iterator[OpenIGTLinkClient]:
    c = OpenIGTLinkClient(port=rig[1].port)
    deadline = time.monotonic() + 10
    while not c.is_connected():
        assert time.monotonic() < deadline, "pyigtl client did not connect"
        time.sleep(0.05)
    yield c
    c.stop()


def _wait_for(pred, timeout: float = 10.0):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(0.05)
    return None


def _urdf_tool(state: dict, arm: str) -> np.ndarray:
    robot = yourdfpy.URDF.load(str(URDF_DIR / "robot.urdf"), load_meshes=False)
    cfg = {**state["positions"], **state["passive"]}
    robot.update_cfg({j: cfg[j] for j in robot.actuated_joint_names})
    return robot.get_transform(f"{arm}_tool", robot.base_link)


def test_tool_poses_and_state_are_sent_at_the_rate_and_agree_with_the_urdf(
        rig: tuple[Server, IgtlBridge], client: OpenIGTLinkClient) -> None:
    srv, _ = rig
    st = srv.client.get("/api/state").json()
    for arm in ("left", "middle", "right"):
        msg = client.wait_for_message(f"{arm.capitalize()}Tool", timeout=5)
        assert isinstance(msg, TransformMessage)
        want = _urdf_tool(st, arm)
        assert np.allclose(msg.matrix[:3, 3], want[:3, 3] * 1e3, atol=0.1)  # mm, within 0.1
        assert np.allclose(msg.matrix[:3, :3], want[:3, :3], atol=1e-5)
    state = client.wait_for_message("RobotState", timeout=5)
    assert isinstance(state, StringMessage) and json.loads(state.string)["state"] == "IDLE"
    # The rate: count the middle tool's messages over 2 s (pyigtl keeps the newest per device,
    # so count by their time stamps).
    stamps = set()
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        m = client.wait_for_message("MiddleTool", timeout=0.5)
        if m is not None:
            stamps.add(round(m.timestamp, 4))
    assert 0.5 * 2 * RATE_HZ <= len(stamps) <= 1.5 * 2 * RATE_HZ


def test_fiducials_register_and_an_image_target_becomes_a_proposed_target_that_plans(
        rig: tuple[Server, IgtlBridge], client: OpenIGTLinkClient) -> None:
    srv, _ = rig
    c = srv.client
    rng = np.random.default_rng(7)
    robot_pts = rng.uniform([-0.1, -0.1, 0.0], [0.3, 0.2, 0.2], (6, 3))
    image_pts = (robot_pts - T_IMG[:3, 3]) @ T_IMG[:3, :3]  # T_IMG maps image -> robot
    names = [f"F{i}" for i in range(6)]
    client.send_message(PointMessage(positions=image_pts * 1e3, names=names,
                                     device_name="ImageFiducials"), wait=True)
    client.send_message(PointMessage(positions=robot_pts[::-1] * 1e3, names=names[::-1],
                                     device_name="RobotFiducials"), wait=True)
    reg = _wait_for(lambda: c.get("/api/registration").json())
    assert reg is not None and reg["fiducials"] == 6 and reg["fre_rms_mm"] < 0.01
    # The middle tool a little away from where it is, expressed in the image frame.
    st = c.get("/api/state").json()
    goal_state = {**st["positions"], **st["passive"]}
    goal_state["middle_j2_shoulder"] += math.radians(-12.0)
    goal_state["middle_j3_elbow"] += math.radians(20.0)
    robot = yourdfpy.URDF.load(str(URDF_DIR / "robot.urdf"), load_meshes=False)
    robot.update_cfg({j: goal_state[j] for j in robot.actuated_joint_names})
    target_robot = robot.get_transform("middle_tool", robot.base_link)
    target_image = np.linalg.inv(T_IMG) @ target_robot
    wire = target_image.copy()
    wire[:3, 3] *= 1e3
    client.send_message(TransformMessage(wire, device_name="Target_Middle_3"), wait=True)
    got = _wait_for(lambda: [t for t in c.get("/api/targets").json()["targets"]
                             if t["source"] == "igtl:Target_Middle_3"])
    assert got, "no proposed target"
    t = got[-1]
    assert t["arm"] == "middle" and t["step"] == "3" and t["frame"] == "image"
    assert np.allclose(t["goal"]["position_m"], target_robot[:3, 3], atol=1e-4)
    assert c.get("/api/state").json()["state"] == "IDLE"  # proposed, nothing moved
    # The surgeon plans, approves and executes it: the robot reaches it.
    r = c.post("/api/plans", headers=AUTH, json={"arm": "middle", "goal": t["goal"],
                                                  "velocity_scale": 1.0})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert c.post(f"/api/plans/{plan['id']}/approve", headers=AUTH,
                  json={"hash": plan["hash"]}).status_code == 200
    assert c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH).status_code == 202
    done = _wait_for(lambda: (s := c.get("/api/state").json())["state"] == "DONE" and s,
                     timeout=plan["trajectory"]["duration_s"] + 15)
    assert done
    reached = _urdf_tool(done, "middle")
    assert np.linalg.norm(reached[:3, 3] - target_robot[:3, 3]) < 1e-3  # within 1 mm
    # And the tool pose sent over OpenIGTLink follows: within 0.1 mm of the URDF FK.
    msg = _wait_for(lambda: (m := client.wait_for_message("MiddleTool", timeout=1)) is not None
                    and np.allclose(m.matrix[:3, 3], reached[:3, 3] * 1e3, atol=0.1) and m)
    assert msg


def test_malformed_and_unknown_messages_change_nothing_and_the_server_goes_on(
        rig: tuple[Server, IgtlBridge], client: OpenIGTLinkClient) -> None:
    srv, bridge = rig
    c = srv.client
    before_targets = c.get("/api/targets").json()
    before_reg = c.get("/api/registration").json()
    refused0 = bridge.stats["refused"]
    # Unknown device, unknown fiducial list, a message type not used, mismatched lists.
    client.send_message(TransformMessage(np.eye(4), device_name="Foo"), wait=True)
    client.send_message(PointMessage(positions=np.zeros((3, 3)), device_name="Pts"), wait=True)
    client.send_message(StringMessage("hello", device_name="Note"), wait=True)
    client.send_message(PointMessage(positions=np.eye(3), device_name="ImageFiducials"),
                        wait=True)
    client.send_message(PointMessage(positions=np.ones((4, 3)), device_name="RobotFiducials"),
                        wait=True)
    # A rotation that is not one (a shear), as a robot-frame target.
    shear = np.eye(4)
    shear[0, 1] = 0.5
    client.send_message(TransformMessage(shear, device_name="RobotTarget_Left"), wait=True)
    # Raw garbage: a bad CRC, then a header claiming a huge body.
    good = TransformMessage(np.eye(4), device_name="RobotTarget_Right").pack()
    bad_crc = good[:50] + struct.pack(">Q", 12345) + good[58:]
    with socket.create_connection(("127.0.0.1", bridge.port), timeout=5) as raw:
        raw.sendall(bad_crc)
        huge = bytearray(good[:58])
        huge[42:50] = struct.pack(">Q", 1 << 40)
        raw.sendall(bytes(huge))
        raw.settimeout(5)
        while raw.recv(65536):  # the server closes this connection
            pass
    assert _wait_for(lambda: bridge.stats["refused"] >= refused0 + 6)
    time.sleep(0.5)
    assert c.get("/api/targets").json() == before_targets
    assert c.get("/api/registration").json() == before_reg
    # The well-behaved client is still served.
    assert client.wait_for_message("MiddleTool", timeout=5) is not None


def test_python_m_app_serves_openigtlink_when_asked(tmp_path: Path) -> None:
    api, igtl = free_port(), free_port()
    env = {**os.environ, "MANDIBLE_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "app", "--no-console", "--port", str(api),
                             "--data-dir", str(tmp_path), "--igtl-port", str(igtl)],
                            cwd=Path(__file__).resolve().parents[2], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines: list[str] = []
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if "OpenIGTLink server:" in line:
                break
        assert f"127.0.0.1:{igtl}" in "".join(lines), "".join(lines)
        c = OpenIGTLinkClient(port=igtl)
        try:
            msg = c.wait_for_message("MiddleTool", timeout=10)
            assert isinstance(msg, TransformMessage)
        finally:
            c.stop()
        proc.terminate()
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


def test_a_target_beyond_the_goal_bounds_is_refused_before_anything_is_logged(
        rig: tuple[Server, IgtlBridge]) -> None:
    # Found by the API fuzzer: 6 m passed the target's bounds but not the pose goal's, so the
    # answer was a 500 after the audit record (fixed: one set of bounds).
    c = rig[0].client
    before = c.get("/api/targets").json()
    last = c.get("/api/log", params={"limit": 1}).json()["records"][0]["id"]
    r = c.post("/api/targets", headers=AUTH, json={"arm": "left", "position_m": [0, 0, 6.0],
                                                    "rpy_deg": [0, 0, 0]})
    assert r.status_code == 422 and r.json()["error"] == "invalid_input", r.text
    new = [x for x in c.get("/api/log", params={"limit": 50}).json()["records"]
           if x["id"] > last]
    assert [x["kind"] for x in new] == ["refused"]  # the refusal, no target record
    assert c.get("/api/targets").json() == before


def _closed_by_server(raw: socket.socket, within_s: float) -> bool:
    """Read (tool poses come in) until the server closes the connection; False if it did
    not within ``within_s``."""
    raw.settimeout(0.2)
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            if not raw.recv(65536):
                return True
        except TimeoutError:
            continue
        except ConnectionError:
            return True
    return False


def test_a_web_page_half_a_header_or_another_protocol_is_disconnected_and_changes_nothing(
        rig: tuple[Server, IgtlBridge], monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    # Any page in the workstation's browser can POST to 127.0.0.1:<port>; a client that sends
    # part of a header and goes silent would hold a client slot for ever; a stream of another
    # version is not OpenIGTLink. Each is disconnected; none changes a target.
    import app.igtl.bridge as igtl_bridge

    monkeypatch.setattr(igtl_bridge, "BODY_TIMEOUT_S", 0.5)
    srv, bridge = rig
    before = srv.client.get("/api/targets").json()
    good = TransformMessage(np.eye(4), device_name="RobotTarget_Middle").pack()
    page = (b"POST /RobotTarget_Middle HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Origin: http://evil.example\r\nContent-Type: text/plain\r\n"
            + f"Content-Length: {len(good)}\r\n\r\n".encode() + good)
    other_version = struct.pack(">H", 9) + good[2:]
    for data in (page, good[:10], other_version):
        with socket.create_connection(("127.0.0.1", bridge.port), timeout=5) as raw:
            raw.sendall(data)
            assert _closed_by_server(raw, 5.0), data[:16]
    text = caplog.text
    assert "an HTTP request on the OpenIGTLink port" in text
    assert "message incomplete after 0.5 s" in text
    assert "header version 9 is not OpenIGTLink's" in text
    time.sleep(0.3)
    assert srv.client.get("/api/targets").json() == before


def test_robot_state_has_the_same_keys_before_the_first_telemetry_as_after(
        rig: tuple[Server, IgtlBridge], client: OpenIGTLinkClient,
        monkeypatch: pytest.MonkeyPatch) -> None:
    # Until the first telemetry sample (a slow service, or one whose telemetry is lost at
    # start) RobotState said {"state", "moving", "reason"}, then {"state", "moving", "fault"}:
    # a navigation script reading "fault" failed on the first messages (the README names
    # state, moving, fault). And a tool pose was sent for joints never measured (all zero).
    import asyncio

    live = client.wait_for_message("RobotState", timeout=5)
    assert isinstance(live, StringMessage)
    assert set(json.loads(live.string)) == {"state", "moving", "fault"}

    async def no_telemetry(self: IgtlBridge) -> None:
        await asyncio.Event().wait()

    monkeypatch.setattr(IgtlBridge, "_telemetry", no_telemetry)
    bridge = IgtlBridge(rig[0].url, TOKEN, IgtlOptions(port=0, rate_hz=RATE_HZ))
    bridge.start()
    try:
        c = OpenIGTLinkClient(port=bridge.port)
        try:
            early = c.wait_for_message("RobotState", timeout=10)
            time.sleep(5 / RATE_HZ)  # several send periods
            pose = c.wait_for_message("MiddleTool", timeout=0.5)
        finally:
            c.stop()
    finally:
        bridge.stop()
    assert isinstance(early, StringMessage)
    state = json.loads(early.string)
    assert set(state) == {"state", "moving", "fault"}
    assert state["state"] == "UNKNOWN" and state["moving"] is None
    assert "no telemetry" in state["fault"]
    assert pose is None, "a tool pose was sent before any joints were measured"


def test_tool_poses_stop_when_telemetry_is_lost_and_the_state_says_so(
        rig: tuple[Server, IgtlBridge], monkeypatch: pytest.MonkeyPatch) -> None:
    # The bridge went on sending the last tool poses, stamped now, while its telemetry was
    # lost: a navigation system could not tell them from live ones.
    import asyncio

    srv, _ = rig
    st = srv.client.get("/api/state").json()

    async def one_sample_then_silence(self: IgtlBridge) -> None:
        self._joints = {k: float(v) for k, v in st["positions"].items()}
        self._joints_at = (time.monotonic(), time.time())
        self._state = {"state": st["state"], "moving": False, "fault": None}
        await asyncio.Event().wait()

    monkeypatch.setattr(IgtlBridge, "_telemetry", one_sample_then_silence)
    bridge = IgtlBridge(srv.url, TOKEN, IgtlOptions(port=0, rate_hz=RATE_HZ))
    bridge.start()
    try:
        t_start = time.time()
        c = OpenIGTLinkClient(port=bridge.port)
        try:
            fresh = c.wait_for_message("MiddleTool", timeout=5)
        finally:
            c.stop()
        time.sleep(STALE_AFTER_S + 0.5)  # the one sample is stale now
        c = OpenIGTLinkClient(port=bridge.port)
        try:
            lost = c.wait_for_message("RobotState", timeout=10)
            time.sleep(5 / RATE_HZ)
            stale_pose = c.wait_for_message("MiddleTool", timeout=0.5)
        finally:
            c.stop()
    finally:
        bridge.stop()
    # While the sample was fresh its pose was sent, stamped with the sample's arrival.
    assert isinstance(fresh, TransformMessage)
    assert t_start - 1.0 <= fresh.timestamp <= t_start + STALE_AFTER_S + 1.0
    assert isinstance(lost, StringMessage)
    state = json.loads(lost.string)
    assert state["state"] == "UNKNOWN" and state["moving"] is None
    assert "no telemetry from the motion service for" in state["fault"]
    assert stale_pose is None, "a stale tool pose was sent as if live"
