"""The front door's HTTP protocol: read the request line, then serve a stop or hand off.

Per connection the front door reads until the first line of the request is complete (at most
:data:`MAX_LINE_BYTES`; the receipt deadline of :class:`app.server.LimitedH11Protocol` still
bounds how long that may take). ``POST /api/stop``, ``POST /api/estop`` (any query) and
``POST /api/lease/<id>/renew`` of the running execution's lease are served here, by the front
door's own app; everything else (other routes, WebSocket upgrades,
malformed requests) goes to the service with the bytes read so far. When the service cannot
take it, the request is served here too, where every other route answers 503
``service_busy`` (app.gateway.front_app).

At the connection cap, a new connection closes the one that has waited longest for its request
line (the front door holds no other kind for more than a moment), not itself: connections
that never send a line (slowloris, a flood of idle sockets) cannot keep an e-stop out, and
each is dropped after the receipt deadline anyway.
"""

from __future__ import annotations

import asyncio
import logging
import re
import socket
import time
from collections.abc import Callable
from typing import Any, ClassVar

from uvicorn.config import Config
from uvicorn.server import ServerState

from app.gateway import handoff
from app.server import LimitedH11Protocol, ServerLimits, limited_protocol

log = logging.getLogger(__name__)

FRONT_DOOR_PATHS = frozenset({b"/api/stop", b"/api/estop"})
"""Paths the front door serves itself (method POST)."""
MAX_LINE_BYTES = 8192
"""A request line longer than this is handed to the service (which answers it 414/400)."""


_RENEW = re.compile(rb"/api/lease/([0-9a-f]{1,64})/renew")


def _never(_lease_id: str) -> bool:
    return False


def served_here(request_line: bytes, known_lease: Callable[[str], bool] = _never) -> bool:
    """Whether the request with this first line (no CRLF) is a stop, an e-stop or a renewal
    of a lease ``known_lease`` accepts."""
    parts = request_line.split(b" ")
    if len(parts) != 3:
        return False
    method, target, _ = parts
    if method != b"POST":
        return False
    path = target.split(b"?", 1)[0]
    if path in FRONT_DOOR_PATHS:
        return True
    renew = _RENEW.fullmatch(path)
    return renew is not None and known_lease(renew.group(1).decode())


class FrontDoorProtocol(LimitedH11Protocol):
    """LimitedH11Protocol that serves stops and hands every other connection to the service.

    Configure through :func:`front_door_protocol` (uvicorn instantiates the class itself).
    """

    channel: ClassVar[socket.socket | None] = None
    """The front door's end of the hand-off channel (app.gateway.handoff)."""
    known_lease: ClassVar[Callable[[str], bool]] = staticmethod(_never)
    """Whether a lease id is the running execution's (FrontDoorDesk.knows_lease)."""

    def __init__(self, config: Config, server_state: ServerState, app_state: dict[str, Any],
                 _loop: asyncio.AbstractEventLoop | None = None) -> None:
        super().__init__(config, server_state, app_state, _loop)
        self._first = bytearray()
        self._serving = False  # this connection's requests are served here
        self._accepted = time.monotonic()

    def _make_room(self) -> bool:
        waiting = [c for c in self.connections if isinstance(c, FrontDoorProtocol)
                   and c is not self and not c._serving and c.transport is not None
                   and not c.transport.is_closing()]
        if not waiting:
            return False
        oldest = min(waiting, key=lambda c: c._accepted)
        self.connections.discard(oldest)
        self._refusals.note(self.max_connections)
        oldest.transport.close()
        return True

    def data_received(self, data: bytes) -> None:
        if self._serving:
            super().data_received(data)
            return
        self._first += data
        end = self._first.find(b"\r\n")
        if end < 0 and len(self._first) <= MAX_LINE_BYTES:
            return  # the line is not complete; the receipt deadline runs
        if end >= 0 and served_here(bytes(self._first[:end]), type(self).known_lease):
            self._serve_here()
            return
        self._hand_off()

    def _serve_here(self) -> None:
        self._serving = True
        data, self._first = bytes(self._first), bytearray()
        super().data_received(data)
        scope = getattr(self, "scope", None)  # set once the headers are in (h11)
        if isinstance(scope, dict):  # for the Server-Timing stage ``wait`` (front_app)
            scope.setdefault("state", {})["accepted_at"] = self._accepted

    def _hand_off(self) -> None:
        sock = self.transport.get_extra_info("socket")
        channel = self.channel
        try:
            if channel is None or sock is None:
                raise handoff.HandoffRefused("no service to hand the connection to")
            handoff.send_connection(channel, sock.fileno(), bytes(self._first))
        except handoff.HandoffRefused as exc:
            log.warning("front door: %s; answering here", exc)
            self._serve_here()  # the front door's app answers 503 service_busy
            return
        # The service holds the connection now (the kernel keeps it open while the message
        # is in flight): close only this process's descriptor, without a shutdown or a byte.
        self._first = bytearray()
        self.transport.close()


def front_door_protocol(limits: ServerLimits, channel: socket.socket,
                        known_lease: Callable[[str], bool] = _never
                        ) -> type[FrontDoorProtocol]:
    """A :class:`FrontDoorProtocol` subclass with ``limits`` that hands off on ``channel``
    and serves renewals of the leases ``known_lease`` accepts."""
    base = limited_protocol(limits)
    return type("FrontDoorProtocol", (FrontDoorProtocol,), {
        "header_timeout_s": base.header_timeout_s,
        "max_connections": base.max_connections,
        "_refusals": base._refusals,
        "channel": channel,
        "known_lease": staticmethod(known_lease),
    })
