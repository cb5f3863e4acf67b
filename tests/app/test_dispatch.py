"""The shared event dispatcher (app.bridge.dispatch): in order, off the poster's thread, a
bounded queue whose overflow drops events instead of blocking the poster."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence

import pytest

from app.bridge import BridgeEvent, EventKind
from app.bridge.dispatch import EventDispatcher


def _event(i: int) -> BridgeEvent:
    return BridgeEvent(EventKind.STOPPING, float(i), i)


class _Sink:
    """A listener that blocks until released."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.got: list[int] = []
        self.threads: set[str] = set()

    def __call__(self, events: Sequence[BridgeEvent]) -> None:
        self.threads.add(threading.current_thread().name)
        self.release.wait(5.0)
        self.got += [e.execution_id or 0 for e in events]


def test_events_arrive_in_order_on_the_dispatcher_thread() -> None:
    sink = _Sink()
    sink.release.set()
    d = EventDispatcher(sink, "test-events")
    d.post([_event(0)])  # not started: delivered at once, on this thread
    assert sink.got == [0] and sink.threads == {threading.current_thread().name}
    sink.threads.clear()
    d.start()
    for i in range(1, 50):
        d.post([_event(i)])
    assert d.flush()
    assert sink.got == list(range(50)) and sink.threads == {"test-events"}
    d.stop()
    assert d.dropped == 0


def test_a_full_queue_drops_events_instead_of_blocking_the_poster(
        caplog: pytest.LogCaptureFixture) -> None:
    sink = _Sink()
    d = EventDispatcher(sink, "test-events", capacity=3)
    d.start()
    try:
        d.post([_event(0)])  # taken by the thread, which then blocks in the listener
        deadline = time.monotonic() + 2.0
        while not sink.threads and time.monotonic() < deadline:
            time.sleep(0.001)
        with caplog.at_level(logging.ERROR, logger="app.bridge.dispatch"):
            t0 = time.monotonic()
            d.post([_event(1), _event(2)])
            d.post([_event(3)])  # the queue is full now (3 waiting)
            d.post([_event(4)])  # dropped
            d.post([_event(5), _event(6)])  # dropped: still overflowing
            assert time.monotonic() - t0 < 0.1  # never blocked
        assert d.dropped == 3
        assert [r.levelno for r in caplog.records] == [logging.ERROR]  # once per overflow
        assert "event queue full" in caplog.records[0].getMessage()
        sink.release.set()
        assert d.flush()
        assert sink.got == [0, 1, 2, 3]  # in order; the dropped ones never arrive late
        d.post([_event(7)])  # drained: accepted again
        assert d.flush() and sink.got[-1] == 7
    finally:
        sink.release.set()
        d.stop()


def test_capacity_must_be_positive() -> None:
    with pytest.raises(ValueError, match="capacity"):
        EventDispatcher(lambda events: None, "x", capacity=0)
