"""The uvicorn server of the motion service, with limits so that no client can delay a stop.

uvicorn alone bounds neither the time a client may take to send a request nor the number of
open connections (its ``limit_concurrency`` answers 503 once the *open connections* reach
it, idle ones included, so a few hundred idle sockets would refuse every request, a stop on
an established connection too). :func:`build_server` adds:

* **Request receipt deadline.** :class:`LimitedH11Protocol` gives a client
  ``header_timeout_s`` to send a complete request head, counted from when the server starts
  waiting for it (the connection is accepted, or the previous response was sent), and the
  same again for the body. uvicorn's keep-alive timer is reset by every byte, so without
  this a client trickling one byte at a time (slowloris), or one that never sends a byte,
  holds its connection for ever. A late head that had begun gets 408, then the connection
  is closed.
* **Connection cap.** Beyond ``max_connections`` open connections (HTTP and WebSocket), a
  newly accepted connection is closed at once, before a byte is read: established
  connections (an operator console's) keep being served, and the file descriptors stay
  bounded (the listen backlog is ``max_connections`` too, so one accept burst adds at most
  as many again; :func:`build_server` checks the process's descriptor limit allows both).
* **Body limit.** :class:`app.api.limits.BodyLimitMiddleware` (413 before reading).
* **WebSocket limits.** Small message size and a ping interval and timeout.
* Malformed HTTP (h11 errors, e.g. a head over h11's 16 KiB) answers 400 with the service's
  JSON error body instead of uvicorn's plain text.

The protocol class hooks into uvicorn's h11 implementation (``H11Protocol``); pyproject.toml
pins the uvicorn minor release it was checked against, and tests/app/test_server_limits.py
fails when an upgrade changes what it relies on.
"""

from __future__ import annotations

import asyncio
import json
import logging
import resource
import time
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import h11
import uvicorn
from starlette.types import ASGIApp
from uvicorn.config import Config
from uvicorn.protocols.http.h11_impl import STATUS_PHRASES, H11Protocol
from uvicorn.server import ServerState

from app.api.limits import BodyLimitMiddleware

log = logging.getLogger(__name__)

FD_RESERVE = 128
"""File descriptors kept free beyond the connections' (audit log, CAN bus, logs, threads)."""

_HOOKS = ("connection_made", "connection_lost", "data_received", "on_response_complete",
          "handle_websocket_upgrade", "send_400_response")
_ATTRIBUTES = ("conn", "transport", "connections", "server_state", "loop", "cycle")


