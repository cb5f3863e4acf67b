"""Issue 13 (defects 6, 7, 10) and issue 17 (proposed targets) in a real browser: Playwright
driving Debian's chromium at 1366x768 against the real motion service with the simulated
robot.

- The safety bar (STOP, E-STOP, the robot's state, who holds control) is on screen after
  Plan and after the main panel is scrolled; the stepper card (Plan, Play preview, Approve,
  Execute, the progress) is on screen after Plan without scrolling.
- The joint plot's legend shows numbers, and its top tick label has room.
- The map's goal labels and the current-position dot do not cover one another at start.
- A collision reason names a zone by its short name.
- Top, Side, Perspective; the camera survives a reload; a 50 px gizmo drag at the default
  camera moves the target tens of mm.
- A target proposed to the service is shown, moves nothing by itself, and can be adopted.
"""

from __future__ import annotations

import base64
import math
import re
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from browser import TIMEOUT_MS, click, fill_number, launch, wait_for
from live_server import Server
from playwright.sync_api import Browser, BrowserContext, Page, expect, sync_playwright

from app.console.access import AccessConfig
from app.console.console import ConsoleOptions, OperatorConsole
from app.console.launch import start_console
from app.console.pose_target import PoseTarget, matrix_of_wxyz
from robot_description.kinematics import forward_kinematics
from robot_description.parameters import load_parameters

TOKEN = "console-surgeon-token"
LOGIN = "console-surgeon-login-0123456789abc"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest-navigation"}
HOLDING = re.compile(r"^You hold control \(operator, browser")
PARAMS = load_parameters()
ARM = "middle"
SMALL = {"width": 1366, "height": 768}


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
    r = Rig(tmp_path_factory.mktemp("console-surgeon"))
    yield r
    r.close()


def _open(rig: Rig, context: BrowserContext | None = None, url: str | None = None) -> Page:
    """A console page at 1366x768, the software-WebGL alert closed by a dispatched click."""
    page = context.new_page() if context is not None else rig.browser.new_page(viewport=SMALL)
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(url or rig.console.login_url)
    page.get_by_role("button", name="EMERGENCY STOP").wait_for()
    page.locator("canvas[data-engine]").wait_for()
    alert = page.locator("#webgl-software-rendering button")
    if alert.count():
        alert.first.dispatch_event("click")
    return page


def _client_of(rig: Rig, before: set[int]) -> int:
    """The id of the viser client that connected since ``before`` was taken."""
    new = wait_for(lambda: sorted(set(rig.console.server.get_clients()) - before), 30,
                   "the page's viser client")  # a list: client 0 is falsy
    return new[0]


@pytest.fixture
def operator(rig: Rig) -> Iterator[Page]:
    before = set(rig.console.server.get_clients())
    page = _open(rig)
    _client_of(rig, before)
    click(page, "Take control")
    expect(page.get_by_text(HOLDING)).to_be_visible()
    yield page
    if not page.is_closed():
        page.close()
    wait_for(lambda: rig.console.control.holder is None, what="control released on close")


def _target_near(rig: Rig, dj2_deg: float, dj3_deg: float) -> tuple[float, float]:
    """x, y [mm] of the middle tool with J2, J3 turned by the given angles from where they
    are."""
    g = rig.joints()
    g[f"{ARM}_j2_shoulder"] += math.radians(dj2_deg)
    g[f"{ARM}_j3_elbow"] += math.radians(dj3_deg)
    p = PoseTarget.of_tool(PARAMS, ARM, g).position * 1e3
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
    expect(page.get_by_text(f"Plan {plan_id[:8]}")).to_be_attached()
    expect(page.get_by_role("button", name="Play preview")).to_be_enabled()
    return plan_id


def _inside(page: Page, what: str, box: dict | None) -> None:
    """``box`` (a bounding box [CSS px]) lies wholly inside the viewport."""
    assert box is not None, f"{what} is not rendered"
    vp = page.viewport_size
    assert vp is not None
    assert (box["x"] >= 0 and box["y"] >= 0 and box["x"] + box["width"] <= vp["width"] + 0.5
            and box["y"] + box["height"] <= vp["height"] + 0.5), f"{what} off screen: {box}"


