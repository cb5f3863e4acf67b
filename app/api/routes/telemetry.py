"""WebSocket /telemetry: joint states, execution progress and events (open, read-only).

The server sends JSON messages (see app/service/telemetry.py): ``hello`` once, then ``joints``
at the telemetry rate, ``progress`` at a tenth of it while a motion runs, and every ``event``
as it happens. The only message a client may send is ``{"renew": "<lease id>", "token":
"<bearer token>"}`` (or the token as an ``Authorization: Bearer`` header on the handshake):
only the token that started the execution renews its lease; the answer is a ``lease`` message
(``ok`` true, or the error). Reading telemetry needs no token.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.security.utils import get_authorization_scheme_param

from app.api.convert import lease_response
from app.api.deps import caller_from
from app.service.errors import ServiceError
from app.service.motion import Caller, MotionService
from app.service.telemetry import TelemetryHub

router = APIRouter(tags=["telemetry"])
log = logging.getLogger(__name__)

_MAX_CLIENT_MESSAGE = 1024  # [bytes] a renewal is ~50
_PROGRESS_EVERY = 10  # joint-state ticks per progress message


def _dumps(obj: dict[str, Any]) -> str:
    return json.dumps(obj, separators=(",", ":"))


def _caller(ws: WebSocket, token: object) -> Caller | ServiceError:
    """The caller of a renewal: the handshake's bearer token, or the message's ``token``."""
    scheme, value = get_authorization_scheme_param(ws.headers.get("authorization"))
    if isinstance(token, str) and token:
        scheme, value = "bearer", token
    try:
        return caller_from(ws, scheme or None, value or None)
    except ServiceError as exc:
        return exc


async def _handle(text: str, ws: WebSocket, service: MotionService) -> dict[str, Any]:
    """The answer to one client message."""
    try:
        msg = json.loads(text) if len(text) <= _MAX_CLIENT_MESSAGE else None
    except ValueError:
        msg = None
    lease_id = msg.get("renew") if isinstance(msg, dict) else None
    if not isinstance(lease_id, str) or not 0 < len(lease_id) <= 64:
        return {"type": "error", "error": "invalid_input",
                "detail": 'the only accepted message is {"renew": "<lease id>", "token": '
                          '"<bearer token>"}'}
    caller = _caller(ws, msg.get("token") if isinstance(msg, dict) else None)
    if isinstance(caller, ServiceError):  # not audit-logged: no identity to log it under
        return {"type": "lease", "ok": False, "lease_id": lease_id, "error": caller.code,
                "detail": caller.message + " (renewals need the token that executed: an "
                "'Authorization: Bearer' header on the handshake or a \"token\" field)"}
    try:
        pool = ws.app.state.safety_pool
        st = await asyncio.get_running_loop().run_in_executor(pool, service.renew, lease_id,
                                                              caller)
    except ServiceError as exc:
        return {"type": "lease", "ok": False, "lease_id": lease_id, "error": exc.code,
                "detail": exc.message}
    return {"type": "lease", "ok": True, **lease_response(st).model_dump()}


async def _receive(ws: WebSocket, service: MotionService, replies: asyncio.Queue[str]) -> None:
    while True:
        text = await ws.receive_text()
        replies.put_nowait(_dumps(await _handle(text, ws, service)))


@router.websocket("/telemetry")
async def telemetry(ws: WebSocket) -> None:
    """Stream telemetry until the client disconnects (one asyncio loop per connection)."""
    hub: TelemetryHub = ws.app.state.telemetry
    service: MotionService = ws.app.state.service
    if not hub.join():  # full: refuse the handshake (403) rather than crowd out commands
        await ws.close(code=1013)
        return
    try:
        await _serve(ws, hub, service)
    finally:
        hub.leave()


async def _serve(ws: WebSocket, hub: TelemetryHub, service: MotionService) -> None:
    await ws.accept()
    replies: asyncio.Queue[str] = asyncio.Queue()
    receiver = asyncio.create_task(_receive(ws, service, replies))
    loop = asyncio.get_running_loop()
    period = 1.0 / hub.rate_hz
    last_event = hub.event_seq()
    try:
        await ws.send_text(_dumps({"type": "hello", "rate_hz": hub.rate_hz,
                                   "joint_names": list(hub.joint_names),
                                   "state": service.current_state()}))
        tick, next_t = 0, loop.time()
        while not receiver.done():
            _, joints, progress = hub.latest()
            await ws.send_text(joints)
            if progress is not None and tick % _PROGRESS_EVERY == 0:
                await ws.send_text(progress)
            last_event, events = hub.events_after(last_event)
            for text in events:
                await ws.send_text(text)
            while not replies.empty():
                await ws.send_text(replies.get_nowait())
            tick += 1
            # The rate each client gets shrinks when very many are connected, so the frames
            # per second this event loop sends stay within the hub's budget and reads, plans
            # and renewals keep their share of it (stops do not use this loop at all).
            period = hub.send_period()
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:  # fell behind (slow client): resynchronise, do not burst
                next_t, delay = loop.time(), 0.0
            await asyncio.sleep(max(delay, 0.0))
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass  # the client went away
    finally:
        receiver.cancel()
        with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError,
                                 OSError):
            await receiver
