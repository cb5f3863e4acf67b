"""Issue 13 defects 3, 4, 5, 8 and 10 in a real browser (Playwright driving Debian's chromium)
against the real motion service with the simulated robot: what stays on screen after an arm
switch and after a stop, the units and wording of the messages, one colour per arm and each
arm's name at its own arm, the zones' short names."""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from browser import TIMEOUT_MS, VIEWPORT, click, fill_number, launch, wait_for
from live_server import Server
from playwright.sync_api import Browser, Page, expect, sync_playwright

from app.console.access import AccessConfig
from app.console.console import ConsoleOptions, OperatorConsole
from app.console.launch import start_console
from app.console.pose_target import PoseTarget, matrix_of_wxyz
from robot_description.colours import ARM_COLOURS, rgb8
from robot_description.kinematics import forward_kinematics
from robot_description.parameters import ARM_NAMES, load_parameters

TOKEN = "console-issue13-token"
LOGIN = "console-issue13-login-0123456789abc"
HOLDING = re.compile(r"^You hold control \(operator, browser")
PARAMS = load_parameters()
ARM = "middle"


class Rig:
    """Service + console + browser for this module (as test_console_browser.py's)."""

    def __init__(self, tmp: Path) -> None:
        self.service = Server(tmp, TOKEN, lease_timeout_s=1.5, service_heartbeat_timeout_s=2.0,
                              plan_workers=1)
        self.console: OperatorConsole = start_console(
            self.service.url, TOKEN, ConsoleOptions(port=0, display_hz=15.0),
            AccessConfig(login_token=LOGIN))
        self.pw = sync_playwright().start()
        self.browser: Browser = launch(self.pw)
        self.http = httpx.Client(base_url=self.service.url, timeout=30)

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def joints(self) -> dict[str, float]:
        st = self.state()
        return {**st["positions"], **st["passive"]}

    def close(self) -> None:
        self.http.close()
        self.browser.close()
        self.pw.stop()
        self.console.close()
        self.service.stop()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    r = Rig(tmp_path_factory.mktemp("console-issue13"))
    yield r
    r.close()


def _open(rig: Rig) -> Page:
    """A console page, the software-WebGL alert closed by a dispatched click (an ordinary one
    waits on the animating canvas on a loaded machine)."""
    page = rig.browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(rig.console.login_url)
    page.get_by_role("button", name="EMERGENCY STOP").wait_for()
    page.locator("canvas[data-engine]").wait_for()
    alert = page.locator("#webgl-software-rendering button")
    if alert.count():
        alert.first.dispatch_event("click")
    return page


@pytest.fixture
def operator(rig: Rig) -> Iterator[Page]:
    page = _open(rig)
    wait_for(lambda: len(rig.console.server.get_clients()) >= 1, what="viser client")
    click(page, "Take control")
    expect(page.get_by_text(HOLDING)).to_be_visible()
    yield page
    if not page.is_closed():
        page.close()
    wait_for(lambda: rig.console.control.holder is None, what="control released on close")


