"""The Procedure tab in a real browser (Playwright, Debian's chromium) against the real motion
service with the simulated robot: the example plan is loaded and its FRE shown, a plan with a
bad fiducial is refused and changes nothing, and the first motion goes through plan, preview,
approve and execute without leaving the tab, then gets its done mark. Outcomes are checked
through the service's API."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from browser import click, launch, open_console, wait_for
from live_server import Server
from playwright.sync_api import Browser, Page, expect, sync_playwright

from app.console.access import AccessConfig
from app.console.console import ConsoleOptions, OperatorConsole
from app.console.launch import start_console
from app.console.procedure_panel import DEFAULT_PLAN
from app.console.surgical_procedure import CLEAR_DEG, LEFT_FIXED, Confirmation

TOKEN = "procedure-browser-token"
LOGIN = "procedure-browser-login-0123456789"
HOLDING = re.compile(r"^You hold control \(operator, browser")


class Rig:
    """Service + console (with a plans directory holding a bad plan) + browser."""

    def __init__(self, tmp: Path) -> None:
        plans = tmp / "procedure_plans"
        plans.mkdir()
        bad = json.loads(DEFAULT_PLAN.read_text())
        bad["name"] = "bad fiducial"
        bad["fiducials"][3]["robot_mm"][2] += 6.0  # angle_R measured 6 mm off
        (plans / "bad_fiducials.json").write_text(json.dumps(bad))
        # The same short lease as test_console_browser.py's rig (one process runs it all).
        self.service = Server(tmp, TOKEN, lease_timeout_s=1.5, service_heartbeat_timeout_s=2.0)
        self.console: OperatorConsole = start_console(
            self.service.url, TOKEN, ConsoleOptions(port=0, display_hz=15.0, plans_dir=plans),
            AccessConfig(login_token=LOGIN))
        self.pw = sync_playwright().start()
        self.browser: Browser = launch(self.pw)
        self.http = httpx.Client(base_url=self.service.url, timeout=30)

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def close(self) -> None:
        self.http.close()
        self.browser.close()
        self.pw.stop()
        self.console.close()
        self.service.stop()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    r = Rig(tmp_path_factory.mktemp("procedure"))
    yield r
    r.close()


@pytest.fixture
def operator(rig: Rig) -> Iterator[Page]:
    page = open_console(rig.browser, rig.console.login_url)
    wait_for(lambda: len(rig.console.server.get_clients()) >= 1, what="viser client")
    click(page, "Take control")
    expect(page.get_by_text(HOLDING)).to_be_visible()
    page.get_by_role("tab", name="Procedure").click()
    yield page
    if not page.is_closed():
        page.close()
    wait_for(lambda: rig.console.control.holder is None, what="control released on close")


def test_plan_loaded_fre_shown_bad_plan_refused_and_a_motion_done_from_the_tab(
        rig: Rig, operator: Page) -> None:
    page = operator
    # The example plan is in use, registered, with its FRE against the limits.
    expect(page.get_by_text("Example: segmental mandible reconstruction")).to_be_visible()
    expect(page.get_by_text(re.compile(r"FRE 0\.21 mm RMS"))).to_be_visible()
    expect(page.get_by_text(re.compile(r"limits 2 mm RMS, 3 mm per fiducial"))).to_be_visible()
    expect(page.get_by_text(re.compile(r"Middle arm to its non-interference position")).first
           ).to_be_visible()

    # A plan with a bad fiducial is refused with the reason; nothing changes.
    before = rig.state()
    page.get_by_role("combobox", name="Plan file").click()
    page.get_by_role("option", name="procedure_plans/bad_fiducials.json").click()
    click(page, "Load plan")
    expect(page.get_by_text(re.compile(r"Plan refused.*registration refused.*check fiducial "
                                       r"angle_R"))).to_be_visible()
    expect(page.get_by_text(re.compile(r"The procedure in use is still Example: segmental"))
           ).to_be_visible()
    run = rig.console.procedure.run
    assert run is not None and run.procedure.plan_name.startswith("Example")
    assert run.position == 0
    after = rig.state()
    assert after["latest_plans"] == before["latest_plans"] and after["state"] == before["state"]

    # The first motion, all from this tab: plan, preview, approve, execute.
    slider = page.get_by_role("slider")
    slider.focus()
    slider.press("End")
    wait_for(lambda: rig.console.procedure.speed.value == 100, 10, "speed 100 %")
    old = rig.state()["latest_plans"].get("middle")
    click(page, "Plan motion")
    plan_id = wait_for(lambda: (p := rig.state()["latest_plans"].get("middle")) != old and p,
                       60, "a new plan")
    expect(page.get_by_text(re.compile(f"Plan {plan_id[:8]}"))).to_be_visible()
    plan = rig.http.get(f"/api/plans/{plan_id}").json()["plan"]
    assert plan["goal_deg"] == pytest.approx(CLEAR_DEG["middle"], abs=1e-6)
    assert rig.console.scene._path is not None  # the path is drawn in 3D
    expect(page.get_by_role("button", name="Execute motion")).to_be_disabled()
    click(page, "Play motion preview")
    click(page, "Approve motion...")
    dialog = page.get_by_role("dialog")
    expect(dialog.get_by_text("Middle arm to its non-interference position")).to_be_visible()
    expect(dialog.get_by_text(re.compile(plan["hash"][:16]))).to_be_visible()
    dialog.get_by_role("button", name="Confirm approval").click()
    wait_for(lambda: rig.state()["approved_plan"] == plan_id, 30, "approval")
    expect(page.get_by_role("button", name="Execute motion")).to_be_enabled()
    click(page, "Execute motion")
    wait_for(lambda: rig.state()["state"] in ("DONE", "STOPPED", "FAULT", "ESTOP"), 90, "end")
    st = rig.state()
    assert st["state"] == "DONE", st["reason"]
    np.testing.assert_allclose(
        np.degrees([st["positions"]["middle_j2_shoulder"], st["positions"]["middle_j3_elbow"]]),
        CLEAR_DEG["middle"], atol=0.05)
    # Done mark, and the next action is offered.
    wait_for(lambda: rig.console.procedure.run.position == 1, 15, "the motion marked done")
    expect(page.get_by_text(re.compile("\u2714 Middle arm to its non-interference position"))
           ).to_be_visible()
    expect(page.get_by_text(re.compile(r"Action 2 of 20, a motion: Left arm to its non-"))
           ).to_be_visible()
    assert page.get_by_role("tab", name="Procedure").get_attribute("aria-selected") == "true"


def test_confirmations_name_what_is_confirmed_and_the_procedure_says_when_it_is_complete(
        rig: Rig, operator: Page) -> None:
    """The motions before the first confirmation are marked done here without moving the
    robot (the motion flow is the test above); the confirmation and the end are the UI's."""
    panel = rig.console.procedure
    run = panel.run
    assert run is not None
    while not isinstance((cur := run.current()) and cur[2], Confirmation):
        run.done(run.position, "marked by the test")
    panel._refresh()
    button = operator.get_by_role("button", name=f"Confirm: {LEFT_FIXED}")
    expect(button).to_be_visible()
    expect(operator.get_by_role("button", name="Plan motion")).to_have_count(0)
    at = run.position
    button.click()
    wait_for(lambda: run.position == at + 1, 10, "the confirmation recorded")
    expect(operator.get_by_text("Confirmed").first).to_be_visible()
    # In the service's audit log, under the operator's name, with the action's number.
    recs = rig.http.get("/api/log", params={"limit": 20}).json()["records"]
    conf = next(r for r in recs if r["kind"] == "confirmation")
    assert conf["detail"] == {"procedure": run.procedure.plan_name[:64], "step": at + 1,
                              "text": LEFT_FIXED}
    assert conf["client"].startswith("console")
    expect(operator.get_by_role("button", name=f"Confirm: {LEFT_FIXED}")).to_have_count(0)
    expect(operator.get_by_text(re.compile(r"Right arm to the right bone segment")).first
           ).to_be_visible()
    while run.current() is not None:
        run.done(run.position, "marked by the test")
    panel._refresh()
    expect(operator.get_by_text(re.compile(r"Procedure complete: all 5 steps done \(12 motions, "
                                           r"8 confirmations\)"))).to_be_visible()
    for name in ("Plan motion", "Execute motion"):
        expect(operator.get_by_role("button", name=name)).to_have_count(0)
