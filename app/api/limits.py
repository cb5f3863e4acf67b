"""Request body limit: a pure-ASGI middleware that refuses bodies over a size without reading them.

Commands are small JSON documents, so a body over the limit (64 KB by default) is refused
with 413 ``{"error": "payload_too_large", "detail": ...}`` and ``Connection: close``:

* by ``Content-Length`` before a single body byte is read (no ``100 Continue`` is sent, and
  authentication has not run yet: a huge unauthenticated body costs nothing);
* for a chunked body, by counting the bytes as the application receives them: at the first
  message that takes the total over the limit, reading stops and the answer is 413 (at most
  the limit plus one server read buffer is ever held). A route that answers without reading
  its chunked body gets ``Connection: close`` added, so the rest is not read either.

The body is never buffered here. WebSocket and lifespan scopes pass through untouched.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable

from fastapi import FastAPI, Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.deps import COMMAND_METHODS, command_auth_refusal
from app.audit import AuditError
from app.service.motion import client_name

log = logging.getLogger(__name__)

PAYLOAD_TOO_LARGE = "payload_too_large"
"""Error code of the 413 answer."""


class _BodyTooLarge(Exception):
    """Raised into the application by the wrapped ``receive`` when a streamed body overflows."""


def content_length(scope: Scope) -> int | None:
    """The request's ``Content-Length`` [bytes], or None when absent or not a number."""
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


def _has_header(scope: Scope, name: bytes) -> bool:
    return any(key == name for key, _ in scope.get("headers", ()))


class BodyLimitMiddleware:
    """Refuse HTTP request bodies larger than ``max_body_bytes`` with a 413 JSON answer.

    Args:
        app: The wrapped ASGI application.
        max_body_bytes: Largest accepted body [bytes].
        on_refused: Called with the scope of each refused request (e.g. to audit-log it);
            exceptions it raises are logged, never propagated.
    """

    def __init__(self, app: ASGIApp, max_body_bytes: int,
                 on_refused: Callable[[Scope], None] | None = None) -> None:
        if max_body_bytes < 0:
            raise ValueError(f"max_body_bytes must be >= 0, got {max_body_bytes}")
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.on_refused = on_refused

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = content_length(scope)
        if declared is not None and declared > self.max_body_bytes:
            await self._refuse(scope, send, f"the request body ({declared} bytes) is larger "
                               f"than the limit of {self.max_body_bytes} bytes")
            return

        streamed = declared is None and _has_header(scope, b"transfer-encoding")
        received = 0
        body_complete = False
        overflow = False
        response_started = False

        async def limited_receive() -> Message:
            nonlocal received, body_complete, overflow
            if overflow:
                raise _BodyTooLarge
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body_bytes:
                    overflow = True
                    raise _BodyTooLarge
                body_complete = not message.get("more_body", False)
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal response_started
            if overflow and not response_started:
                return  # the app's answer to the aborted read (e.g. a 400): ours replaces it
            if message["type"] == "http.response.start":
                response_started = True
                if streamed and not body_complete:
                    # The app answers without reading the whole chunked body (a route with
                    # no body): close afterwards, or the server would read and discard the
                    # rest, of any length.
                    message = {**message, "headers": [*message.get("headers", ()),
                                                      (b"connection", b"close")]}
            await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except Exception:
            if not overflow or response_started:
                raise
            # The app let the aborted read (or what it made of it) propagate: answered below.
        if overflow and not response_started:
            await self._refuse(scope, send, f"the request body is larger than the limit of "
                               f"{self.max_body_bytes} bytes")

    async def _refuse(self, scope: Scope, send: Send, detail: str) -> None:
        log.info("refused %s %s: %s", scope.get("method"), scope.get("path"), detail)
        if self.on_refused is not None:
            try:
                self.on_refused(scope)
            except Exception:
                log.exception("the refusal hook failed")
        body = json.dumps({"error": PAYLOAD_TOO_LARGE, "detail": detail}).encode()
        # Connection: close: the unread rest of the body is never read; the server closes.
        await send({"type": "http.response.start", "status": 413, "headers": [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ]})
        await send({"type": "http.response.body", "body": body, "more_body": False})


def _audit_refused_command(scope: Scope) -> None:
    """Audit-log a refused command whose token is valid (like the 422 refusals in errors.py).

    Unauthenticated requests are not logged: they must not be able to fill the audit log.
    """
    request = Request(scope)
    if request.method not in COMMAND_METHODS or command_auth_refusal(request) is not None:
        return
    audit = getattr(request.app.state, "audit", None)
    if audit is None:
        return
    host = request.client.host if request.client else None
    try:
        audit.append("refused", client=client_name(request.headers.get("x-client"), host),
                     detail={"command": f"{request.method} {request.url.path}",
                             "error": PAYLOAD_TOO_LARGE, "reason": "request body too large"})
    except AuditError:
        log.exception("could not log a refused request")


def install_limits(app: FastAPI, max_body_bytes: int) -> None:
    """Add :class:`BodyLimitMiddleware` (``max_body_bytes`` [bytes]) to ``app``.

    Refused commands with a valid token are audit-logged as ``refused``.
    """
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=max_body_bytes,
                       on_refused=_audit_refused_command)
