"""The console's pose target in a real browser (Playwright driving Debian's chromium) against
the real motion service: typed x, y, z and roll, pitch, yaw, the ghost of the complete IK
configuration, the elbow choice sent with the plan, an unreachable pose named in the panel,
and the ghost's colour on screen (issue 13, defect 1). Outcomes are checked through the
service's API and the page, not through the console's internals alone."""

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
from app.console.pose_target import PoseTarget
from robot_description.kinematics import forward_kinematics
from robot_description.parameters import load_parameters

TOKEN = "console-pose-token"
LOGIN = "console-pose-login-0123456789abcdef"
HOLDING = re.compile(r"^You hold control \(operator, browser")
PARAMS = load_parameters()
ARM = "middle"
LABELS = ("Target x [mm]", "Target y [mm]", "Target z [mm]", "Roll [deg]", "Pitch [deg]",
          "Yaw [deg]")


class Rig:
    """Service + console + browser for this module (as test_console_browser.py's)."""

    def __init__(self, tmp: Path) -> None:
        # One planning worker: the tests plan one at a time, and a start on a busy machine is
        # quicker with one process fewer to warm.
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
    r = Rig(tmp_path_factory.mktemp("console-pose"))
    yield r
    r.close()


def _open(rig: Rig) -> Page:
    """browser.open_console, with the software-WebGL alert closed by a dispatched click: on a
    loaded machine an ordinary click waits on the animating canvas for over 30 s."""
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


def _type_pose(page: Page, rig: Rig, values: tuple[float, ...]) -> PoseTarget:
    """Type x, y, z [mm], roll, pitch, yaw [deg] (one decimal, as typed) into the panel, one
    committed after the other; the console's target once it shows exactly those numbers."""
    typed = tuple(round(v, 1) for v in values)
    handles = rig.console._pose_inputs()
    for label, h, v in zip(LABELS, handles, typed, strict=True):
        fill_number(page, label, v)
        wait_for(lambda h=h, v=v: abs(h.value - v) < 1e-9, 30, f"{label} = {v} taken")

    def taken() -> PoseTarget | None:
        p = rig.console.target_pose
        if p is None:
            return None
        shown = (*(p.position * 1e3), *np.degrees(p.rpy))
        return p if np.allclose(shown, typed, atol=0.051) else None
    return wait_for(taken, 30, "the typed pose as the target")


def _values(pose: PoseTarget) -> tuple[float, ...]:
    return (*(pose.position * 1e3), *np.degrees(pose.rpy))


