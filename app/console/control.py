"""Who commands: exactly one browser holds control; the others watch and may ask for it.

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
import concurrent.futures
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import viser

from app.console.errors import ConsoleError

log = logging.getLogger(__name__)


class NotInControl(ConsoleError):
    """A command from a browser that does not hold control (the message says who does)."""


@dataclass(frozen=True)
class ControlRequest:
    """An observer's request for control, waiting for the holder's answer.

    Attributes:
        requester: The asking client id.
        since: time.monotonic() of the request [s].
    """

    requester: int
    since: float


class ControlArbiter:
    """The one browser (viser client id) allowed to command, and the hand-over; thread-safe.

    Hand-over: the holder releases (control is free, anyone may take it), or another browser
    requests it and the holder grants (it passes) or refuses (it stays). A request also passes
    when the holder's presence has been gone for a set time (:meth:`pass_if_absent`). At most
    one request waits at a time.

    Args:
        on_change: Called with (old holder, new holder) after every change (outside the lock).
        describe: Names a client id in messages (default ``"browser N"``).
    """

    def __init__(self, on_change: Callable[[int | None, int | None], None] | None = None,
                 describe: Callable[[int], str] | None = None) -> None:
        self._lock = threading.Lock()
        self._holder: int | None = None
        self._pending: ControlRequest | None = None
        self._on_change = on_change
        self._describe = describe or (lambda cid: f"browser {cid}")

    @property
    def holder(self) -> int | None:
        """The controlling client id, or None."""
        with self._lock:
            return self._holder

    @property
    def pending(self) -> ControlRequest | None:
        """The waiting request, or None."""
        with self._lock:
            return self._pending

    def _changed(self, old: int | None, new: int | None) -> None:
        if old != new and self._on_change is not None:
            self._on_change(old, new)

    def take(self, client_id: int) -> bool:
        """Take control when nobody holds it (or ``client_id`` already does); True on success."""
        with self._lock:
            old = self._holder
            if old is not None and old != client_id:
                return False
            self._holder = client_id
            if self._pending is not None and self._pending.requester == client_id:
                self._pending = None
        self._changed(old, client_id)
        return True

    def release(self, client_id: int) -> bool:
        """Give control back (a waiting request is dropped: control is free for anyone);
        False when ``client_id`` did not hold it."""
        with self._lock:
            if self._holder != client_id:
                return False
            self._holder = None
            self._pending = None
        self._changed(client_id, None)
        return True

    def request(self, client_id: int, now: float | None = None) -> str:
        """Ask for control. Returns ``"taken"`` (nobody held it: ``client_id`` now does),
        ``"holder"`` (it already holds control), ``"asked"`` (the request waits for the
        holder), ``"waiting"`` (it had asked already) or ``"busy"`` (another browser's request
        waits)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self._holder == client_id:
                return "holder"
            if self._holder is None:
                taken = True
                self._holder, self._pending = client_id, None
            else:
                taken = False
                if self._pending is not None:
                    return "waiting" if self._pending.requester == client_id else "busy"
                self._pending = ControlRequest(client_id, now)
        if taken:
            self._changed(None, client_id)
            return "taken"
        return "asked"

    def grant(self, client_id: int) -> int | None:
        """The holder ``client_id`` hands control to the requester; the new holder, or None
        when ``client_id`` does not hold control or nobody asked."""
        with self._lock:
            if self._holder != client_id or self._pending is None:
                return None
            new = self._pending.requester
            self._holder, self._pending = new, None
        self._changed(client_id, new)
        return new

    def refuse(self, client_id: int) -> int | None:
        """The holder ``client_id`` keeps control; the refused requester, or None when
        ``client_id`` does not hold control or nobody asked."""
        with self._lock:
            if self._holder != client_id or self._pending is None:
                return None
            refused = self._pending.requester
            self._pending = None
        return refused

    def withdraw(self, client_id: int) -> bool:
        """Drop ``client_id``'s waiting request (it left); True when it had one."""
        with self._lock:
            if self._pending is None or self._pending.requester != client_id:
                return False
            self._pending = None
        return True

    def pass_if_absent(self, silent_for: Callable[[int], float], after_s: float) -> int | None:
        """Hand control to the requester when the holder has been silent (no presence) for
        at least ``after_s``; the new holder, or None when nothing changed."""
        with self._lock:
            holder, pending = self._holder, self._pending
            if holder is None or pending is None or silent_for(holder) < after_s:
                return None
            self._holder, self._pending = pending.requester, None
        self._changed(holder, pending.requester)
        return pending.requester

    def check(self, client_id: int | None) -> None:
        """Raise NotInControl unless ``client_id`` holds control."""
        holder = self.holder
        if client_id is None or holder != client_id:
            who = ("nobody holds control: press 'Take control'" if holder is None
                   else f"{self._describe(holder)} holds control")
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
        self._task: concurrent.futures.Future[None] | None = None
        self._pings: set[asyncio.Task[None]] = set()  # strong references while in flight

    def start(self) -> None:
        """Start the ping loop on viser's event loop."""
        loop = self._server.get_event_loop()
        self._task = asyncio.run_coroutine_threadsafe(self._run(), loop)

    def stop(self) -> None:
        """Cancel the ping loop."""
        if self._task is not None:
            self._task.cancel()

    def silent_for(self, client_id: int) -> float:
        """Seconds since ``client_id`` last answered a ping (0 before its first answer is due,
        infinite once it is disconnected)."""
        if client_id not in self._server.get_clients():
            return math.inf
        with self._lock:
            last = self._last_pong.get(client_id)
        return 0.0 if last is None else max(0.0, time.monotonic() - last)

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
