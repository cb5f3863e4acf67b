"""Helpers of the browser tests: Playwright driving Debian's chromium against the console (the
launch, page and input helpers are app.testing.chromium's, shared with the examples)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from app.testing.chromium import (
    CHROMIUM,
    TIMEOUT_MS,
    VIEWPORT,
    click,
    fill_number,
    launch,
    open_console,
)

__all__ = ["CHROMIUM", "TIMEOUT_MS", "VIEWPORT", "click", "fill_number", "launch",
           "open_console", "wait_for"]


def wait_for(predicate: Callable[[], Any], timeout_s: float = 30.0, what: str = "") -> Any:
    """Poll ``predicate`` until it returns something truthy; that value."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or predicate}")
        time.sleep(0.05)
