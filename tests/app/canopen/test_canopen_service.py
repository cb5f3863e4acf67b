"""The motion service with the CANopen bridge: the real uvicorn server, driven over HTTP, in
front of 18 simulated CiA 402 drives on python-can's virtual bus (``--bridge canopen
--can-interface virtual``: the service starts the simulated drives itself)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import uvicorn
from conftest import fresh_channel
from live_server import Server, free_port

from app.bridge.canopen import CanopenBridge
from app.core.config import Settings
from app.main import create_app
from robot_description.presets import PAPER_TARGET_DEG

TOKEN = "test-token-canopen-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
TARGET = {"kind": "joints", "j2_deg": PAPER_TARGET_DEG[0], "j3_deg": PAPER_TARGET_DEG[1]}
SMALL = {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0}


class CanopenServer:
    """uvicorn serving create_app() with the CANopen bridge on a fresh virtual channel."""

    def __init__(self, data_dir: Path, bridge_config: Path) -> None:
        self.port = free_port()
        self.app = create_app(Settings(
            data_dir=data_dir, token=TOKEN, port=self.port, lease_timeout_s=60.0,
            bridge="canopen", can_interface="virtual", can_channel=fresh_channel("service"),
            bridge_config=bridge_config,
            # The tests reach the simulated drives themselves: the control core runs in a
            # thread of this process (same pipes, shared memory and code as the process mode).
            control_mode="thread"))
        self.server = uvicorn.Server(uvicorn.Config(self.app, host="127.0.0.1", port=self.port,
                                                    log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            assert time.monotonic() < deadline, "server did not start"
            assert self.thread.is_alive(), "server thread died"
            time.sleep(0.02)
        self.client = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=30)

    @property
    def bridge(self) -> CanopenBridge:
        bridge = self.app.state.control.local_bridge
        assert isinstance(bridge, CanopenBridge)
        return bridge

    def stop(self) -> None:
        self.client.close()
        self.server.should_exit = True
        self.thread.join(timeout=15)
        assert not self.thread.is_alive()


@pytest.fixture
def srv(tmp_path: Path, config_path: Path) -> Iterator[CanopenServer]:
    s = CanopenServer(tmp_path, config_path)
    yield s
    s.stop()


def _state(c: httpx.Client) -> dict:
    r = c.get("/api/state")
    assert r.status_code == 200
    return r.json()


def _wait_state(c: httpx.Client, wanted: set[str], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        st = _state(c)
        if st["state"] in wanted or time.monotonic() > deadline:
            return st
        time.sleep(0.05)


def _plan_and_approve(c: httpx.Client, goal: dict) -> dict:
    # Half speed: at full speed the CANopen bridge's trip delay (3 periods) and quick-stop
    # deviation make the tracking envelope larger than the preset's start clearance.
    r = c.post("/api/plans", json={"arm": "middle", "goal": goal, "velocity_scale": 0.5},
               headers=AUTH)
    assert r.status_code == 201, r.text
    plan = r.json()
    r = c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
    assert r.status_code == 200, r.text
    return plan


def test_plan_approve_execute_reaches_the_goal_on_the_drives(srv: CanopenServer) -> None:
    c = srv.client
    st = _state(c)
    assert st["state"] == "IDLE" and not st["moving"] and st["fault"] is None
    assert len(st["positions"]) == 18
    plan = _plan_and_approve(c, TARGET)
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 202, r.text
    duration = plan["trajectory"]["duration_s"]
    st = _wait_state(c, {"DONE", "FAULT", "ESTOP", "STOPPED"}, timeout=duration + 15)
    assert st["state"] == "DONE", st
    q = st["positions"]
    assert math.degrees(q["middle_j2_shoulder"]) == pytest.approx(PAPER_TARGET_DEG[0], abs=0.05)
    assert math.degrees(q["middle_j3_elbow"]) == pytest.approx(PAPER_TARGET_DEG[1], abs=0.05)
    assert not st["moving"]
    # The drives themselves are there too (encoder counts), not only the bridge's view.
    drive = srv.bridge.simulated_drives
    assert drive is not None
    j2 = srv.bridge.config.drive("middle_j2_shoulder")
    counts = drive.drive("middle_j2_shoulder").snapshot().position
    assert math.degrees(j2.to_si(round(counts))) == pytest.approx(PAPER_TARGET_DEG[0], abs=0.05)
    recs = c.get("/api/log").json()["records"]
    end = next(x for x in recs if x["kind"] == "execute_end")
    assert end["detail"]["outcome"] == "done"


def test_drive_dropping_out_mid_motion_is_a_fault_naming_node_and_joint(
        srv: CanopenServer) -> None:
    c = srv.client
    plan = _plan_and_approve(c, TARGET)
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 202, r.text
    time.sleep(0.5)
    assert _state(c)["moving"]
    drives = srv.bridge.simulated_drives
    assert drives is not None
    drives.drive("middle_j3_elbow").drop_out()
    st = _wait_state(c, {"FAULT", "DONE"}, timeout=10)
    assert st["state"] == "FAULT", st
    assert "node 23 (middle_j3_elbow)" in st["fault"]
    recs = c.get("/api/log").json()["records"]
    end = next(x for x in recs if x["kind"] == "execute_end")
    assert end["detail"]["outcome"] == "fault"
    assert "middle_j3_elbow" in end["detail"]["reason"]
    # Refused while the drive is gone; new plans are refused while the fault is latched.
    r = c.post("/api/fault/reset", headers=AUTH)
    assert r.status_code == 409, r.text
    assert "cannot reset: node 23 (middle_j3_elbow)" in r.json()["detail"]
    r = c.post("/api/plans", json={"arm": "middle", "goal": SMALL}, headers=AUTH)
    assert r.status_code == 409 and "fault" in r.json()["detail"]
    assert _wait_state(c, {"never"}, timeout=0.3)["moving"] is False  # the others at rest


def test_get_bridge_shows_the_commissioning_report(srv: CanopenServer) -> None:
    c = srv.client

    def report() -> dict | None:
        r = c.get("/api/bridge")  # open, like the other reads: no token
        assert r.status_code == 200, r.text
        assert r.json()["kind"] == "canopen"
        return r.json()["commissioning"]

    deadline = time.monotonic() + 5.0
    while (rep := report()) is None and time.monotonic() < deadline:
        time.sleep(0.05)  # sent by the control process right after its bridge connected
    assert rep is not None
    assert rep["interface"] == "virtual" and rep["rate_hz"] == 100.0
    assert rep["bitrate"] == 1_000_000 and 0.46 < rep["bus_load_worst"] < 0.48
    assert len(rep["drives"]) == 18
    cfg = srv.bridge.config
    for d in rep["drives"]:
        drive = cfg.drive(d["joint"])
        assert d["node_id"] == drive.node_id
        assert d["identity"]["vendor_id"] == drive.vendor_id == 0xE11
        assert d["identity"]["serial"] == drive.serial
        objects = {(o["index"], o["subindex"]): o for o in d["objects"]}
        for key in (("0x6065", 0), ("0x6066", 0), ("0x607D", 1), ("0x607D", 2), ("0x6007", 0),
                    ("0x605E", 0), ("0x60C2", 1), ("0x1006", 0), ("0x1400", 5)):
            assert objects[key]["written"] and objects[key]["read_back"] == objects[key][
                "value"], (d["joint"], key)
        assert not objects[("0x1018", 1)]["written"]  # checked, not written
    # The virtual bus's drives start fresh each time: no last known position to check.
    assert rep["positions_file"] is None and rep["position_check"] == []
    assert c.post("/api/bridge", headers=AUTH).status_code == 405  # read-only


def test_the_service_gives_the_bridge_its_data_directory(tmp_path: Path) -> None:
    # The CANopen bridge keeps the last known joint positions there and checks the start-up
    # position against them; without it the check is off.
    from app.core.config import Settings
    from app.main import _bridge_spec

    settings = Settings(data_dir=tmp_path, token="t" * 24, bridge="canopen")
    assert _bridge_spec(settings, {}).data_dir == tmp_path


def test_get_bridge_with_the_simulator_has_no_report(tmp_path: Path) -> None:
    server = Server(tmp_path, TOKEN, control_mode="thread")  # the default bridge: "sim"
    try:
        r = server.client.get("/api/bridge")
        assert r.status_code == 200, r.text
        assert r.json() == {"kind": "sim", "commissioning": None}
    finally:
        server.stop()
