"""The service's Host and Origin checks: an ASGI front around the whole app.

Every HTTP request and every WebSocket handshake passes :class:`AccessGuard` before routing,
so no route (``/api/*``, ``/docs``, the telemetry WebSocket, a 404) is reachable around it:

* **Host**: 127.0.0.1, localhost, [::1] or a configured name, with the port the request came
  in on (app.core.access); anything else is 403 ``forbidden_host``: a DNS-rebinding page
  cannot read the robot's state or the audit trail.
* **Origin** (WebSocket handshakes): absent (a script, not a browser: commands need the token
  anyway), this port's own origin, the console's origins (registered by the launcher with
  :func:`allow_console`) or a configured one; anything else is refused with 403 before the
  socket opens.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from fastapi import FastAPI

from app.core.access import HostPolicy, LogThrottle, origin_key
from app.core.config import Settings

log = logging.getLogger(__name__)

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


def _header(scope: Scope, name: bytes) -> str | None:
    """The single value of header ``name``; None when absent or given twice."""
    values = [v for k, v in scope.get("headers", ()) if k.lower() == name]
    if len(values) != 1:
        return None
    return values[0].decode("latin-1")


class OriginRegistry:
    """Origins accepted besides the policy's (the console's, known once it runs); thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._origins: frozenset[tuple[str, str, int]] = frozenset()

    def add(self, origins: frozenset[tuple[str, str, int]]) -> None:
        """Also accept these origins."""
        with self._lock:
            self._origins = self._origins | origins

    def snapshot(self) -> frozenset[tuple[str, str, int]]:
        """The accepted origins now."""
        with self._lock:
            return self._origins


class AccessGuard:
    """ASGI middleware: Host on every request, Origin on every WebSocket handshake.

    Args:
        app: The wrapped ASGI app.
        policy: The accepted hosts and configured origins.
        registry: Further accepted origins (the console's).
    """

    def __init__(self, app: ASGIApp, policy: HostPolicy, registry: OriginRegistry) -> None:
        self.app = app
        self.policy = policy
        self.registry = registry
        self._throttle = LogThrottle()

    def refusal(self, scope: Scope) -> tuple[str, str] | None:
        """(code, detail) when ``scope`` is refused, else None."""
        server = scope.get("server")
        port = int(server[1]) if server and server[1] is not None else 0
        host = _header(scope, b"host")
        if not self.policy.host_allowed(host, port):
            return "forbidden_host", (f"Host {host!r} is not served here; use "
                                      f"127.0.0.1:{port} or a configured name")
        if scope["type"] == "websocket":
            origins = [v for k, v in scope.get("headers", ()) if k.lower() == b"origin"]
            origin = origins[0].decode("latin-1") if len(origins) == 1 else None
            if len(origins) > 1 or (origin is not None and not self.policy.origin_allowed(
                    origin, port, self.registry.snapshot())):
                return "forbidden_origin", (f"WebSocket from origin {origin!r} refused: only "
                                            "the console's and configured origins may connect")
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        refused = self.refusal(scope)
        if refused is None:
            await self.app(scope, receive, send)
            return
        code, detail = refused
        skipped = self._throttle.ready(time.monotonic())
        if skipped is not None:
            log.warning("refused %s %s: %s%s", scope["type"], scope.get("path", ""), detail,
                        f" ({skipped} more refusals since the last line)" if skipped else "")
        body = json.dumps({"error": code, "detail": detail}).encode()
        headers = [(b"content-type", b"application/json"),
                   (b"content-length", str(len(body)).encode())]
        if scope["type"] == "http":
            await send({"type": "http.response.start", "status": 403, "headers": headers})
            await send({"type": "http.response.body", "body": body})
        elif "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": 403,
                        "headers": headers})
            await send({"type": "websocket.http.response.body", "body": body})
        else:  # a server without the denial-response extension answers 403 to this
            await send({"type": "websocket.close", "code": 1008})


def policy_of(settings: Settings, bind_host: str) -> HostPolicy:
    """The host policy of a port bound to ``bind_host`` under these settings."""
    return HostPolicy.build(bind_host, settings.allowed_hosts, settings.allowed_origins)


def install(app: FastAPI, settings: Settings) -> None:
    """Put the guard in front of ``app``; ``app.state.access_origins`` takes further origins."""
    registry = OriginRegistry()
    app.state.access_origins = registry
    app.add_middleware(AccessGuard, policy=policy_of(settings, settings.host),
                       registry=registry)


def allow_console(app: FastAPI, console_url: str, console_host: str) -> None:
    """Accept WebSockets from the console's origins: every name the console answers, with its
    port (known only once it runs)."""
    key = origin_key(console_url.split("?", 1)[0].rstrip("/"))
    if key is None:
        return
    policy = policy_of(app.state.settings, console_host)  # set by app.main.create_app
    app.state.access_origins.add(policy.own_origins(key[2]))
