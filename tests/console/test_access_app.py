"""Acceptance of the console's access control against the running app: ``python -m app`` as a
subprocess (console token from the environment, two named operators from a tokens file),
checked black-box over raw HTTP and WebSockets and in Debian's chromium (Playwright).

Nothing here looks inside the app: outcomes come from the pages, the service's API and its
audit log. Every wait is bounded; nothing asserts how long anything took.
"""

from __future__ import annotations

import functools
import http.server
import json
import os
import re
import signal
import subprocess
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from app_process import start_app, wait_console_url
from browser import TIMEOUT_MS, VIEWPORT, click, fill_number, launch, open_console, wait_for
from live_server import free_port
from playwright.sync_api import Browser, BrowserContext, Page, expect, sync_playwright
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from robot_description.parameters import load_parameters
from robot_description.position_ik import tool_position
from robot_description.presets import preset_state

REPO = Path(__file__).resolve().parents[2]
MAIN = "access-app-main-token-0123456789"
CONSOLE = "access-app-console-token-0123456789"
ALICE = "alice-access-token-0123456789"
BOB = "bob-access-token-0123456789ab"
SUBPROTOCOL = "viser-v1.1.1"
AUTH = {"Authorization": f"Bearer {MAIN}"}


@dataclass
class App:
    """``python -m app`` running, with what it printed."""

    proc: subprocess.Popen[str]
    api: int
    ui: int
    printed_url: str
    output: list[str] = field(default_factory=list)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.ui}/"

    @property
    def service(self) -> str:
        return f"http://127.0.0.1:{self.api}"

    def log(self, limit: int = 50) -> list[dict]:
        return httpx.get(f"{self.service}/api/log", params={"limit": limit},
                         timeout=30).json()["records"]

    def state(self) -> dict:
        return httpx.get(f"{self.service}/api/state", timeout=30).json()

    def cookie(self, url: str | None = None) -> str:
        """Log in over plain HTTP; the ``Cookie`` header value of the new session."""
        r = httpx.get(url or self.printed_url, timeout=30)
        assert r.status_code == 303, r.text
        return r.headers["set-cookie"].split(";")[0]


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[App]:
    tmp = tmp_path_factory.mktemp("access-app")
    tokens = tmp / "operators.txt"
    tokens.write_text(f"alice {ALICE}\nbob {BOB}\n")
    api, ui = free_port(), free_port()
    env = {**os.environ, "MANDIBLE_TOKEN": MAIN, "MANDIBLE_CONSOLE_TOKEN": CONSOLE,
           "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)}
    proc, seen = start_app(["--port", str(api), "--console-port", str(ui),
                            "--data-dir", str(tmp / "data"), "--tokens-file", str(tokens),
                            "--control-handover-s", "600"], env)
    try:
        url = wait_console_url(proc, seen, 120)
        yield App(proc, api, ui, url, seen)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module", autouse=True)
def _patient_expect() -> Iterator[None]:
    """Assertions wait as long as the pages may take on a loaded machine (this module)."""
    expect.set_options(timeout=TIMEOUT_MS)
    yield
    expect.set_options(timeout=5_000)  # Playwright's default


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as pw:
        b = launch(pw)
        yield b
        b.close()


def _context(browser: Browser) -> BrowserContext:
    ctx = browser.new_context(viewport=VIEWPORT)
    ctx.set_default_timeout(TIMEOUT_MS)
    return ctx


def _console_ws(app: App, headers: dict[str, str]) -> ClientConnection:
    return connect(f"ws://127.0.0.1:{app.ui}/", additional_headers=headers,
                   subprotocols=[SUBPROTOCOL], open_timeout=15)


def _status(fn: object) -> int:
    with pytest.raises(InvalidStatus) as info:
        fn().close()  # type: ignore[operator]
    return info.value.response.status_code


def _with_host(url: str, host: str) -> int:
    """The status of a GET of ``url`` with this Host header."""
    return httpx.get(url, headers={"Host": host}, timeout=30).status_code


# ------------------------------------------------------------------------------ black box


def test_the_printed_address_carries_the_console_token(app: App) -> None:
    assert app.printed_url == f"{app.base}?token={CONSOLE}"
    assert "".join(app.output).count(CONSOLE) == 1  # printed once


def test_black_box_websocket_origin_session_and_host_checks(app: App) -> None:
    own = f"http://127.0.0.1:{app.ui}"
    cookie = app.cookie()
    # the console's WebSocket: the right Origin and no session is refused
    assert _status(lambda: _console_ws(app, {"Origin": own})) == 401
    # a valid session but another Origin is refused
    assert _status(lambda: _console_ws(app, {"Origin": "http://evil.example",
                                             "Cookie": cookie})) == 403
    # the session and the right Origin work: viser's GUI state arrives
    with _console_ws(app, {"Origin": own, "Cookie": cookie}) as ws:
        assert isinstance(ws.recv(timeout=15), bytes)
    # Host: evil.example gets a 4xx from the console and from the service
    for url in (app.base, app.printed_url, f"{app.service}/api/state", f"{app.service}/api/log",
                f"{app.service}/docs"):
        status = _with_host(url, "evil.example")
        assert 400 <= status < 500, (url, status)
    # the service's telemetry: another Origin is refused, no Origin (a script) works
    telemetry = f"ws://127.0.0.1:{app.api}/api/telemetry"
    assert _status(lambda: connect(telemetry, additional_headers={
        "Origin": "http://evil.example"}, open_timeout=15)) == 403
    with connect(telemetry, open_timeout=15) as ws:
        assert json.loads(ws.recv(timeout=15))["type"] == "hello"
    with connect(telemetry, additional_headers={"Origin": own}, open_timeout=15) as ws:
        assert json.loads(ws.recv(timeout=15))["type"] == "hello"  # the console's origin


def test_a_named_token_logs_in_its_person_and_a_wrong_one_does_not(app: App) -> None:
    for token in (ALICE, BOB, CONSOLE):
        assert app.cookie(f"{app.base}?token={token}")
    for token in ("wrong", MAIN, ALICE + "x"):  # the service's own token is no login either
        r = httpx.get(f"{app.base}?token={token}", timeout=30)
        assert r.status_code == 403 and "not valid" in r.text


# --------------------------------------------------------------------------------- browser


def test_printed_address_works_in_the_browser_and_a_reload_keeps_the_session(
        app: App, browser: Browser) -> None:
    ctx = _context(browser)
    try:
        page = open_console(ctx, app.printed_url)
        assert page.url == app.base  # the token left the address bar
        cookie = next(c for c in ctx.cookies() if c["name"] == f"mandible-console-{app.ui}")
        assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
        click(page, "Take control")
        expect(page.get_by_text(re.compile(r"^You hold control \(operator, browser"))
               ).to_be_visible()
        expect(page.get_by_text(re.compile(r"^Robot: (IDLE|DONE|STOPPED)"))).to_be_visible()
        page.reload()
        expect(page.get_by_role("button", name="EMERGENCY STOP")).to_be_visible()
        assert page.url == app.base
        expect(page.get_by_text("needs a login")).to_have_count(0)
        expect(page.get_by_text(re.compile(r"^You are observing \(operator, browser"))
               ).to_be_visible()
    finally:
        ctx.close()


def test_a_wrong_token_shows_the_login_page_whose_form_logs_in(app: App,
                                                                browser: Browser) -> None:
    ctx = _context(browser)
    try:
        page = ctx.new_page()
        page.goto(f"{app.base}?token=not-the-token")
        expect(page.get_by_text("That token is not valid.")).to_be_visible()
        expect(page.get_by_role("button", name="EMERGENCY STOP")).to_have_count(0)
        page.goto(app.base)  # no token at all: the same page, without the complaint
        expect(page.get_by_text("This console needs a login.")).to_be_visible()
        expect(page.get_by_text("That token is not valid.")).to_have_count(0)
        page.get_by_label("Token").fill(CONSOLE)
        page.get_by_role("button", name="Log in").click()
        expect(page.get_by_role("button", name="EMERGENCY STOP")).to_be_visible()
        assert page.url == app.base
    finally:
        ctx.close()


_EVIL_PAGE = """<!doctype html><html><body><h1>another page on this machine</h1><script>
window.result = {opened: false, closed: false, frameLoaded: false, sent: 0};
const frame = document.createElement("iframe");
frame.id = "console"; frame.width = 400; frame.height = 300;
frame.onload = () => { window.result.frameLoaded = true; };
frame.src = "http://127.0.0.1:UI/";
document.body.appendChild(frame);
const ws = new WebSocket("ws://127.0.0.1:UI/", ["SUBPROTOCOL"]);
ws.onopen = () => {
  window.result.opened = true;
  ws.send(new Uint8Array([0x82, 0xa4]));  // would be viser's GUI messages
  window.result.sent += 1;
};
ws.onclose = (e) => { window.result.closed = true; window.result.code = e.code; };
</script></body></html>"""


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:
        pass


def test_a_page_from_another_local_origin_is_refused_and_presses_nothing(
        app: App, browser: Browser, tmp_path: Path) -> None:
    """The operator's browser is logged in (the session cookie is sent along: another port of
    127.0.0.1 is the same site). A page served by a second local HTTP server opens a
    WebSocket to the console and frames it; both are refused, and nothing moves."""
    (tmp_path / "index.html").write_text(
        _EVIL_PAGE.replace("UI", str(app.ui)).replace("SUBPROTOCOL", SUBPROTOCOL))
    handler = functools.partial(_Quiet, directory=str(tmp_path))
    evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    ctx = _context(browser)
    try:
        console = open_console(ctx, app.printed_url)  # logged in, in this browser
        click(console, "Take control")
        expect(console.get_by_text(re.compile(r"^You hold control"))).to_be_visible()
        before_log, before_state = app.log(), app.state()
        page = ctx.new_page()
        page.goto(f"http://127.0.0.1:{evil.server_address[1]}/")
        page.wait_for_function("window.result.closed && window.result.frameLoaded")
        result = page.evaluate("window.result")
        assert result["opened"] is False and result["sent"] == 0, result
        framed = page.frame(name="console")  # the console refuses to be framed
        assert framed is not None and framed.url.startswith("chrome-error://"), framed
        expect(page.frame_locator("#console").get_by_role("button", name="EMERGENCY STOP")
               ).to_have_count(0)
        assert app.log() == before_log
        after = app.state()
        assert (after["state"], after["latest_plans"], after["estop_latched"]) == (
            before_state["state"], before_state["latest_plans"], before_state["estop_latched"])
        expect(console.get_by_text(re.compile(r"^You hold control"))).to_be_visible()
    finally:
        ctx.close()
        evil.shutdown()
        evil.server_close()


def _small_move_mm() -> tuple[float, float]:
    """The middle arm's tool at J2 -8 deg, J3 8 deg (from the start pose): a short move."""
    params = load_parameters()
    state = preset_state(params, "paper_v_a")
    state["middle_j2_shoulder"], state["middle_j3_elbow"] = -0.13962634, 0.13962634
    p = tool_position(params, "middle", state)
    return float(p[0] * 1e3), float(p[1] * 1e3)


def _plan_approve_execute(app: App, page: Page) -> str:
    """Drive the small move from ``page`` to its end; the plan id."""
    x, y = _small_move_mm()
    fill_number(page, "Target x [mm]", x)
    fill_number(page, "Target y [mm]", y)
    # the target is set once the ghost shows one of its two elbow solutions
    ghost = r"ghost: \w+ \(J2 (-8\.0 deg, J3 8\.0|-1\.0 deg, J3 -8\.0) deg"
    expect(page.get_by_text(re.compile(ghost))).to_be_visible()
    old = app.state()["latest_plans"].get("middle")
    click(page, "Plan")
    plan_id = wait_for(lambda: (p := app.state()["latest_plans"].get("middle")) != old and p,
                       60, "a new plan")
    expect(page.get_by_role("button", name="Approve...")).to_be_enabled()
    click(page, "Approve...")
    page.get_by_role("dialog").get_by_role("button", name="Confirm approval").click()
    wait_for(lambda: app.state()["approved_plan"] == plan_id, 30, "approval")
    click(page, "Execute")
    end = wait_for(lambda: (s := app.state())["state"] in ("DONE", "STOPPED", "FAULT", "ESTOP")
                   and s["state"], 90, "the end of the motion")
    assert end == "DONE", app.log(10)  # the lease was renewed with bob's own token
    return plan_id


def _holder_text(page: Page, name: str) -> None:
    expect(page.get_by_text(re.compile(rf"^Control: {name} \(browser \d+\)$"))).to_be_visible()


def test_two_named_operators_see_each_other_and_control_is_refused_then_granted(
        app: App, browser: Browser) -> None:
    ca, cb = _context(browser), _context(browser)
    try:
        alice = open_console(ca, f"{app.base}?token={ALICE}")
        bob = open_console(cb, f"{app.base}?token={BOB}")
        click(alice, "Take control")
        expect(alice.get_by_text(re.compile(r"^You hold control \(alice, browser \d+\)\.$"))
               ).to_be_visible()
        for page in (alice, bob):  # both see who holds control and who is here, by name
            _holder_text(page, "alice")
            expect(page.get_by_text(re.compile(
                r"alice \(browser \d+\) - in control.*bob \(browser \d+\)"
                r"|bob \(browser \d+\).*alice \(browser \d+\) - in control"))).to_be_visible()
        for offer in ("Take control", "Request control"):  # nothing to take for the holder
            expect(alice.get_by_role("button", name=offer)).to_have_count(0)
        expect(bob.get_by_role("button", name="Take control")).to_have_count(0)

        click(bob, "Request control")  # refused ...
        expect(alice.get_by_text(re.compile(r"^bob \(browser \d+\) asks for control\.$"))
               ).to_be_visible()
        click(alice, "Refuse")
        expect(bob.get_by_text("Control refused").first).to_be_visible()
        expect(bob.get_by_text(re.compile(r"^alice \(browser \d+\) keeps control"))
               ).to_be_visible()
        _holder_text(bob, "alice")
        click(bob, "Plan")
        expect(bob.get_by_text("Not in control").first).to_be_visible()

        click(bob, "Request control")  # ... then granted
        click(alice, "Grant control")
        expect(bob.get_by_text(re.compile(r"^You hold control \(bob, browser \d+\)\.$"))
               ).to_be_visible()
        _holder_text(alice, "bob")
        expect(alice.get_by_text(re.compile(r"^You are observing \(alice, browser \d+\)\.$"))
               ).to_be_visible()
        expect(alice.get_by_role("button", name="Request control")).to_be_visible()
        expect(bob.get_by_role("button", name="Request control")).to_have_count(0)

        # bob moves the arm: his commands and lease renewals carry his own token
        plan_id = _plan_approve_execute(app, bob)
        records = app.log(100)
        starts = [r for r in records if r["kind"] == "execute_start"]
        assert starts and starts[0]["plan_id"] == plan_id
        assert re.fullmatch(r"bob/console-browser-\d+", starts[0]["client"]), starts[0]
        refused = [r for r in records if r["kind"] == "refused"]  # at most a renewal that
        # crossed the motion's end; never one refused as another token's or unauthorised
        assert all(r["detail"]["error"] == "lease_ended" for r in refused), refused

        # STOP works for the holder and the observer; the audit log names each person
        click(bob, "STOP")
        wait_for(lambda: any(r["kind"] == "stop" and r["client"].startswith("bob/")
                             for r in app.log()), 30, "bob's stop in the audit log")
        click(alice, "STOP")
        stops = wait_for(lambda: [r["client"] for r in app.log() if r["kind"] == "stop"
                                  and r["client"].startswith("alice/")], 30, "alice's stop")
        assert re.fullmatch(r"alice/console-browser-\d+", stops[0]), stops
        bobs = [r["client"] for r in app.log() if r["kind"] == "stop"
                and r["client"].startswith("bob/")]
        assert re.fullmatch(r"bob/console-browser-\d+", bobs[0]), bobs
        click(bob, "Release control")
        expect(alice.get_by_text("Control: nobody (press Take control)")).to_be_visible()
        expect(alice.get_by_role("button", name="Take control")).to_be_visible()
    finally:
        ca.close()
        cb.close()


def test_the_service_port_refuses_the_console_cookie_as_a_credential(app: App) -> None:
    """The session cookie (sent to every port of 127.0.0.1) is no credential on the service."""
    cookie = app.cookie()
    r = httpx.post(f"{app.service}/api/estop", headers={"Cookie": cookie}, timeout=30)
    assert r.status_code == 401 and not app.state()["estop_latched"]
