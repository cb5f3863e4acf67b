"""Draw docs/console.png: the console with the paper's middle-arm plan previewed.

Starts the motion service (simulated robot) and the console in this process, drives the page
with Playwright in Debian's chromium like the browser tests, and prints the console's measured
heatmap latencies. Run: ``python3 -m examples.console_screenshot [OUT.png]``.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from playwright.sync_api import sync_playwright

from app.console.console import ConsoleOptions
from app.console.launch import start_console
from app.testing.chromium import click, fill_number, launch, open_console
from app.testing.live_server import Server
from robot_description.parameters import load_parameters
from robot_description.position_ik import tool_position
from robot_description.presets import PAPER_TARGET_DEG, preset_state

REPO = Path(__file__).resolve().parents[1]


def main(out: Path) -> None:
    """Start everything, plan the paper's target, take the screenshot."""
    params = load_parameters()
    state = preset_state(params, "paper_v_a")
    state["middle_j2_shoulder"], state["middle_j3_elbow"] = map(math.radians, PAPER_TARGET_DEG)
    x, y, _ = tool_position(params, "middle", state) * 1e3
    with tempfile.TemporaryDirectory() as tmp:
        service = Server(Path(tmp), "screenshot-token")
        console = start_console(service.url, "screenshot-token", ConsoleOptions(port=0))
        try:
            with sync_playwright() as pw:
                browser = launch(pw)
                page = browser.new_page(viewport={"width": 1500, "height": 940})
                page.close()
                page = open_console(browser, console.login_url)
                page.set_viewport_size({"width": 1500, "height": 940})
                click(page, "Take control")
                fill_number(page, "Target x [mm]", x)
                fill_number(page, "Target y [mm]", y)
                click(page, "Plan")
                page.get_by_text("3D check passed").wait_for()
                page.locator("#webgl-software-rendering button").click(timeout=2000) \
                    if page.locator("#webgl-software-rendering button").count() else None
                time.sleep(3.0)
                page.screenshot(path=str(out))
                browser.close()
        finally:
            lat = np.array(console.heatmap_latency_ms)
            console.close()
            service.stop()
    print(f"wrote {out}")
    if lat.size:
        print(f"heatmap latency in the console (request -> image set): median "
              f"{np.median(lat):.1f} ms, p95 {np.percentile(lat, 95):.1f} ms, n={lat.size}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "docs" / "console.png")