def _select(page: Page, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def _goal_state(q0: dict[str, float]) -> dict[str, float]:
    """Lift +30 mm, J2 -8.6 deg, J3 +11.5 deg, J4 +17.2 deg, J5 -11.5 deg from ``q0``: both
    elbow branches free (elbow_up 76 mm from the left arm, elbow_down 16 mm)."""
    g = dict(q0)
    g[f"{ARM}_j1_lift"] += 0.03
    g[f"{ARM}_j2_shoulder"] -= 0.15
    g[f"{ARM}_j3_elbow"] += 0.2
    g[f"{ARM}_j4_wrist_yaw"] += 0.3
    g[f"{ARM}_j5_wrist_pitch"] -= 0.2
    return g


def _new_plan(rig: Rig, page: Page) -> dict:
    old = rig.state()["latest_plans"].get(ARM)
    click(page, "Plan")
    plan_id = wait_for(lambda: (p := rig.state()["latest_plans"].get(ARM)) != old and p,
                       60, "a new plan")
    expect(page.get_by_text(f"Plan {plan_id[:8]}")).to_be_visible(timeout=TIMEOUT_MS)
    return rig.http.get(f"/api/plans/{plan_id}").json()["plan"]


def test_a_typed_pose_shows_the_whole_ghost_and_plans_the_lift_and_wrist_with_the_elbow_asked(
        rig: Rig, operator: Page) -> None:
    q0 = rig.joints()
    pose = _type_pose(operator, rig, _values(PoseTarget.of_tool(PARAMS, ARM, _goal_state(q0))))
    # The panel names the ghost's candidate and its six joints, the lift and wrist moved.
    expect(operator.get_by_text(re.compile(
        r"Target ok - ghost: elbow_up \(J2 -8\.\d deg, J3 11\.\d deg; J1 1[23]\d\.\d mm, "
        r"J4 1\d\.\d, J5 7\d\.\d"))).to_be_visible()
    expect(operator.get_by_text(re.compile(r"This goal moves J1, J4, J5"))).to_be_visible()
    assert rig.console.scene.ghost_colour() == (51, 153, 255)
    _select(operator, "Elbow", "down")
    expect(operator.get_by_text(re.compile(r"Target ok - ghost: elbow_down \("))).to_be_visible()
    plan = _new_plan(rig, operator)
    assert plan["branch"] == "elbow_down"
    assert {c["branch"] for c in plan["planner"]["candidates"]} == {"elbow_down"}
    goal = plan["goal_joints"]
    assert goal[f"{ARM}_j1_lift"] == pytest.approx(q0[f"{ARM}_j1_lift"] + 0.03, abs=2e-3)
    assert abs(goal[f"{ARM}_j5_wrist_pitch"] - q0[f"{ARM}_j5_wrist_pitch"]) > math.radians(5)
    assert abs(goal[f"{ARM}_j4_wrist_yaw"] - q0[f"{ARM}_j4_wrist_yaw"]) > math.radians(5)
    # The plan's goal is the typed pose (FK of its six joints), not only its position.
    T = forward_kinematics(PARAMS, {**q0, **goal})[f"{ARM}_tool"]
    np.testing.assert_allclose(T, pose.matrix(), atol=1e-6)
    _select(operator, "Elbow", "auto")
    plan = _new_plan(rig, operator)
    assert plan["branch"] == "elbow_up"  # auto: the service's choice, the ghost's candidate
    assert {c["branch"] for c in plan["planner"]["candidates"]} == {"elbow_up", "elbow_down"}


def test_an_unreachable_pose_names_the_joint_and_limit_and_changes_nothing(
        rig: Rig, operator: Page) -> None:
    q0 = rig.joints()
    start = PoseTarget.of_tool(PARAMS, ARM, q0)
    high = _values(start)
    high = (high[0], high[1], high[2] + 300.0, *high[3:])  # the lift would need ~400 mm
    _type_pose(operator, rig, high)
    expect(operator.get_by_text("Target not reachable collision-free")).to_be_visible()
    expect(operator.get_by_text(re.compile(
        r"middle_j1_lift needs 4\d\d\.\d mm, limit \[0\.0, 300\.0\] mm"))).to_be_visible()
    assert rig.console.scene.ghost_colour() is None  # no configuration to show
    assert tuple(rig.console.scene._marker.color) == (242, 38, 38)
    before = rig.state()
    click(operator, "Plan")
    expect(operator.get_by_text("Refused: goal_unreachable")).to_be_visible()
    expect(operator.get_by_text(re.compile(
        r"middle_j1_lift needs 4\d\d\.\d\d mm, outside its limits \[0\.00, 300\.00\] mm")
    ).first).to_be_visible()
    after = rig.state()
    for key in ("state", "latest_plans", "approved_plan", "positions"):
        assert after[key] == before[key], key


def _canvas(page: Page) -> np.ndarray:
    png = page.locator("canvas[data-engine]").first.screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(float)[..., ::-1]


def test_the_ghost_is_blue_when_free_and_red_when_it_collides_on_screen(
        rig: Rig, operator: Page) -> None:
    """Issue 13, defect 1: the ghost measured (168, 168, 168) over white whatever the target.
    Against the scene without a ghost (an unreachable target), the pixels the ghost changes
    are red for a colliding target and blue for a free one."""
    q0 = rig.joints()
    start = _values(PoseTarget.of_tool(PARAMS, ARM, q0))
    high = (start[0], start[1], start[2] + 300.0, *start[3:])
    # The gizmo (drawn over everything, 120 px on screen) moves with the target: its red,
    # green and blue handles are not the ghost's colour.
    rig.console.gizmo.visible = False
    try:
        means = _ghost_changes(rig, operator, q0, start, high)
    finally:
        rig.console.gizmo.visible = True
    dr, _, db = means["collides"]
    assert dr > db + 15.0, means
    dr, _, db = means["free"]
    assert db > dr + 15.0, means


def _ghost_changes(rig: Rig, operator: Page, q0: dict[str, float], start: tuple[float, ...],
                   high: tuple[float, ...]) -> dict[str, np.ndarray]:
    """How a colliding and a free target's ghost change the canvas's pixels (mean RGB)."""
    means = {}
    for name, (j2, j3) in (("collides", (10.0, 0.0)), ("free", (-8.0, 8.0))):
        _type_pose(operator, rig, high)  # no configuration: no ghost
        wait_for(lambda: rig.console.scene.ghost_colour() is None, 10, "no ghost")
        operator.wait_for_timeout(1500)
        ref = _canvas(operator)
        g = dict(q0)
        g[f"{ARM}_j2_shoulder"], g[f"{ARM}_j3_elbow"] = map(math.radians, (j2, j3))
        p = PoseTarget.of_tool(PARAMS, ARM, g).position * 1e3
        _type_pose(operator, rig, (p[0], p[1], *start[2:]))
        want = (51, 153, 255) if name == "free" else (242, 38, 38)
        wait_for(lambda w=want: rig.console.scene.ghost_colour() == w, 10, f"{name} ghost")
        operator.wait_for_timeout(1500)
        shot = _canvas(operator)
        changed = np.abs(shot - ref).sum(axis=2) > 60.0
        assert changed.sum() > 500, f"{name}: the ghost changed {changed.sum()} pixels"
        # How the ghost changed those pixels (not their colour): a translucent red ghost
        # keeps red and takes blue away, a blue one the other way round; a grey one (the
        # defect) changes all three alike. Relative to the scene, whatever lies behind it.
        means[name] = (shot - ref)[changed].mean(axis=0)
    return means