def _button_box(page: Page, name: str) -> dict | None:
    return page.get_by_role("button", name=name, exact=True).bounding_box()


def _safety_boxes(page: Page) -> dict[str, dict | None]:
    return {"STOP": _button_box(page, "STOP"),
            "EMERGENCY STOP": _button_box(page, "EMERGENCY STOP"),
            "robot state": page.get_by_text(re.compile(r"^Robot: ")).first.bounding_box(),
            "who holds control": page.get_by_text(
                re.compile(r"^Control: ")).first.bounding_box()}


# -- defect 6: the safety bar and the stepper card ---------------------------------------------
def test_safety_bar_and_stepper_stay_on_screen_at_1366x768(rig: Rig, operator: Page) -> None:
    """Defect 6: after Plan, Play preview, Approve, Execute and the progress were below the
    fold, and scrolling down hid the robot's state."""
    plan_id = _plan(operator, rig, _target_near(rig, 4.0, -4.0))
    expect(operator.get_by_text(re.compile(r"^Control: operator \(browser"))).to_be_visible()
    # Defect 2 (fixed in cb5bea0) stays fixed in the shorter summary: the clearance shown is
    # the cross-arm one, with its own pair of links.
    pv = rig.console.preview
    assert pv is not None and pv.plan["id"] == plan_id
    v = pv.plan["verification"]  # the service's answer to the plan request
    pair = " / ".join(v["cross_arm_pair"])
    expect(operator.get_by_text(re.compile(
        rf"min clearance to the other arms {v['min_cross_arm_clearance_mm']:.1f} mm "
        rf"\({re.escape(pair)}\)"))).to_be_visible()
    for what, box in _safety_boxes(operator).items():
        _inside(operator, what, box)
    for name in ("Plan", "Play preview", "Approve...", "Execute"):
        _inside(operator, name, _button_box(operator, name))
    _inside(operator, "the plan's summary",
            operator.get_by_text(re.compile(r"^Plan [0-9a-f]{8}: ")).bounding_box())
    bar = operator.get_by_role("progressbar").first
    _inside(operator, "the progress bar", bar.bounding_box())
    # Scroll the main panel to its end (its last input into view): the safety bar stays.
    plan_y = _button_box(operator, "Plan")["y"]  # type: ignore[index]
    operator.get_by_label("Plan on release").scroll_into_view_if_needed()
    last = operator.get_by_role("button", name="Plan", exact=True)
    moved = wait_for(lambda: (b := last.bounding_box()) is None or b["y"] < plan_y - 100, 10,
                     "the main panel scrolled")
    assert moved, "the main panel did not scroll: the test would prove nothing"
    for what, box in _safety_boxes(operator).items():
        _inside(operator, f"{what} after scrolling", box)


# -- defect 10: the joint plot, the map labels, the zones' names --------------------------------
def _uplot(page: Page, rig: Rig) -> dict:
    """The joint plot's uPlot instance as the page drew it: its plot area's top [CSS px] and
    the legend's texts (viser's test hook ``window.__viserTestpoints``)."""
    uuid = rig.console.plot._impl.uuid
    return page.evaluate("""(uuid) => {
        const tp = window.__viserTestpoints && window.__viserTestpoints.uplots;
        const c = tp && tp[uuid] && tp[uuid].chart;
        if (!c) return null;
        const legend = Array.from(c.root.querySelectorAll('.u-legend .u-series'))
            .map(e => e.textContent.trim());
        const font = parseFloat(getComputedStyle(c.root).fontSize) || 12;
        return {top: c.bbox.top / devicePixelRatio, legend, font};
    }""", uuid)


def test_joint_plot_legend_shows_numbers_and_its_top_tick_has_room(
        rig: Rig, operator: Page) -> None:
    """Defect 10: the joint plot's top tick was clipped and its legend values read "--"."""
    _plan(operator, rig, _target_near(rig, -4.0, 4.0))
    chart = wait_for(lambda: (c := _uplot(operator, rig)) and any(
        "planned" in s and re.search(r"\d", s) for s in c["legend"]) and c, 30,
        "the plot with the plan")
    planned = [s for s in chart["legend"] if "planned" in s]
    assert len(planned) == 2 and all(re.search(r"-?\d+\.\d -> -?\d+\.\d deg", s)
                                     for s in planned), chart["legend"]
    assert not any("--" in s for s in chart["legend"]), chart["legend"]
    # A tick label is centred on its tick: the plot area must start at least half a label
    # below the canvas top, or a tick at the top is cut.
    assert chart["top"] >= chart["font"] / 2, chart