@dataclass(frozen=True)
class ServerLimits:
    """Limits of the HTTP server.

    Attributes:
        max_body_bytes: Largest accepted request body [bytes] (413 above it, unread).
        header_timeout_s: Deadline for a complete request head [s], from the connection's
            accept or the end of the previous response; the body gets as long again.
        keep_alive_timeout_s: Idle time after a response before the connection is closed
            [s]; at most ``header_timeout_s``.
        max_connections: Most open connections, HTTP and WebSocket; newer ones are closed.
        ws_max_size_bytes: Largest incoming WebSocket message [bytes] (larger: close 1009).
        ws_ping_interval_s: Interval of the server's WebSocket pings [s]; None: no pings.
        ws_ping_timeout_s: A WebSocket whose pong is this late is closed [s]; None: never.
    """

    max_body_bytes: int = 65536
    header_timeout_s: float = 5.0
    keep_alive_timeout_s: float = 5.0
    max_connections: int = 1000
    ws_max_size_bytes: int = 65536
    ws_ping_interval_s: float | None = 10.0
    ws_ping_timeout_s: float | None = 10.0

    def __post_init__(self) -> None:
        if self.max_body_bytes < 0:
            raise ValueError(f"max_body_bytes must be >= 0, got {self.max_body_bytes}")
        if not self.header_timeout_s > 0 or not self.keep_alive_timeout_s > 0:
            raise ValueError("header_timeout_s and keep_alive_timeout_s must be > 0 s")
        if self.keep_alive_timeout_s > self.header_timeout_s:
            raise ValueError(f"keep_alive_timeout_s ({self.keep_alive_timeout_s} s) must not "
                             f"exceed header_timeout_s ({self.header_timeout_s} s)")
        if self.max_connections < 1:
            raise ValueError(f"max_connections must be >= 1, got {self.max_connections}")
        if self.ws_max_size_bytes < 1:
            raise ValueError(f"ws_max_size_bytes must be >= 1, got {self.ws_max_size_bytes}")
        for name in ("ws_ping_interval_s", "ws_ping_timeout_s"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be > 0 s or None, got {value}")


class _RefusalLog:
    """Logs refused connections at most once per ``every_s`` [s], with the count since."""

    every_s = 5.0

    def __init__(self) -> None:
        self.count = 0
        self.last = -float("inf")

    def note(self, limit: int) -> None:
        self.count += 1
        now = time.monotonic()
        if now - self.last >= self.every_s:
            log.warning("connection limit (%d) reached: closed %d connection(s)", limit,
                        self.count)
            self.count, self.last = 0, now


class LimitedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a request receipt deadline and a connection cap.

    Configure through a subclass (:func:`limited_protocol`): uvicorn instantiates the class
    itself, one instance per connection.
    """

    header_timeout_s: ClassVar[float] = 5.0
    """Deadline for the request head, and again for the body [s]."""
    max_connections: ClassVar[int] = 200
    """Most open connections of the server (its ServerState); newer ones are closed."""
    _refusals: ClassVar[_RefusalLog] = _RefusalLog()

    def __init__(self, config: Config, server_state: ServerState, app_state: dict[str, Any],
                 _loop: asyncio.AbstractEventLoop | None = None) -> None:
        super().__init__(config, server_state, app_state, _loop)
        self._receipt_timer: asyncio.TimerHandle | None = None
        self._waiting_for: Literal["head", "body"] | None = None
        self._upgraded = False

    # Narrowed to Transport (a TCP connection) as in uvicorn's own H11Protocol, which ignores
    # the same override check.
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if len(self.connections) > self.max_connections and not self._make_room():
            self.connections.discard(self)
            self._refusals.note(self.max_connections)
            transport.close()
            return
        self._update_deadline()

    def _make_room(self) -> bool:
        """Over the cap: close another connection to keep this one (True), or refuse this
        one (False, here: established connections keep being served)."""
        return False

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_deadline()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self._update_deadline()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._update_deadline()

    def handle_websocket_upgrade(self, event: h11.Request) -> None:
        # The connection now belongs to the WebSocket protocol (its own ping and size limits).
        self._upgraded = True
        self._cancel_deadline()
        super().handle_websocket_upgrade(event)

    def send_400_response(self, msg: str) -> None:
        self._send_error(400, "bad_request", msg)

    # -- the request receipt deadline --------------------------------------------------------

    def _cancel_deadline(self) -> None:
        if self._receipt_timer is not None:
            self._receipt_timer.cancel()
            self._receipt_timer = None
        self._waiting_for = None

    def _update_deadline(self) -> None:
        """(Re)arm the deadline when the server starts waiting for a head or a body."""
        if self._upgraded or self.transport is None or self.transport.is_closing():
            self._cancel_deadline()
            return
        state = self.conn.their_state
        waiting: Literal["head", "body"] | None = (
            "head" if state is h11.IDLE else "body" if state is h11.SEND_BODY else None)
        if waiting == self._waiting_for:
            return
        self._cancel_deadline()
        if waiting is not None:
            self._waiting_for = waiting
            self._receipt_timer = self.loop.call_later(self.header_timeout_s,
                                                       self._deadline_passed)

    def _deadline_passed(self) -> None:
        waiting = self._waiting_for
        self._receipt_timer = None
        self._waiting_for = None
        if self.transport.is_closing():
            return
        client = f"{self.client[0]}:{self.client[1]}" if self.client else "?"
        if waiting == "head" and self.conn.trailing_data[0]:
            log.info("%s: no complete request head within %g s; closing", client,
                     self.header_timeout_s)
            self._send_error(408, "request_timeout", f"the request head did not arrive "
                             f"within {self.header_timeout_s:g} s")
            return
        if waiting == "body":
            # The app may be reading it: closing makes its receive() report a disconnect.
            log.info("%s: request body not complete within %g s; closing", client,
                     self.header_timeout_s)
        try:  # (an idle connection is closed quietly, as by the keep-alive timeout)
            self.conn.send(h11.ConnectionClosed())
        except h11.LocalProtocolError:  # a request is in progress: h11 refuses, close anyway
            pass
        self.transport.close()

    def _send_error(self, status: int, code: str, detail: str) -> None:
        """Answer ``status`` with the service's JSON error body, then close the connection."""
        body = json.dumps({"error": code, "detail": detail}).encode()
        headers = [*self.server_state.default_headers,
                   (b"content-type", b"application/json"),
                   (b"content-length", str(len(body)).encode()),
                   (b"connection", b"close")]
        try:
            output = [self.conn.send(h11.Response(status_code=status, headers=headers,
                                                  reason=STATUS_PHRASES[status])),
                      self.conn.send(h11.Data(data=body)),
                      self.conn.send(h11.EndOfMessage())]
            self.transport.write(b"".join(x for x in output if x))
        except h11.LocalProtocolError:  # a response had already begun: just close
            log.debug("could not send %d on this connection", status)
        self.transport.close()


def limited_protocol(limits: ServerLimits) -> type[LimitedH11Protocol]:
    """A :class:`LimitedH11Protocol` subclass configured with ``limits``."""
    check_uvicorn()
    return type("LimitedH11Protocol", (LimitedH11Protocol,), {
        "header_timeout_s": limits.header_timeout_s,
        "max_connections": limits.max_connections,
        "_refusals": _RefusalLog(),
    })


def check_uvicorn() -> None:
    """Raise RuntimeError when uvicorn's h11 protocol lacks what LimitedH11Protocol hooks."""
    missing = [name for name in _HOOKS if not callable(getattr(H11Protocol, name, None))]
    probe = H11Protocol.__init__.__code__.co_names
    missing += [name for name in _ATTRIBUTES if name not in probe]
    if missing:
        raise RuntimeError(f"uvicorn {uvicorn.__version__}: H11Protocol lacks {missing}; "
                           f"app/server.py must be adapted to this release")


def ensure_fd_budget(max_connections: int) -> None:
    """Make sure the process may open enough descriptors for ``max_connections`` twice over.

    Raises the soft RLIMIT_NOFILE up to the hard one if needed.

    Raises:
        ValueError: even the hard limit is too low.
    """
    needed = 2 * max_connections + FD_RESERVE
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY or soft >= needed:
        return
    if hard != resource.RLIM_INFINITY and hard < needed:
        raise ValueError(f"max_connections={max_connections} needs {needed} file descriptors; "
                         f"the process may open only {hard} (ulimit -n)")
    resource.setrlimit(resource.RLIMIT_NOFILE, (needed, hard))
    log.info("raised the file descriptor limit from %d to %d", soft, needed)


def _with_body_limit(app: ASGIApp, max_body_bytes: int) -> ASGIApp:
    """``app`` itself when it already limits bodies to ``max_body_bytes``, else wrapped."""
    installed = [m.kwargs.get("max_body_bytes") for m in getattr(app, "user_middleware", ())
                 if m.cls is BodyLimitMiddleware]
    if not installed:
        return BodyLimitMiddleware(app, max_body_bytes)
    if any(limit != max_body_bytes for limit in installed):
        raise ValueError(f"the app limits request bodies to {installed} bytes, the server "
                         f"limits to {max_body_bytes}")
    return app


def build_server(app: ASGIApp, host: str, port: int, limits: ServerLimits,
                 log_level: str = "info", front_door: bool = False) -> uvicorn.Server:
    """A uvicorn server for ``app`` on ``host``:``port`` that enforces ``limits``.

    Args:
        app: The ASGI app (create_app(); wrapped in the body limit if it has none).
        host: Interface to bind.
        port: TCP port.
        limits: The limits.
        log_level: uvicorn's log level ("info", "warning", ...).
        front_door: Accept through a front door process that serves stop and e-stop itself
            (app.gateway; ``app`` must be create_app()'s). False: uvicorn accepts itself.
    """
    ensure_fd_budget(limits.max_connections)
    config = uvicorn.Config(
        _with_body_limit(app, limits.max_body_bytes), host=host, port=port,
        log_level=log_level,
        http=limited_protocol(limits),
        ws="websockets-sansio",  # what "auto" picks with websockets installed; pinned here
        ws_max_size=limits.ws_max_size_bytes,
        ws_ping_interval=limits.ws_ping_interval_s,
        ws_ping_timeout=limits.ws_ping_timeout_s,
        # uvicorn annotates an int but only hands it to loop.call_later: float seconds work.
        timeout_keep_alive=limits.keep_alive_timeout_s,  # type: ignore[arg-type]
        backlog=limits.max_connections,
        limit_concurrency=None,  # counts idle connections: the cap above replaces it
        # Telemetry frames are small and sent to every client at 60 Hz: compressing each
        # one per connection cost the event loop a third of its time under 50 clients.
        ws_per_message_deflate=False,
        # Every command is in the audit log; a console line per request (telemetry polls,
        # plan retries) only costs the loop that serves the stop path.
        access_log=False,
    )
    if front_door:
        from fastapi import FastAPI

        from app.gateway.fronted import FrontedServer

        # The front door reads the app's state (settings, audit log): create_app()'s app.
        assert isinstance(app, FastAPI), f"the front door needs a FastAPI app, got {app!r}"
        return FrontedServer(config, app)
    return uvicorn.Server(config)
