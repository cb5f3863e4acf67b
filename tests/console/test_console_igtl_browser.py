"""Issue 17's acceptance end to end: ``python -m app`` with its OpenIGTLink server and its
console, a pyigtl client as the navigation system, and a surgeon in Debian's chromium
(Playwright).

The client sends the fiducials in both frames (``POINT ImageFiducials``/``RobotFiducials``)
and a target in the image frame (``TRANSFORM Target_Middle_3``). The console shows the
proposed target; nothing moves. The surgeon adopts it, plans, plays the preview, approves and
executes with the console's own buttons; the robot's middle tool reaches the target (URDF FK
with yourdfpy of the service's state). Meanwhile the client receives ``MiddleTool`` at the
configured rate, and once the motion is done they agree with the URDF FK of the final state
within 0.1 mm.

Nothing here looks inside the app: outcomes come from the page, the service's HTTP API and
what the pyigtl client received. Every wait is bounded; nothing asserts how long anything
took.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import pytest
from app_process import start_app
from browser import TIMEOUT_MS, VIEWPORT, click, launch, wait_for
from live_server import free_port
from playwright.sync_api import Browser, Page, expect, sync_playwright
from pyigtl import OpenIGTLinkClient, PointMessage, StringMessage, TransformMessage
from scipy.spatial.transform import Rotation

from robot_description.generate import URDF_DIR

yourdfpy = pytest.importorskip("yourdfpy")

REPO = Path(__file__).resolve().parents[2]
TOKEN = "igtl-e2e-service-token-0123456789"
LOGIN = "igtl-e2e-console-login-0123456789abc"
RATE_HZ = 10.0  # not the default 20: the client must see the configured rate
HOLDING = re.compile(r"^You hold control \(operator, browser")
DEVICE = "Target_Middle_3"
# A made-up image frame: rotated 30 deg about z and shifted (mm on the wire, m in the API).
T_IMG = np.eye(4)
T_IMG[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
T_IMG[:3, 3] = [0.12, -0.05, 0.03]
URDF = yourdfpy.URDF.load(str(URDF_DIR / "robot.urdf"), load_meshes=False)


@dataclass
class App:
    """``python -m app`` with OpenIGTLink and the console, and what it printed."""

    proc: subprocess.Popen[str]
    api: int
    igtl: int
    console_url: str
    output: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.http = httpx.Client(base_url=f"http://127.0.0.1:{self.api}", timeout=30)

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def joints(self) -> dict[str, float]:
        st = self.state()
        return {**st["positions"], **st["passive"]}

    def log(self, limit: int = 20) -> list[dict]:
        return self.http.get("/api/log", params={"limit": limit}).json()["records"]


def _wait_printed(app_proc: subprocess.Popen[str], seen: list[str], marker: str,
                  timeout: float) -> str:
    """The rest of the first printed line holding ``marker`` (asserting the process lives)."""
    deadline = time.monotonic() + timeout
    while True:
        for line in list(seen):
            if marker in line:
                return line.split(marker, 1)[1].strip()
        assert time.monotonic() < deadline, f"{marker!r} not printed:\n" + "".join(seen)
        assert app_proc.poll() is None, "python -m app exited:\n" + "".join(seen)
        time.sleep(0.1)


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[App]:
    tmp = tmp_path_factory.mktemp("igtl-e2e")
    api, ui, igtl = free_port(), free_port(), free_port()
    env = {**os.environ, "MANDIBLE_TOKEN": TOKEN, "MANDIBLE_CONSOLE_TOKEN": LOGIN,
           "MANDIBLE_SERVICE_HEARTBEAT_TIMEOUT_S": "2.0", "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": str(REPO)}
    proc, seen = start_app(["--port", str(api), "--console-port", str(ui),
                            "--data-dir", str(tmp / "data"), "--igtl-port", str(igtl),
                            "--igtl-rate-hz", str(RATE_HZ), "--plan-workers", "1",
                            "--lease-timeout-s", "1.5"], env)
    try:
        printed_igtl = _wait_printed(proc, seen, "mandible OpenIGTLink server:", 120)
        assert printed_igtl == f"127.0.0.1:{igtl}", printed_igtl
        url = _wait_printed(proc, seen, "operator console:", 120)
        a = App(proc, api, igtl, url, seen)
        yield a
        a.http.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as pw:
        b = launch(pw)
        yield b
        b.close()


@pytest.fixture(scope="module", autouse=True)
def _patient_expect() -> Iterator[None]:
    """Assertions wait as long as the pages may take on a loaded machine (this module)."""
    expect.set_options(timeout=TIMEOUT_MS)
    yield
    expect.set_options(timeout=5_000)  # Playwright's default


class Received:
    """What a pyigtl client receives, collected on a thread: pyigtl keeps only the newest
    message per device, so it is polled faster than the rate and each message is kept once
    (by its time stamp)."""

    DEVICES = ("MiddleTool", "RobotState")

    def __init__(self, client: OpenIGTLinkClient) -> None:
        self.client = client
        self.messages: dict[str, list[tuple[float, object]]] = {d: [] for d in self.DEVICES}
        self._lock = threading.Lock()
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, name="igtl-received", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._quit.is_set():
            for device in self.DEVICES:
                m = self.client.wait_for_message(device, timeout=0)
                if m is not None:
                    with self._lock:
                        seen = self.messages[device]
                        if not seen or seen[-1][0] != m.timestamp:
                            seen.append((float(m.timestamp), m))
            time.sleep(0.005)

    def of(self, device: str) -> list[tuple[float, object]]:
        with self._lock:
            return list(self.messages[device])

    def stop(self) -> None:
        self._quit.set()
        self._thread.join(timeout=5)


@pytest.fixture
def navigation(app: App) -> Iterator[tuple[OpenIGTLinkClient, Received]]:
    """A pyigtl client connected to the app's OpenIGTLink server, its messages collected."""
    client = OpenIGTLinkClient(port=app.igtl)
    try:
        wait_for(client.is_connected, 30, "the pyigtl client connected")
        received = Received(client)
        try:
            yield client, received
        finally:
            received.stop()
    finally:
        client.stop()


