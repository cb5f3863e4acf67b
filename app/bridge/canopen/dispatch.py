"""EventDispatcher: the CANopen bridge's events reach the listeners from one thread, in order.

The control loop must never wait for a listener: the service's listener takes the service's
lock, and the service holds that lock while it calls reset_fault() or reset_estop(), which
wait for control cycles. So the loop only queues its events; this thread delivers them.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Sequence

from app.bridge.base import BridgeEvent

_Item = list[BridgeEvent] | threading.Event | None  # the queue: events, a flush marker, the end


class EventDispatcher:
    """Delivers events to ``emit`` on a thread of its own, in the order they were posted;
    synchronously while the thread is not running (before start(), after stop()).

    Args:
        emit: Delivers events to the listeners (RobotBridge._emit).
        name: The thread's name.
    """

    def __init__(self, emit: Callable[[Sequence[BridgeEvent]], None], name: str) -> None:
        self._emit = emit
        self._name = name
        self._items: queue.SimpleQueue[_Item] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the thread, with a fresh queue (a connect() after a close())."""
        self._items = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, args=(self._items,), name=self._name,
                                        daemon=True)
        self._thread.start()

    def post(self, events: Sequence[BridgeEvent]) -> None:
        """Hand events to the thread (deliver them at once when it is not running)."""
        if not events:
            return
        thread = self._thread
        if thread is not None and thread.is_alive():
            self._items.put(list(events))
        else:
            self._emit(events)

    def flush(self, timeout: float = 2.0) -> bool:
        """Block until every event posted so far has been delivered; False on timeout [s]."""
        thread = self._thread
        if thread is None or not thread.is_alive():
            return True
        marker = threading.Event()
        self._items.put(marker)
        return marker.wait(timeout)

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread after the events already queued (joined unless called from it)."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._items.put(None)
            if thread is not threading.current_thread():
                thread.join(timeout=timeout)

    def _run(self, items: queue.SimpleQueue[_Item]) -> None:
        while (item := items.get()) is not None:
            if isinstance(item, threading.Event):
                item.set()  # flush() marker
            else:
                self._emit(item)
