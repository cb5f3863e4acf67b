"""Who commands: exactly one browser holds control; the others watch.

viser has no users or roles, and a disabled button can still be triggered by a raw client, so
every command callback asks :meth:`ControlArbiter.check` on the server. STOP and E-STOP are the
exceptions: any browser may stop the robot (as anyone in the theatre may press the red button).

Presence (:class:`BrowserPresence`): the controlling browser keeps the service's execution lease
alive only while it is demonstrably there. A closed tab or a killed browser ends its viser
connection at once; a network that silently drops is caught by WebSocket pings every
``interval_s``: no pong within ``timeout_s`` counts as gone.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable

import viser

log = logging.getLogger(__name__)


class NotInControl(Exception):
    """A command from a browser that does not hold control (the message says who does)."""


class ControlArbiter:
    """The one browser (viser client id) allowed to command; thread-safe.

    Args:
        on_change: Called with (old holder, new holder) after every change (outside the lock).
    """

    def __init__(self, on_change: Callable[[int | None, int | None], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._holder: int | None = None
        self._on_change = on_change

    @property
    def holder(self) -> int | None:
        """The controlling client id, or None."""
        with self._lock:
            return self._holder

    def take(self, client_id: int) -> bool:
        """Take control when nobody holds it (or ``client_id`` already does); True on success."""
        with self._lock:
            old = self._holder
            if old is not None and old != client_id:
                return False
            self._holder = client_id
        if old != client_id and self._on_change is not None:
            self._on_change(old, client_id)
        return True

    def release(self, client_id: int) -> bool:
        """Give control back; False when ``client_id`` did not hold it."""
        with self._lock:
            if self._holder != client_id:
                return False
            self._holder = None
        if self._on_change is not None:
            self._on_change(client_id, None)
        return True

    def check(self, client_id: int | None) -> None:
        """Raise NotInControl unless ``client_id`` holds control."""
        holder = self.holder
        if client_id is None or holder != client_id:
            who = "nobody holds control: press 'Take control'" if holder is None else (
                f"browser {holder} holds control")
            raise NotInControl(f"this browser cannot command ({who})")


class BrowserPresence:
    """Pings every connected browser's viser WebSocket and remembers the last pong.

    Uses the viser server's live connection objects (``websockets`` ServerConnection.ping).
    That is private to viser 1.1.x (pinned in pyproject); if it is missing the presence falls
    back to "connected means present", and the tests of the lease would catch the change.

    Args:
        server: The viser server.
        interval_s: Ping period [s].
        timeout_s: A browser whose last pong is older than this is absent [s].
    """

    def __init__(self, server: viser.ViserServer, interval_s: float = 0.1,
                 timeout_s: float = 0.5) -> None:
        self._server = server
        self.interval_s = interval_s
        self.timeout_s = timeout_s
        self._last_pong: dict[int, float] = {}
        self._lock = threading.Lock()
        self._task: asyncio.Future[None] | None = None
        self._pings: set[asyncio.Task[None]] = set()  # strong references while in flight

    def start(self) -> None:
        """Start the ping loop on viser's event loop."""
        loop = self._server.get_event_loop()
        self._task = asyncio.run_coroutine_threadsafe(self._run(), loop)

    def stop(self) -> None:
        """Cancel the ping loop."""
        if self._task is not None:
            self._task.cancel()

    def forget(self, client_id: int) -> None:
        """Drop a disconnected client."""
        with self._lock:
            self._last_pong.pop(client_id, None)

    def present(self, client_id: int | None) -> bool:
        """True while ``client_id`` is connected and answered a ping within ``timeout_s``."""
        if client_id is None or client_id not in self._server.get_clients():
            return False
        with self._lock:
            last = self._last_pong.get(client_id)
        if last is None:  # no pong yet: give a new connection its first timeout
            with self._lock:
                self._last_pong[client_id] = time.monotonic()
            return True
        return time.monotonic() - last <= self.timeout_s

    def _connections(self) -> dict[int, object]:
        infra = getattr(self._server, "_websock_server", None)
        return dict(getattr(infra, "_live_connections", {}) or {})

    async def _ping(self, client_id: int, connection: object) -> None:
        try:
            waiter = await connection.ping()  # type: ignore[attr-defined]
            await asyncio.wait_for(waiter, timeout=self.timeout_s * 4)
        except Exception:  # closed, timed out: the last pong simply gets older
            return
        with self._lock:
            self._last_pong[client_id] = time.monotonic()

    async def _run(self) -> None:
        while True:
            conns = self._connections()
            if not conns:  # cannot ping: treat every connected client as present
                now = time.monotonic()
                with self._lock:
                    for cid in self._server.get_clients():
                        self._last_pong[cid] = now
            for cid, conn in conns.items():
                task = asyncio.ensure_future(self._ping(int(cid), conn))
                self._pings.add(task)
                task.add_done_callback(self._pings.discard)
            await asyncio.sleep(self.interval_s)