def _urdf_tool(joints: dict[str, float], arm: str = "middle") -> np.ndarray:
    """(4, 4) robot frame <- the arm's tool [m] by yourdfpy's FK of the URDF."""
    URDF.update_cfg({j: joints[j] for j in URDF.actuated_joint_names})
    return np.array(URDF.get_transform(f"{arm}_tool", URDF.base_link))


def _open(app: App, browser: Browser) -> Page:
    """A console page, logged in, the software-WebGL alert closed by a dispatched click (an
    ordinary one waits on the animating canvas on a loaded machine)."""
    page = browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(app.console_url)
    page.get_by_role("button", name="EMERGENCY STOP").wait_for()
    page.locator("canvas[data-engine]").wait_for()
    alert = page.locator("#webgl-software-rendering button")
    if alert.count():
        alert.first.dispatch_event("click")
    return page


def _unmoved(app: App, before: dict[str, float], when: str) -> None:
    now = app.joints()
    moved = {n: now[n] - v for n, v in before.items() if abs(now[n] - v) > 1e-9}
    assert not moved, f"joints moved {when}: {moved}"


def _input_mm(page: Page, label: str) -> float:
    return float(page.get_by_label(label, exact=True).input_value())


def test_an_igtl_target_is_shown_adopted_planned_approved_executed_and_reached(
        app: App, browser: Browser, navigation: tuple[OpenIGTLinkClient, Received]) -> None:
    client, received = navigation
    assert app.state()["state"] == "IDLE"
    page = _open(app, browser)
    click(page, "Take control")
    expect(page.get_by_text(HOLDING)).to_be_visible()
    start = app.joints()

    # -- the navigation system: fiducials in both frames, then a target in the image frame --
    rng = np.random.default_rng(17)
    robot_pts = rng.uniform([-0.1, -0.1, 0.0], [0.3, 0.2, 0.2], (6, 3))
    image_pts = (robot_pts - T_IMG[:3, 3]) @ T_IMG[:3, :3]  # T_IMG maps image -> robot
    names = [f"F{i}" for i in range(6)]
    client.send_message(PointMessage(positions=image_pts * 1e3, names=names,
                                     device_name="ImageFiducials"), wait=True)
    client.send_message(PointMessage(positions=robot_pts[::-1] * 1e3, names=names[::-1],
                                     device_name="RobotFiducials"), wait=True)
    reg = wait_for(lambda: app.http.get("/api/registration").json(), 30, "a registration")
    assert reg["fiducials"] == 6 and reg["fre_rms_mm"] < 0.01, reg
    # The middle tool a little away from where it is (the URDF's FK), in the image frame.
    goal = dict(start)
    goal["middle_j2_shoulder"] += math.radians(-12.0)
    goal["middle_j3_elbow"] += math.radians(20.0)
    target_robot = _urdf_tool(goal)
    moved_by_mm = np.linalg.norm(target_robot[:3, 3] - _urdf_tool(start)[:3, 3]) * 1e3
    assert moved_by_mm > 20.0, moved_by_mm  # far enough that reaching it proves something
    wire = np.linalg.inv(T_IMG) @ target_robot
    wire[:3, 3] *= 1e3
    client.send_message(TransformMessage(wire, device_name=DEVICE), wait=True)
    proposed = wait_for(lambda: [t for t in app.http.get("/api/targets").json()["targets"]
                                 if t["source"] == f"igtl:{DEVICE}"], 30, "the proposed target")
    t = proposed[-1]
    assert t["arm"] == "middle" and t["step"] == "3" and t["frame"] == "image", t
    assert np.allclose(t["goal"]["position_m"], target_robot[:3, 3], atol=1e-4), t

    # -- the console shows it; nothing moves by itself ------------------------------------------
    expect(page.get_by_text(re.compile(
        rf"middle arm step 3 \(igtl:{DEVICE}\) at .*image frame through the registration"))
    ).to_be_visible()
    x, y, z = (v * 1e3 for v in t["goal"]["position_m"])
    assert abs(_input_mm(page, "Target x [mm]") - x) > 1.0  # not the target yet
    st = app.state()
    assert st["state"] == "IDLE" and st["latest_plans"].get("middle") is None, st
    _unmoved(app, start, "after the proposal arrived")

    # -- the surgeon adopts it ------------------------------------------------------------------
    click(page, "Adopt proposed target")
    for label, want in (("Target x [mm]", x), ("Target y [mm]", y), ("Target z [mm]", z)):
        wait_for(lambda lb=label, w=want: abs(_input_mm(page, lb) - w) < 0.11, 30,
                 f"the page's {label} at the proposal ({want:.1f})")
    st = app.state()
    assert st["state"] == "IDLE" and st["latest_plans"].get("middle") is None, st
    _unmoved(app, start, "after Adopt")

    # -- plan, preview, approve with the stepper's buttons ----------------------------------------
    click(page, "Plan")
    plan_id = wait_for(lambda: app.state()["latest_plans"].get("middle"), 90,
                       "a plan of the middle arm")
    expect(page.get_by_text(f"Plan {plan_id[:8]}")).to_be_visible()
    plan = app.http.get(f"/api/plans/{plan_id}").json()["plan"]
    assert plan["arm"] == "middle"
    expect(page.get_by_role("button", name="Play preview")).to_be_enabled()
    click(page, "Play preview")
    expect(page.get_by_role("button", name="Approve...")).to_be_enabled()
    click(page, "Approve...")
    dialog = page.get_by_role("dialog")
    expect(dialog.get_by_text("Duration")).to_be_visible()
    dialog.get_by_role("button", name="Confirm approval").click()
    wait_for(lambda: app.state()["approved_plan"] == plan_id, 30, "the approval")
    expect(page.get_by_role("button", name="Execute")).to_be_enabled()
    assert app.state()["state"] == "APPROVED"
    _unmoved(app, start, "before Execute")

    # -- execute: the robot reaches the target --------------------------------------------------
    t_execute = time.time()
    click(page, "Execute")
    end = wait_for(lambda: (s := app.state())["state"] in ("DONE", "STOPPED", "FAULT", "ESTOP")
                   and not s["moving"] and s, plan["trajectory"]["duration_s"] + 90,
                   "the end of the motion")
    assert end["state"] == "DONE", (end["state"], end.get("reason"), app.log(8))
    final = {**end["positions"], **end["passive"]}
    reached = _urdf_tool(final)
    miss_mm = np.linalg.norm(reached[:3, 3] - target_robot[:3, 3]) * 1e3
    assert miss_mm < 1.0, f"the middle tool is {miss_mm:.2f} mm from the target"
    expect(page.get_by_text("Robot: DONE")).to_be_visible()

    # -- what the navigation system received ----------------------------------------------------
    # The bridge's own state says DONE: from that batch on, every MiddleTool is the final
    # pose. Collect 3 s of them.
    done_at = wait_for(lambda: next((ts for ts, m in received.of("RobotState")
                                     if ts >= t_execute and isinstance(m, StringMessage)
                                     and json.loads(m.string)["state"] == "DONE"), None),
                       30, "RobotState DONE over OpenIGTLink")
    window_s = 3.0
    after = wait_for(lambda: (ms := [(ts, m) for ts, m in received.of("MiddleTool")
                                     if ts >= done_at]) and ms[-1][0] >= done_at + window_s
                     and ms, 60, f"{window_s:g} s of MiddleTool after DONE")
    for ts, m in after:
        assert isinstance(m, TransformMessage)
        err_mm = np.linalg.norm(m.matrix[:3, 3] - reached[:3, 3] * 1e3)
        assert err_mm < 0.1, f"MiddleTool at {ts:.3f} is {err_mm:.3f} mm from the URDF FK"
        assert np.allclose(m.matrix[:3, :3], reached[:3, :3], atol=1e-5), m.matrix
    # The rate, over the motion and the 3 s after it (the server's time stamps of what the
    # client received; pyigtl keeps only the newest per device, so a busy machine may lose a
    # few: the median interval is the rate, the count bounds the losses).
    stamps = np.array([ts for ts, _ in received.of("MiddleTool")
                       if t_execute <= ts <= done_at + window_s])
    span = stamps[-1] - stamps[0]
    expected = span * RATE_HZ
    assert 0.6 * expected <= len(stamps) - 1 <= 1.2 * expected + 1, (
        f"{len(stamps) - 1} MiddleTool intervals in {span:.2f} s at {RATE_HZ:g} Hz")
    median = float(np.median(np.diff(stamps)))
    assert abs(median - 1.0 / RATE_HZ) < 0.15 / RATE_HZ, f"median interval {median:.4f} s"
    page.close()
