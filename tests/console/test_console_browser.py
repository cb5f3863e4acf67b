"""The console in a real browser: Playwright driving Debian's chromium, against the real motion
service (uvicorn on a free port) with the simulated robot. Outcomes are checked through the
service's own API, never through the console's internals alone."""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from browser import click, fill_number, launch, open_console, wait_for
from live_server import Server
from playwright.sync_api import Browser, Page, expect, sync_playwright
from proxy import FreezableProxy

from app.console.access import AccessConfig
from app.console.console import ConsoleOptions, OperatorConsole
from app.console.launch import start_console
from robot_description.parameters import load_parameters
from robot_description.position_ik import tool_position
from robot_description.presets import PAPER_TARGET_DEG, preset_state

TOKEN = "console-browser-token"
LOGIN = "console-browser-login-0123456789"
HANDOVER_S = 5.0
HOLDING = re.compile(r"^You hold control \(operator, browser")
OBSERVING = re.compile(r"^You are observing \(operator, browser")
PARAMS = load_parameters()


class NotificationLog(logging.Handler):
    """The console's notifications to the browsers, as it logs them (for failure messages)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.messages: list[str] = []
        self._logger = logging.getLogger("app.console.console")
        self._level = self._logger.level
        self._logger.setLevel(logging.INFO)
        self._logger.addHandler(self)

    def emit(self, record: logging.LogRecord) -> None:
        if record.getMessage().startswith("console notification"):
            self.messages.append(record.getMessage())

    def close(self) -> None:
        self._logger.removeHandler(self)
        self._logger.setLevel(self._level)
        super().close()


class Rig:
    """Service + console + browser for one test module."""

    def __init__(self, tmp: Path) -> None:
        # A short lease: the console must keep renewing it, or the motion stops. Not the
        # product's 0.6 s: this rig runs the service, the console and the browser driver in
        # one Python process, which stalled for 0.5 s twice under the full suite (the service
        # heartbeat lapsed too); the product runs them in processes of their own.
        self.service = Server(tmp, TOKEN, lease_timeout_s=1.5, service_heartbeat_timeout_s=2.0)
        self.console: OperatorConsole = start_console(
            self.service.url, TOKEN,
            ConsoleOptions(port=0, display_hz=15.0, handover_after_s=HANDOVER_S),
            AccessConfig(login_token=LOGIN))
        self.pw = sync_playwright().start()
        self.browser: Browser = launch(self.pw)
        self.http = httpx.Client(base_url=self.service.url, timeout=30)
        self.notes = NotificationLog()

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def close(self) -> None:
        self.notes.close()
        self.http.close()
        self.browser.close()
        self.pw.stop()
        self.console.close()
        self.service.stop()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    r = Rig(tmp_path_factory.mktemp("console"))
    yield r
    r.close()


@pytest.fixture
def operator(rig: Rig) -> Iterator[Page]:
    """A browser page that holds control."""
    page = open_console(rig.browser, rig.console.login_url)
    wait_for(lambda: len(rig.console.server.get_clients()) >= 1, what="viser client")
    click(page, "Take control")
    expect(page.get_by_text(HOLDING)).to_be_visible()
    for offer in ("Take control", "Request control"):  # not offered to the holder
        expect(page.get_by_role("button", name=offer)).to_have_count(0)
    expect(page.get_by_role("button", name="Release control")).to_be_visible()
    yield page
    if not page.is_closed():
        page.close()
    wait_for(lambda: rig.console.control.holder is None, what="control released on close")


def _target_mm(j2_deg: float, j3_deg: float) -> tuple[float, float]:
    state = preset_state(PARAMS, "paper_v_a")
    state["middle_j2_shoulder"], state["middle_j3_elbow"] = map(math.radians, (j2_deg, j3_deg))
    p = tool_position(PARAMS, "middle", state)
    return float(p[0] * 1e3), float(p[1] * 1e3)


def _plan(page: Page, rig: Rig, slower_if_too_close: bool = True) -> str:
    """Click Plan; the new plan's id. After a stop close to an obstacle the arm can be nearer
    to it than the tracking envelope of a motion at the console's 25 % (refused as
    start_in_collision, "a slower motion has a smaller envelope"): then, as a surgeon would,
    plan once more at 5 %."""
    if slower_if_too_close:
        rig.console.speed.value = 25  # the console's default (an earlier retry left it lower)
    old = rig.state()["latest_plans"].get("middle")
    seen = len(rig.notes.messages)
    click(page, "Plan")

    def outcome() -> str | None:
        p = rig.state()["latest_plans"].get("middle")
        if p and p != old:
            return "plan:" + p
        refused = [m for m in rig.notes.messages[seen:] if "Refused" in m]
        return ("refused:" + refused[0]) if refused else None

    try:
        got = wait_for(outcome, 60, "a new plan or a refusal")
    except AssertionError as exc:  # say what the console showed: a flake must be readable
        raise AssertionError(f"{exc}; the plan panel says {rig.console.plan_md.content!r}; "
                             f"notifications since the click: {rig.notes.messages[seen:]}; "
                             f"service state {rig.state()['state']}") from None
    if got.startswith("plan:"):
        return got[len("plan:"):]
    if slower_if_too_close and "start_in_collision" in got and "slower motion" in got:
        rig.console.speed.value = 5
        return _plan(page, rig, slower_if_too_close=False)
    raise AssertionError(f"the plan was refused: {got}")


def _plan_and_approve(page: Page, rig: Rig, target_mm: tuple[float, float]) -> dict:
    fill_number(page, "Target x [mm]", target_mm[0])
    fill_number(page, "Target y [mm]", target_mm[1])
    wait_for(lambda: rig.console.target is not None
             and abs(rig.console.target[0] * 1e3 - target_mm[0]) < 0.2
             and abs(rig.console.target[1] * 1e3 - target_mm[1]) < 0.2, what="target set")
    plan_id = _plan(page, rig)
    expect(page.get_by_text(f"Plan {plan_id[:8]}")).to_be_visible()
    expect(page.get_by_role("button", name="Approve...")).to_be_enabled()
    click(page, "Approve...")
    dialog = page.get_by_role("dialog")
    expect(dialog.get_by_text("Duration")).to_be_visible()
    dialog.get_by_role("button", name="Confirm approval").click()
    try:
        wait_for(lambda: rig.state()["approved_plan"] == plan_id, what="approval")
    except AssertionError:
        page.screenshot(path="/tmp/approve_fail.png")
        raise
    return rig.http.get(f"/api/plans/{plan_id}").json()["plan"]


def _decode(png: bytes) -> np.ndarray:
    """(H, W, 3) float image of a PNG screenshot."""
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(float)


def _joints(rig: Rig) -> np.ndarray:
    pos = rig.state()["positions"]
    return np.degrees([pos["middle_j2_shoulder"], pos["middle_j3_elbow"]])


def _execute_until_moving(page: Page, rig: Rig, start: np.ndarray) -> None:
    """Press Execute and wait until the middle arm has visibly left ``start`` [deg]."""
    click(page, "Execute")
    wait_for(lambda: rig.state()["state"] == "EXECUTING", 30, "EXECUTING")
    wait_for(lambda: np.abs(_joints(rig) - start).max() > 2.0, 30, "motion")


def test_page_loads_and_the_scene_and_heatmap_render(rig: Rig) -> None:
    external: list[str] = []
    page = open_console(rig.browser, rig.console.login_url, external)
    page.wait_for_timeout(2500)  # meshes arrive after the canvas
    canvas = page.locator("canvas[data-engine]").first
    shot = _decode(canvas.screenshot())
    assert shot.std() > 10.0, "the 3D canvas is blank"
    # several distinct colours: the grey floor grid, the arms' colours, the background
    assert len(np.unique((shot // 32).reshape(-1, 3), axis=0)) >= 6
    heat = page.locator("img[src^='blob:']").first
    expect(heat).to_be_visible()
    img = _decode(heat.screenshot())
    assert img.std() > 20.0, "the C-space heatmap is blank"
    expect(page.get_by_role("button", name="EMERGENCY STOP")).to_be_enabled()
    assert external == [], f"the console tried to load from outside: {external}"
    assert page.get_by_role("button", name="Share").count() == 0
    page.close()


def test_plan_approve_execute_ends_at_the_goal(rig: Rig, operator: Page) -> None:
    assert rig.state()["state"] in ("IDLE", "DONE")
    plan = _plan_and_approve(operator, rig, _target_mm(*PAPER_TARGET_DEG))
    click(operator, "Execute")
    wait_for(lambda: rig.state()["state"] in ("DONE", "STOPPED", "FAULT", "ESTOP"), 90, "the end")
    assert rig.state()["state"] == "DONE", (rig.state()["reason"],
                                            rig.http.get("/api/log").json()["records"][:4])
    np.testing.assert_allclose(_joints(rig), plan["goal_deg"], atol=0.05)
    np.testing.assert_allclose(plan["goal_deg"], PAPER_TARGET_DEG, atol=0.1)
    expect(operator.get_by_text("Robot: DONE")).to_be_visible()


def test_stop_during_motion_stops_it(rig: Rig, operator: Page) -> None:
    start = _joints(rig)
    plan = _plan_and_approve(operator, rig, _target_mm(0.0, 0.0))
    _execute_until_moving(operator, rig, start)
    click(operator, "STOP")
    wait_for(lambda: rig.state()["state"] == "STOPPED", 10, "STOPPED")
    wait_for(lambda: not rig.state()["moving"], 10, "at rest")
    stopped = _joints(rig)
    assert np.abs(stopped - np.array(plan["goal_deg"])).max() > 1.0, "it ran to the goal"
    operator.wait_for_timeout(500)
    np.testing.assert_allclose(_joints(rig), stopped, atol=1e-6)  # and stays stopped


def test_a_second_browser_cannot_command_while_the_first_holds_control(
        rig: Rig, operator: Page) -> None:
    before = rig.state()
    observer = open_console(rig.browser, rig.console.login_url)
    expect(observer.get_by_text(OBSERVING)).to_be_visible()
    expect(observer.get_by_role("button", name="Take control")).to_have_count(0)
    click(observer, "Request control")
    expect(observer.get_by_text("Control requested").first).to_be_visible()
    expect(operator.get_by_text(re.compile(r"asks for control\.$"))).to_be_visible()
    click(operator, "Refuse")
    expect(observer.get_by_text("Control refused").first).to_be_visible()
    click(observer, "Plan")
    expect(observer.get_by_text("Not in control").first).to_be_visible()
    target = None if rig.console.target is None else rig.console.target.copy()
    fill_number(observer, "Target x [mm]", 123.0)
    observer.wait_for_timeout(1000)
    after = rig.state()
    assert after["latest_plans"] == before["latest_plans"]
    assert after["state"] == before["state"]
    assert rig.console.control.holder != max(rig.console.server.get_clients())
    assert target is not None and rig.console.target is not None
    np.testing.assert_array_equal(rig.console.target, target)  # the observer moved nothing
    expect(observer.get_by_label("Target x [mm]", exact=True)).not_to_have_value("123.0")
    observer.close()


def test_keep_out_zone_added_and_removed_through_the_panel(rig: Rig, operator: Page) -> None:
    operator.get_by_role("tab", name="Keep-out zones").click()
    click(operator, "Add zone")
    zones = wait_for(lambda: rig.http.get("/api/zones").json()["zones"], 30, "a zone")
    assert len(zones) == 1 and zones[0]["zone"]["shape"] == "cylinder"
    assert zones[0]["zone"]["radius_m"] == pytest.approx(0.06)
    wait_for(lambda: rig.console.scene.zone_ids() == {zones[0]["id"]}, 10, "zone drawn")
    click(operator, "Delete selected")
    wait_for(lambda: rig.http.get("/api/zones").json()["zones"] == [], 30, "zone deleted")
    wait_for(lambda: rig.console.scene.zone_ids() == set(), 10, "zone removed from the scene")
    audit = rig.http.get("/api/log", params={"limit": 10}).json()["records"]
    assert [r["kind"] for r in audit[:2]] == ["zone", "zone"]
    operator.get_by_role("tab", name="Motion").click()


def test_a_stale_plan_is_refused_and_the_operator_is_told(rig: Rig, operator: Page) -> None:
    fill_number(operator, "Target x [mm]", 560.0)
    old = rig.state()["latest_plans"].get("middle")
    click(operator, "Plan")
    plan = wait_for(lambda: (p := rig.state()["latest_plans"].get("middle")) != old and p,
                    60, "a new plan")
    expect(operator.get_by_text(f"Plan {plan[:8]}")).to_be_visible()
    # Someone moves the right arm's wrist roll after the preview (by hand, another controller).
    bridge = rig.service.app.state.bridge
    q0 = bridge.read_state().positions["right_j6_wrist_roll"]
    bridge.execute(np.array([0.0, 0.3]), np.array([[q0], [q0 + 0.05]]), ["right_j6_wrist_roll"])
    assert bridge.wait(5.0) is not None
    click(operator, "Approve...")
    operator.get_by_role("dialog").get_by_role("button", name="Confirm approval").click()
    expect(operator.get_by_text("Refused: stale_plan")).to_be_visible()
    assert rig.state()["approved_plan"] is None


def test_estop_latches_until_reset_from_the_console(rig: Rig, operator: Page) -> None:
    click(operator, "EMERGENCY STOP")
    wait_for(lambda: rig.state()["estop_latched"], 10, "e-stop latched")
    expect(operator.get_by_text("E-STOP latched")).to_be_visible()
    click(operator, "Plan")
    expect(operator.get_by_text("Refused:").first).to_be_visible()
    assert rig.state()["state"] == "ESTOP"
    click(operator, "Reset e-stop / fault")
    wait_for(lambda: not rig.state()["estop_latched"], 10, "e-stop released")
    assert rig.state()["state"] == "IDLE"


def test_closing_the_controlling_tab_stops_the_motion(rig: Rig, operator: Page) -> None:
    start = _joints(rig)
    _plan_and_approve(operator, rig, _target_mm(*PAPER_TARGET_DEG))
    _execute_until_moving(operator, rig, start)
    operator.close()
    st = wait_for(lambda: (s := rig.state())["state"] == "STOPPED" and s, 10, "STOPPED")
    assert st["state"] == "STOPPED"
    log = rig.http.get("/api/log", params={"limit": 20}).json()
    stops = [e for e in log["records"] if e["kind"] == "stop"]
    assert stops, "no stop in the audit log"


def test_a_silent_network_drop_of_the_controlling_browser_stops_the_motion(rig: Rig) -> None:
    """The browser's connection goes silent (no close, no reset): the console's pings notice,
    it stops renewing the lease and commands a stop."""
    proxy = FreezableProxy(rig.console.port)
    via = f"127.0.0.1:{proxy.port}"
    rig.console.access.allow(hosts=[via], origins=[f"http://{via}"])
    try:
        page = open_console(rig.browser, f"http://{via}/?token={LOGIN}")
        click(page, "Take control")
        expect(page.get_by_text(HOLDING)).to_be_visible()
        start = _joints(rig)
        target = (0.0, 0.0) if np.abs(start).max() > 20 else PAPER_TARGET_DEG
        _plan_and_approve(page, rig, _target_mm(*target))
        _execute_until_moving(page, rig, start)
        proxy.freeze()
        st = wait_for(lambda: (s := rig.state())["state"] == "STOPPED" and s, 10, "STOPPED")
        assert st["state"] == "STOPPED"
        records = rig.http.get("/api/log", params={"limit": 20}).json()["records"]
        assert any(r["kind"] == "stop" for r in records)
        # The silent browser still holds control; a request passes once it has been gone
        # for the hand-over time (it never answered again).
        other = open_console(rig.browser, rig.console.login_url)
        click(other, "Request control")
        expect(other.get_by_text(HOLDING)).to_be_visible(timeout=(HANDOVER_S + 30) * 1000)
        other.close()
        page.close()
    finally:
        proxy.close()