def test_map_goal_labels_and_current_dot_do_not_overlap_at_start(rig: Rig) -> None:
    """Defect 10: at start the "up ok" and "down ok" labels overlapped each other and the
    current-position dot. The target a few degrees from the start (both branches' goals
    beside the dot, as at start); the boxes are the ones the map's renderer draws into the
    image the page shows."""
    from app.console.heatmap import goal_label_boxes

    page = _open(rig)
    try:
        con = rig.console
        x_mm, y_mm = _target_near(rig, 4.0, -4.0)
        con._set_target(np.array([x_mm, y_mm, 0.0]) / 1e3)
        a = wait_for(lambda: (x := con.assessment) is not None and x.arm == con.arm
                     and np.allclose(x.target.position, con.target) and x, 30, "assessment")
        state = con.joint_state()
        layers = con.heatmap.get(con.params, state, con.arm, con._zone_models(),
                                 con._resolution())
        current = np.array([state[f"{con.arm}_j2_shoulder"], state[f"{con.arm}_j3_elbow"]])
        goals = a.goals()
        assert len(goals) == 2, goals  # both branches labelled, as at start
        labels, dot = goal_label_boxes(layers, current, goals, a.goal_valid(),
                                       con.options.heatmap_px)
        assert dot is not None
        boxes = list(labels.items())
        for i, (n1, b1) in enumerate(boxes):
            assert _area(b1, dot) == 0, f"the {n1} label covers the current dot: {b1} {dot}"
            for n2, b2 in boxes[i + 1:]:
                assert _area(b1, b2) == 0, f"labels {n1} and {n2} overlap: {b1} {b2}"
        expect(page.locator("img[src^='blob:']").first).to_be_visible()
    finally:
        page.close()
        rig.console._reset_target()