def _select(page: Page, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def _target_near(rig: Rig, arm: str, dj2_deg: float, dj3_deg: float) -> tuple[float, float]:
    """x, y [mm] of ``arm``'s tool with J2, J3 turned by the given angles from where they are."""
    g = rig.joints()
    g[f"{arm}_j2_shoulder"] += math.radians(dj2_deg)
    g[f"{arm}_j3_elbow"] += math.radians(dj3_deg)
    p = PoseTarget.of_tool(PARAMS, arm, g).position * 1e3
    return float(p[0]), float(p[1])


def _plan(page: Page, rig: Rig, target_mm: tuple[float, float]) -> str:
    """Type the target, press Plan; the new plan's id once the panel shows it."""
    fill_number(page, "Target x [mm]", target_mm[0])
    fill_number(page, "Target y [mm]", target_mm[1])
    wait_for(lambda: rig.console.target is not None
             and abs(rig.console.target[0] * 1e3 - target_mm[0]) < 0.2
             and abs(rig.console.target[1] * 1e3 - target_mm[1]) < 0.2, what="target set")
    old = rig.state()["latest_plans"].get(ARM)
    click(page, "Plan")
    plan_id = wait_for(lambda: (p := rig.state()["latest_plans"].get(ARM)) != old and p,
                       60, f"a new plan (panel: {rig.console.plan_md.content!r})")
    expect(page.get_by_text(f"Plan {plan_id[:8]}")).to_be_visible()
    expect(page.get_by_role("button", name="Play preview")).to_be_enabled()
    assert rig.console.scene._path is not None  # the path is drawn in 3D
    return plan_id


def _plot_empty(rig: Rig) -> bool:
    return all(not np.any(np.nan_to_num(np.asarray(s))) for s in rig.console.plot.data[1:])


def test_switching_arm_drops_the_previous_arms_path_stats_and_plot(
        rig: Rig, operator: Page) -> None:
    """Defect 3: after a motion of the middle arm, switching to the left arm left the middle
    arm's executed path on the left arm's map, its plan stats and its joint plot."""
    _select(operator, "Arm", ARM)
    plan_id = _plan(operator, rig, _target_near(rig, ARM, 4.0, -4.0))
    click(operator, "Approve...")
    operator.get_by_role("dialog").get_by_role("button", name="Confirm approval").click()
    wait_for(lambda: rig.state()["approved_plan"] == plan_id, what="approval")
    expect(operator.get_by_role("button", name="Execute")).to_be_enabled()
    click(operator, "Execute")
    wait_for(lambda: rig.state()["state"] in ("DONE", "STOPPED", "FAULT", "ESTOP"), 90, "the end")
    assert rig.state()["state"] == "DONE"
    wait_for(lambda: rig.console.preview is None, 10, "the motion seen to end")
    assert rig.console.executed, "no executed path recorded"
    assert not _plot_empty(rig)
    _select(operator, "Arm", "left")
    wait_for(lambda: rig.console.arm == "left", 10, "left arm selected")
    expect(operator.get_by_text(re.compile(rf"Plan {plan_id[:8]}"))).to_have_count(0)
    assert rig.console.executed == []  # the map draws no executed path of the middle arm
    assert _plot_empty(rig), "the joint plot still shows the middle arm's motion"
    expect(operator.get_by_text("No plan for the left arm yet.")).to_be_visible()
    _select(operator, "Arm", ARM)


@pytest.mark.parametrize("button", ["STOP", "EMERGENCY STOP"])
def test_a_stop_removes_the_plan_from_the_panel_3d_view_and_map(
        rig: Rig, operator: Page, button: str) -> None:
    """Defect 4: after E-STOP or STOP the panel said "No plan" while the path stayed drawn in
    3D and on the map and Play preview stayed enabled."""
    _select(operator, "Arm", ARM)
    _plan(operator, rig, _target_near(rig, ARM, -5.0, 5.0))
    click(operator, button)
    try:
        expect(operator.get_by_role("button", name="Play preview")).to_be_disabled()
        expect(operator.get_by_role("button", name="Approve...")).to_be_disabled()
        expect(operator.get_by_role("button", name="Execute")).to_be_disabled()
        assert rig.console.scene._path is None, "the path is still drawn in 3D"
        assert rig.console.preview is None, "the map still draws the path"
        expect(operator.get_by_text(re.compile(r"pressed; plan again\.$"))).to_be_visible()
    finally:
        if button == "EMERGENCY STOP":  # the next test needs a robot that can plan
            wait_for(lambda: rig.state()["estop_latched"], 10, "e-stop latched")
            click(operator, "Reset e-stop / fault")
            wait_for(lambda: not rig.state()["estop_latched"], 10, "e-stop released")


def test_a_refused_plan_speaks_mm_and_says_each_thing_once(rig: Rig, operator: Page) -> None:
    """Defect 5: "the goal collides at clearance 0 mm: goal collides (clearance -24.34 mm)",
    and the old plan stayed drawn under "No plan"."""
    _select(operator, "Arm", ARM)
    _plan(operator, rig, _target_near(rig, ARM, -5.0, 5.0))
    # The middle arm's forearm swung into the left arm: the goal collides.
    _plan_refused = _target_near(rig, ARM, 10.0, 0.0)
    fill_number(operator, "Target x [mm]", _plan_refused[0])
    fill_number(operator, "Target y [mm]", _plan_refused[1])
    wait_for(lambda: rig.console.assessment is not None and not rig.console.assessment.ok,
             30, "a colliding target")
    click(operator, "Plan")
    expect(operator.get_by_text("Refused: goal_in_collision")).to_be_visible()
    panel = wait_for(lambda: "No plan" in (c := rig.console.plan_md.content) and c, 30,
                     "the panel's verdict")
    text = operator.get_by_text(re.compile(r"goal_in_collision: the goal")).first.inner_text()
    assert re.search(r"collides: \d+\.\d\d mm too close at clearance \d+(\.\d+)? mm", text), text
    assert text.count("collides") == 1 and text.count("clearance") == 1, text
    assert not re.search(r"\d m\b", text), text  # no metres beside the mm inputs
    assert "No plan" in panel and rig.console.scene._path is None
    expect(operator.get_by_role("button", name="Play preview")).to_be_disabled()


def _project(page: Page, rig: Rig, points: np.ndarray) -> np.ndarray:
    """(N, 2) canvas pixel coordinates of robot-frame points (N, 3) [m] in the page's view."""
    cam = next(iter(rig.console.server.get_clients().values())).camera
    box = page.locator("canvas[data-engine]").first.bounding_box()
    assert box is not None
    R = matrix_of_wxyz(np.asarray(cam.wxyz, dtype=float))
    pc = (np.asarray(points, dtype=float) - np.asarray(cam.position)) @ R  # R^T (p - c)
    f = (box["height"] / 2.0) / math.tan(cam.fov / 2.0)
    return f * pc[:, :2] / pc[:, 2:3] + np.array([box["width"] / 2.0, box["height"] / 2.0])


def _segment_gap(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance [m] of the point ``p`` from the segment ``a``-``b`` (2-D)."""
    t = float(np.clip(np.dot(p - a, b - a) / max(float(np.dot(b - a, b - a)), 1e-12), 0, 1))
    return float(np.linalg.norm(p - (a + t * (b - a))))


def _hue(rgb: tuple[int, int, int]) -> float:
    """OpenCV hue (0-180) of an RGB colour."""
    return float(cv2.cvtColor(np.uint8([[rgb[::-1]]]), cv2.COLOR_BGR2HSV)[0, 0, 0])


def _canvas_hsv(page: Page) -> np.ndarray:
    """The 3D canvas as HSV (a page screenshot clipped to it: an element screenshot waits for
    the animating canvas to be "stable", which a loaded machine may never grant in time)."""
    box = page.locator("canvas[data-engine]").first.bounding_box()
    assert box is not None
    png = page.screenshot(clip=box, animations="allow")
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV).astype(float)


def _arm_pixels(hsv: np.ndarray, arm: str) -> np.ndarray:
    """Where the view shows ``arm``'s colour (its hue, saturated; light changes brightness)."""
    h = _hue(rgb8(ARM_COLOURS[arm]))
    return (np.abs(hsv[..., 0] - h) < 10) & (hsv[..., 1] > 50) & (hsv[..., 2] > 50)


def test_each_arm_has_one_colour_everywhere_and_its_name_at_it(rig: Rig) -> None:
    """Defect 8: the map coloured the left arm blue and the right orange while the 3D view
    shows left orange, middle blue, right green; "left arm" sat over the middle arm's
    forearm."""
    page = _open(rig)
    try:
        _colours_and_labels(rig, page)
    finally:
        page.close()


def _colours_and_labels(rig: Rig, page: Page) -> None:
    wait_for(lambda: len(rig.console.server.get_clients()) == 1, what="one viser client")
    page.wait_for_timeout(2500)  # meshes arrive after the canvas
    T = forward_kinematics(PARAMS, rig.joints())
    scene = rig.console.scene
    shown = _canvas_hsv(page)
    for arm in ARM_NAMES:
        # 3D: the middle of the forearm has the arm's colour.
        mid = (T[f"{arm}_forearm"][:3, 3] + T[f"{arm}_wrist_yaw_link"][:3, 3]) / 2.0
        x, y = (round(float(v)) for v in _project(page, rig, mid[None])[0])
        assert _arm_pixels(shown[y - 2:y + 3, x - 2:x + 3], arm).mean() > 0.5, arm
        # The name (drawn in WebGL, not in the DOM): the pixels it changes, found by hiding
        # it, lie over no other arm. Only near its anchor: whatever else changed meanwhile
        # (a ghost, a marker) is not the name.
        before = _canvas_hsv(page)
        scene._labels[arm].visible = False
        page.wait_for_timeout(1000)
        hidden = _canvas_hsv(page)
        scene._labels[arm].visible = True
        page.wait_for_timeout(1000)
        u, v = (round(float(c)) for c in _project(page, rig, scene.label_position(arm)[None])[0])
        near = np.zeros(hidden.shape[:2], bool)
        near[max(0, v - 60):v + 30, max(0, u - 100):u + 100] = True
        text = (np.abs(hidden[..., 2] - before[..., 2]) > 60) & near
        assert text.sum() > 30, f"{arm}: its label changed {text.sum()} pixels"
        under = cv2.dilate(text.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        for other in ARM_NAMES:
            if other != arm:
                over = _arm_pixels(hidden, other)[under].mean()
                assert over < 0.02, f"'{arm} arm' lies over the {other} arm ({over:.0%})"
        # ... and it is its own arm's name: seen from above, its anchor lies on its arm.
        at = scene.label_position(arm)[:2]
        gap = {o: min(_segment_gap(at, T[f"{o}_{a}"][:2, 3], T[f"{o}_{b}"][:2, 3])
                      for a, b in (("upper_arm", "forearm"), ("forearm", "wrist_yaw_link")))
               for o in ARM_NAMES}
        assert gap[arm] < 0.02 and min(gap, key=gap.__getitem__) == arm, (arm, gap)
    # The map of the middle arm: the other arms' cells in their 3D colours.
    heat = page.locator("img[src^='blob:']").first
    pix = cv2.imdecode(np.frombuffer(heat.screenshot(), np.uint8),
                       cv2.IMREAD_COLOR)[..., ::-1].reshape(-1, 3).astype(float)
    for arm in ("left", "right"):
        near = np.linalg.norm(pix - rgb8(ARM_COLOURS[arm]), axis=1) < 30.0
        assert near.mean() > 0.01, (arm, near.mean())


def test_zones_have_short_names_in_the_panel_and_the_3d_view(rig: Rig, operator: Page) -> None:
    """Defect 10: zones were named only by a 32-character id."""
    operator.get_by_role("tab", name="Keep-out zones").click()
    click(operator, "Add zone")
    zones = wait_for(lambda: rig.http.get("/api/zones").json()["zones"], 30, "a zone")
    name = rig.console.zone_names.name(zones[0]["id"])
    assert re.fullmatch(r"Z\d+", name)
    expect(operator.get_by_role("combobox", name="Zone")).to_have_value(name)
    expect(operator.get_by_text(re.compile(rf"^{name} cylinder at"))).to_be_visible()
    expect(operator.get_by_text(name, exact=True).first).to_be_attached()  # its 3D label
    assert operator.get_by_text(zones[0]["id"][:8]).count() == 0
    # Moved (a new zone at the service), it keeps its name.
    click(operator, "Move / resize selected")
    moved = wait_for(lambda: (z := rig.http.get("/api/zones").json()["zones"])
                     and z[0]["id"] != zones[0]["id"] and z, 30, "the zone moved")
    assert rig.console.zone_names.name(moved[0]["id"]) == name
    expect(operator.get_by_role("combobox", name="Zone")).to_have_value(name)
    click(operator, "Delete selected")
    wait_for(lambda: rig.http.get("/api/zones").json()["zones"] == [], 30, "zone deleted")
    operator.get_by_role("tab", name="Motion").click()
