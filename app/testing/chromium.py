"""Headless Debian chromium driven by Playwright against the console: the browser tests, the
browser benchmark and the screenshot example share these (Playwright is in the ``test``
extra; its own browser download does not work on these machines, so Debian's chromium is
launched instead)."""

from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit

from playwright.sync_api import Browser, BrowserContext, Page, Playwright, ViewportSize

__all__ = ["CHROMIUM", "TIMEOUT_MS", "VIEWPORT", "click", "fill_number", "launch",
           "open_console"]

CHROMIUM = "/usr/bin/chromium"
TIMEOUT_MS = 30_000  # software WebGL on a shared 2-core machine is slow: be generous


def launch(pw: Playwright) -> Browser:
    """Headless Debian chromium (Playwright's own browser download does not work here)."""
    return pw.chromium.launch(
        executable_path=CHROMIUM, headless=True,
        args=["--no-sandbox", "--enable-unsafe-swiftshader", "--disable-background-networking",
              "--disable-component-update", "--no-first-run"])


VIEWPORT: ViewportSize = {"width": 1280, "height": 860}


def open_console(browser: Browser | BrowserContext, url: str,
                 external: list[str] | None = None) -> Page:
    """A new page showing the console, with the software-WebGL alert dismissed.

    Args:
        browser: A browser (the page gets a context of its own: a browser profile of its
            own, with its own cookies) or a context (e.g. a person's, logged in already).
        url: The console's address with a login token (``console.login_url``), or without
            one in a context that has logged in already.
        external: When given, every request to a host other than 127.0.0.1 is aborted and its
            URL appended here (the console must work offline).
    """
    page = (browser.new_page(viewport=VIEWPORT) if isinstance(browser, Browser)
            else browser.new_page())
    page.set_default_timeout(TIMEOUT_MS)
    if external is not None:
        def guard(route: Any) -> None:
            host = urlsplit(route.request.url).hostname
            if route.request.url.startswith(("data:", "blob:")) or host == "127.0.0.1":
                route.continue_()
            else:
                external.append(route.request.url)
                route.abort()
        page.route("**/*", guard)
    page.goto(url)
    page.get_by_role("button", name="EMERGENCY STOP").wait_for()
    page.locator("canvas[data-engine]").wait_for()
    alert = page.locator("#webgl-software-rendering button")
    if alert.count():
        alert.first.click()
    return page


def click(page: Page, name: str) -> None:
    """Click the button labelled ``name`` (exact)."""
    page.get_by_role("button", name=name, exact=True).click()


def fill_number(page: Page, label: str, value: float) -> None:
    """Type a number into the input labelled ``label`` and commit it."""
    box = page.get_by_label(label, exact=True)
    box.fill(f"{value:.1f}")
    box.press("Enter")