def _area(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> int:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(0, w) * max(0, h)


def test_a_collision_reason_names_the_zone_by_its_short_name(rig: Rig, operator: Page) -> None:
    """Defect 10: the reasons named a zone by its id ("collides with zone 3f2a9c1e
    cylinder"), while the panel calls it Z1."""
    con = rig.console
    T = forward_kinematics(PARAMS, rig.joints())
    mid = (T[f"{ARM}_forearm"][:3, 3] + T[f"{ARM}_wrist_yaw_link"][:3, 3]) / 2.0 * 1e3
    operator.get_by_role("tab", name="Keep-out zones").click()
    con.zone_center.value = tuple(round(float(v), 1) for v in mid)  # on the forearm
    con.zone_size.value = (40.0, 40.0, 300.0)
    click(operator, "Add zone")
    try:
        zones = wait_for(lambda: rig.http.get("/api/zones").json()["zones"], 30, "a zone")
        name = con.zone_names.name(zones[0]["id"])
        operator.get_by_role("tab", name="Motion").click()
        con._reset_target()  # the goal where the forearm is: inside the zone
        text = wait_for(lambda: "collides with zone" in (c := con.target_md.content) and c, 30,
                        "the zone collision named")
        assert f"zone {name}" in text, text
        assert zones[0]["id"][:8] not in text, text
        expect(operator.get_by_text(re.compile(rf"collides with zone {name}\b")).first
               ).to_be_visible()
    finally:
        operator.get_by_role("tab", name="Keep-out zones").click()
        click(operator, "Delete selected")
        wait_for(lambda: rig.http.get("/api/zones").json()["zones"] == [], 30, "zone deleted")
        operator.get_by_role("tab", name="Motion").click()


# -- defect 7: views, a camera that survives a reload, the gizmo's sensitivity -------------------
def _camera_at(rig: Rig, cid: int, position: tuple[float, float, float]) -> bool:
    client = rig.console.server.get_clients().get(cid)
    if client is None:
        return False
    try:
        return bool(np.allclose(client.camera.position, position, atol=0.02))
    except AssertionError:  # no camera message yet
        return False


def test_view_buttons_and_the_camera_survive_a_reload(rig: Rig) -> None:
    """Defect 7: there was no top view, and the camera was lost on reload."""
    from app.console.camera_views import VIEWS

    context = rig.browser.new_context(viewport=SMALL)
    try:
        before = set(rig.console.server.get_clients())
        page = _open(rig, context)
        cid = _client_of(rig, before)
        for view in ("Side", "Top"):
            page.get_by_role("button", name=view, exact=True).click()
            wait_for(lambda v=view: _camera_at(rig, cid, VIEWS[v].position), 30,
                     f"the {view} view")
        page.wait_for_timeout(1500)  # the camera is stored once it has settled
        before = set(rig.console.server.get_clients())
        page.reload()
        page.get_by_role("button", name="EMERGENCY STOP").wait_for()
        again = _client_of(rig, before)
        wait_for(lambda: _camera_at(rig, again, VIEWS["Top"].position), 30,
                 "the top view back after the reload")
        page.get_by_role("button", name="Perspective", exact=True).click()
        wait_for(lambda: _camera_at(rig, again, VIEWS["Perspective"].position), 30,
                 "the perspective view")
    finally:
        context.close()


def _project(page: Page, camera: object, points: np.ndarray) -> np.ndarray:
    """(N, 2) page pixel coordinates of robot-frame points (N, 3) [m] in the page's view."""
    box = page.locator("canvas[data-engine]").first.bounding_box()
    assert box is not None
    R = matrix_of_wxyz(np.asarray(camera.wxyz, dtype=float))  # type: ignore[attr-defined]
    pc = (np.asarray(points, dtype=float) - np.asarray(camera.position)) @ R  # type: ignore
    f = (box["height"] / 2.0) / math.tan(camera.fov / 2.0)  # type: ignore[attr-defined]
    return (f * pc[:, :2] / pc[:, 2:3] + np.array([box["width"] / 2.0, box["height"] / 2.0])
            + np.array([box["x"], box["y"]]))


def test_a_50_px_gizmo_drag_at_the_default_camera_moves_the_target_tens_of_mm(
        rig: Rig, operator: Page) -> None:
    """Defect 7: the gizmo was small and over-sensitive: a 50 px drag at the default camera
    moved the target about 350 mm. Dragged along the arrow that shows longest on screen (the
    least foreshortened: the best case for sensitivity), 50 px moves the target 10-100 mm."""
    con = rig.console
    cid = con.control.holder
    assert cid is not None
    client = con.server.get_clients()[cid]
    page = operator
    con._reset_target()
    wait_for(lambda: con.target is not None, 10, "a target")
    page.wait_for_timeout(2500)  # the stored or default camera is applied after connect
    cam = client.camera
    start = np.array(con.gizmo.position, dtype=float)
    R = matrix_of_wxyz(np.asarray(con.gizmo.wxyz, dtype=float))
    # The gizmo keeps its size on screen (fixed: scale in px): its arrows' length [m] there.
    box = page.locator("canvas[data-engine]").first.bounding_box()
    assert box is not None
    depth = float((start - np.asarray(cam.position)) @ matrix_of_wxyz(
        np.asarray(cam.wxyz, dtype=float))[:, 2])
    scale = (float(con.gizmo.scale) * depth * 2.0 * math.tan(cam.fov / 2.0) / box["height"]
             if con.gizmo.fixed else float(con.gizmo.scale))
    best = None
    for k in range(3):
        a, b = _project(page, cam, np.array([start + 0.55 * scale * R[:, k],
                                             start + 0.85 * scale * R[:, k]]))
        d = b - a
        if best is None or np.linalg.norm(d) > np.linalg.norm(best[1]):
            best = (a, d, k)
    assert best is not None
    grab, d, k = best
    step = 50.0 * d / np.linalg.norm(d)
    page.mouse.move(*grab)
    page.mouse.down()
    for i in range(1, 11):
        page.mouse.move(*(grab + step * i / 10.0))
        page.wait_for_timeout(50)
    page.mouse.up()
    moved = wait_for(lambda: (m := float(np.linalg.norm(con.target - start))) > 1e-4 and m,
                     15, f"the target dragged along axis {k}")
    # The drag has ended: the gizmo is back on the target.
    wait_for(lambda: np.allclose(con.gizmo.position, con.target, atol=1e-9), 15,
             "the gizmo on the target")
    assert 0.010 <= moved <= 0.100, f"a 50 px drag moved the target {moved * 1e3:.0f} mm"
    con._reset_target()


# -- issue 17: a proposed target ---------------------------------------------------------------
def test_a_proposed_target_is_shown_moves_nothing_and_can_be_adopted(
        rig: Rig, operator: Page) -> None:
    """Issue 17: a target proposed over OpenIGTLink (the service's POST /api/targets, as the
    IGTL bridge proposes it) becomes a proposed target in the console; it never moves the
    robot or the target by itself; the surgeon adopts it, then plans as for any other."""
    con = rig.console
    con._reset_target()
    wait_for(lambda: con.target is not None, 10, "a target")
    target_before = np.array(con.target)
    joints_before = rig.joints()
    service_before = {k: rig.state()[k] for k in ("state", "latest_plans", "approved_plan")}
    g = dict(joints_before)
    g[f"{ARM}_j2_shoulder"] += math.radians(-6.0)
    g[f"{ARM}_j3_elbow"] += math.radians(8.0)
    pose = PoseTarget.of_tool(PARAMS, ARM, g)
    r = rig.http.post("/api/targets", headers=AUTH, json={
        "arm": ARM, "step": "3", "position_m": [float(v) for v in pose.position],
        "rpy_deg": [math.degrees(float(v)) for v in pose.rpy], "source": "igtl:Target_Middle_3"})
    assert r.status_code == 201, r.text
    expect(operator.get_by_text(re.compile(r"middle arm step 3 \(igtl:Target_Middle_3\) at"))
           ).to_be_visible()
    # Shown, not adopted: the target, the robot and the plans are as they were.
    operator.wait_for_timeout(1500)
    assert np.allclose(con.target, target_before)
    assert {k: rig.state()[k] for k in service_before} == service_before
    assert con.preview is None
    assert all(abs(rig.joints()[n] - v) < 1e-6 for n, v in joints_before.items())
    click(operator, "Adopt proposed target")
    wait_for(lambda: np.allclose(con.target, pose.position, atol=1e-6), 30, "adopted")
    x_in = operator.get_by_label("Target x [mm]", exact=True)
    wait_for(lambda: abs(float(x_in.input_value()) - pose.position[0] * 1e3) < 0.11, 30,
             "the page's target x at the proposal")
    assert con.arm == ARM and con.preview is None
    assert {k: rig.state()[k] for k in service_before} == service_before
    assert all(abs(rig.joints()[n] - v) < 1e-6 for n, v in joints_before.items())
    con._reset_target()


# -- issue 13: the search's footprint on the map ------------------------------------------------
def _map_pixels(page: Page) -> np.ndarray:
    """The map image as the page shows it (a screenshot of its <img>), RGB uint8."""
    import cv2

    png = page.locator("img[src^='blob:']").first.screenshot()
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return bgr[:, :, ::-1].astype(int)


def _footprint_pixels(img: np.ndarray) -> tuple[int, int]:
    """(light cyan, dark teal) pixel counts: the expanded cells' fill (EXPANDED_COLOUR
    (110, 215, 235)) and the corridor's line (CORRIDOR_COLOUR (0, 90, 110)), with room for
    the JPEG; no other colour of the map, nor a blend of two at an edge, falls in either."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    tint = (abs(r - 110) <= 30) & (g >= 190) & (b >= 205)
    teal = (r <= 50) & (g >= 60) & (g <= 125) & (b >= 75) & (b <= 145)
    return int(tint.sum()), int(teal.sum())


def test_the_search_footprint_is_drawn_on_the_map_and_goes_with_the_plan(
        rig: Rig, operator: Page) -> None:
    """Issue 13: "the search's footprint on the map, on request: the cells the search
    expanded and the corridor it used". A target that needs a search that spreads (the
    middle arm's tool where J2, J3 = -70, -100 deg put it: ~800 cells expanded for a
    ~150-cell path), then the box: the map shows the expanded cells and the corridor in
    their colours, its caption the service's counts; a changed target takes it off again."""
    q = rig.joints()
    dj2 = -70.0 - math.degrees(q[f"{ARM}_j2_shoulder"])
    dj3 = -100.0 - math.degrees(q[f"{ARM}_j3_elbow"])
    box = operator.get_by_label("Show search footprint")
    before = _footprint_pixels(_map_pixels(operator))
    plan_id = _plan(operator, rig, _target_near(rig, dj2, dj3))
    r = rig.http.get(f"/api/plans/{plan_id}/search")
    assert r.status_code == 200, r.text
    api = r.json()
    spread = api["expanded_count"] - api["path_count"]
    assert spread > 150, f"the search hardly spread: {api['expanded_count']} expanded"
    operator.mouse.move(1, 1)
    operator.wait_for_timeout(1000)  # the map with the plan's path
    plain = _footprint_pixels(_map_pixels(operator))
    box.check()
    operator.mouse.move(1, 1)  # the box's hint off the map
    caption = (f"Search footprint: {api['expanded_count']} cells expanded (cyan), corridor "
               f"{api['path_count']} cells (dark teal), polyline {api['polyline_count']} "
               "cells")
    expect(operator.get_by_text(caption, exact=True)).to_be_visible()
    # The image the console sent: every pixel in the expanded cells' fill lies in a cell the
    # service lists as expanded (pixel -> configuration by the map's own layout, -> cell by
    # the API's grid); the fill and the corridor's line are there in numbers.
    from app.console.heatmap import from_pixel
    from app.console.search_footprint import CORRIDOR_COLOUR, EXPANDED_COLOUR

    con = rig.console
    def filled() -> list[np.ndarray]:
        im = np.asarray(con.heat_img.image)
        return [im] if np.all(im == EXPANDED_COLOUR, axis=-1).sum() > 30 else []

    sent = wait_for(filled, 30, "the expanded cells in the image the console sent")[0]
    layers = con.heatmap.last
    assert layers is not None
    ys, xs = np.nonzero(np.all(sent == EXPANDED_COLOUR, axis=-1))
    q = np.degrees(from_pixel(layers[0], np.stack([xs, ys], axis=-1), sent.shape[0]))
    i = np.floor((q[:, 0] - api["theta1_range_deg"][0]) / api["resolution_deg"]).astype(int)
    j = np.floor((q[:, 1] - api["theta2_range_deg"][0]) / api["resolution_deg"]).astype(int)
    n1, n2 = api["shape"]
    bits = np.unpackbits(np.frombuffer(base64.b64decode(api["expanded"]), np.uint8),
                         count=n1 * n2).reshape(n1, n2).astype(bool)
    assert bits[i, j].all(), f"{int((~bits[i, j]).sum())} of {len(i)} pixels off the cells"
    sent_teal = int(np.all(sent == CORRIDOR_COLOUR, axis=-1).sum())
    assert sent_teal > 30, sent_teal
    # What the page shows: the same colours, in about the same numbers (the JPEG blurs the
    # edges); none of either without the box.
    fill = len(xs)
    shown = wait_for(lambda: (p := _footprint_pixels(_map_pixels(operator)))[0] > fill // 2
                     and p[1] > sent_teal // 2 and p, 30,
                     f"the footprint's colours on the page (sent {fill}, {sent_teal})")
    assert shown[0] < 2 * fill + 20 and shown[1] < 3 * sent_teal, (shown, fill, sent_teal)
    assert max(before + plain) < 10, (before, plain)
    # The plan goes stale (a new target): the footprint and its caption leave the map.
    fill_number(operator, "Target x [mm]", rig.console.target[0] * 1e3 + 5.0)
    expect(operator.get_by_text(caption, exact=True)).to_have_count(0)
    wait_for(lambda: (p := _footprint_pixels(_map_pixels(operator)))[1] < 10
             and p[0] < plain[0] + 20, 30, "the footprint gone from the map")
    box.uncheck()
    rig.console._reset_target()
