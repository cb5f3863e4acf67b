"""What the console does not wait for (issue 13: "cut what is not computation"; the timings
are bench/bench_console.py's): the display shows a telemetry sample when it arrives, not at
the next tick of a clock of its own."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace
from typing import Any

from app.console.console import OperatorConsole
from app.console.service_client import TelemetryFeed

SAMPLE = {"type": "joints", "positions": {"middle_j2_shoulder": 0.1, "middle_j3_elbow": 0.2},
          "state": "IDLE", "moving": False, "estop_latched": False, "fault": None}


def test_the_feed_wakes_its_waiter_once_per_joint_state_message() -> None:
    feed = TelemetryFeed("ws://127.0.0.1:9/api/telemetry")  # never started: fed by hand
    assert not feed.wait_fresh(0.0)
    feed._handle(SAMPLE)
    assert feed.wait_fresh(0.0)
    assert not feed.wait_fresh(0.0)  # the same message does not wake it twice
    feed._handle({"type": "progress", "t": 0.5, "duration": 1.0})
    assert not feed.wait_fresh(0.0)  # only joint states are samples to show


def _stub(feed: TelemetryFeed, shown: list[dict[str, float]]) -> Any:
    """What OperatorConsole._display_loop uses, with a display period of 1000 s."""
    return SimpleNamespace(
        options=SimpleNamespace(display_hz=0.001), _quit=threading.Event(), feed=feed,
        scene=SimpleNamespace(show_robot=lambda pos: shown.append(dict(pos))),
        _passive={}, _record_executed=lambda snap: None, arm="middle",
        _assess=lambda: None, _request_heatmap=lambda: None,
        safety=SimpleNamespace(show_state=lambda *a: None, state_md=SimpleNamespace()),
        progress=SimpleNamespace(value=0.0), server=SimpleNamespace(flush=lambda: None))


def test_the_display_shows_a_sample_when_it_arrives_not_at_its_next_tick() -> None:
    feed = TelemetryFeed("ws://127.0.0.1:9/api/telemetry")
    shown: list[dict[str, float]] = []
    con = _stub(feed, shown)
    loop = threading.Thread(target=OperatorConsole._display_loop, args=(con,), daemon=True)
    loop.start()
    try:
        time.sleep(0.2)  # the loop is waiting
        feed._handle(SAMPLE)
        deadline = time.monotonic() + 20.0  # the period is 1000 s: only a wake-up shows it
        while not shown and time.monotonic() < deadline:
            time.sleep(0.01)
        assert shown and shown[0]["middle_j2_shoulder"] == 0.1, \
            "the sample waited for the display's next tick"
    finally:
        con._quit.set()
        feed._handle(SAMPLE)  # wake it to see the quit
        loop.join(timeout=5.0)
