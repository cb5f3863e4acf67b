"""EventDispatcher: every streaming bridge's events reach the listeners from one thread of
their own, in order (SimulatedBridge and CanopenBridge alike, through StreamingBridge._post).

No listener code runs on a bridge's control-loop thread, nor on the thread that called
execute(), stop() or estop(): the loop (and a stop) must never wait for a listener. The
service's listener takes the service's lock, and the service holds that lock while it calls
reset_fault() or reset_estop(), which wait for control cycles; a listener that blocks on the
loop thread would stall the very loop that keeps the arms under control.

Bounded queue. At most ``capacity`` events wait for delivery. Events are rare (a few per
execution, not one per control period), so only a listener that blocks for a long time fills
it. Overflow: ``post()`` never blocks. A batch of events that does not fit is dropped whole,
and so is every batch after it until the queue has drained (the listeners then get events
again: they see a gap, not a reordering). The drops are counted in
:attr:`EventDispatcher.dropped` and logged at ERROR once per overflow. Nothing about the robot
is lost with them: the state (read_state(), faults(), the e-stop latch) and the execution's
end (wait()) stay in the bridge.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable, Sequence

from app.bridge.base import BridgeEvent

log = logging.getLogger(__name__)

DEFAULT_CAPACITY = 1024  # events waiting for delivery at most (see the module docstring)

_Item = list[BridgeEvent] | threading.Event | None  # the queue: events, a flush marker, the end


class _Queue:
    """One thread's queue (a connect() after a close() starts a fresh one), under the
    dispatcher's condition."""

    def __init__(self) -> None:
        self.items: deque[_Item] = deque()
        self.pending = 0  # events in items
        self.overflowing = False  # dropping batches until the queue has drained


class EventDispatcher:
    """Delivers events to ``emit`` on a thread of its own, in the order they were posted;
    synchronously, on the caller's thread, while the thread is not running (before start(),
    after stop(): the bridge's loop is not running then either).

    Args:
        emit: Delivers events to the listeners (RobotBridge._emit).
        name: The thread's name.
        capacity: Events that may wait for delivery at most (>= 1); beyond, post() drops
            them (see the module docstring).
    """

    def __init__(self, emit: Callable[[Sequence[BridgeEvent]], None], name: str,
                 capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._emit = emit
        self._name = name
        self.capacity = capacity
        self._cond = threading.Condition()
        self._q = _Queue()
        self._dropped = 0
        self._thread: threading.Thread | None = None

    @property
    def dropped(self) -> int:
        """Events dropped because the queue was full, since construction."""
        with self._cond:
            return self._dropped

    def start(self) -> None:
        """Start the thread, with a fresh queue (a connect() after a close())."""
        q = _Queue()
        with self._cond:
            self._q = q
        self._thread = threading.Thread(target=self._run, args=(q,), name=self._name,
                                        daemon=True)
        self._thread.start()

    def _running(self) -> bool:
        thread = self._thread
        return thread is not None and thread.is_alive()

    def post(self, events: Sequence[BridgeEvent]) -> None:
        """Hand events to the thread; never blocks while it runs (delivers them at once, on
        this thread, when it does not)."""
        if not events:
            return
        if not self._running():
            self._emit(events)
            return
        with self._cond:
            q = self._q
            if not q.overflowing and q.pending + len(events) <= self.capacity:
                q.items.append(list(events))
                q.pending += len(events)
                self._cond.notify_all()
                return
            first = not q.overflowing
            q.overflowing = True
            self._dropped += len(events)
            waiting = q.pending
        if first:
            log.error("%s: event queue full (%d events wait for a listener that does not "
                      "return, capacity %d): dropping events until it has drained; the "
                      "bridge state stays readable", self._name, waiting, self.capacity)

    def flush(self, timeout: float = 2.0) -> bool:
        """Block until every event posted so far has been delivered; False on timeout [s]."""
        if not self._running():
            return True
        marker = threading.Event()
        with self._cond:
            self._q.items.append(marker)
            self._cond.notify_all()
        return marker.wait(timeout)

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread after the events already queued (joined unless called from it;
        a listener that still blocks after ``timeout`` [s] is left behind, daemonic)."""
        thread, self._thread = self._thread, None
        if thread is not None:
            with self._cond:
                self._q.items.append(None)
                self._cond.notify_all()
            if thread is not threading.current_thread():
                thread.join(timeout=timeout)

    def _run(self, q: _Queue) -> None:
        while True:
            with self._cond:
                while not q.items:
                    self._cond.wait()
                item = q.items.popleft()
                if isinstance(item, list):
                    q.pending -= len(item)
                    if q.pending == 0 and q.overflowing:
                        q.overflowing = False  # drained: accept events again
                        log.warning("%s: event queue drained; %d events dropped so far",
                                    self._name, self._dropped)
            if item is None:
                return
            if isinstance(item, threading.Event):
                item.set()  # flush() marker
            else:
                self._emit(item)
