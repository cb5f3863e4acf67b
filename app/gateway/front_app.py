"""The front door's FastAPI app: stop, e-stop and renewals, and 503 for anything it had to keep.

The same guard, limits, auth, routes and error bodies as the service (app.main): the Host
check (AccessGuard), the body limit, the bearer token, ``stop_router`` and the lease router,
the error handlers.
Every answer carries ``Connection: close``, so a client's next request passes the front door's
request-line check again.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request

from app.api import access
from app.api.access import ASGIApp, Message, Receive, Scope, Send
from app.api.errors import register_error_handlers
from app.api.limits import install_limits
from app.api.routes import lease, safety
from app.core.config import Settings
from app.gateway.desk import FrontDoorDesk
from app.service.errors import ServiceBusy

log = logging.getLogger(__name__)


class CloseAfterResponse:
    """ASGI middleware: ``Connection: close`` on every HTTP response; with ``timing``, also a
    ``Server-Timing`` header: ``app;dur=<ms>``, the time from the request reaching the app to
    its answer (in the front door: the stop, its record and the answer), so that a client can
    tell the server's share of a stop's latency from its own and the network's; and the stages
    a route noted in ``scope["state"]["timing"]`` (stage -> ms; for a stop ``ctl``, the round
    trip to the control process, and ``rec``, the durable audit record), and ``wait``, from
    the connection's accept to the app (reading the request; app.gateway.protocol)."""

    def __init__(self, app: ASGIApp, timing: bool = False) -> None:
        self.app = app
        self.timing = timing

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        stages: dict[str, float] = {}
        state = scope.setdefault("state", {})
        state["timing"] = stages
        accepted = state.get("accepted_at")
        if isinstance(accepted, float):  # the front door: from the accept to this call
            stages["wait"] = (time.monotonic() - accepted) * 1e3

        async def closing(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", ())
                           if k.lower() != b"connection"]
                headers.append((b"connection", b"close"))
                if self.timing:
                    ms = (time.perf_counter() - t0) * 1e3
                    timing = ", ".join([f"app;dur={ms:.2f}"] + [
                        f"{k};dur={v:.2f}" for k, v in stages.items()])
                    headers.append((b"server-timing", timing.encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, closing)


async def _flush_refusals(app: FastAPI, desk: FrontDoorDesk) -> None:
    """Every second, the summary records of refused renewals (on a safety thread)."""
    loop = asyncio.get_running_loop()
    while True:
        await asyncio.sleep(1.0)
        try:
            await loop.run_in_executor(app.state.safety_pool, desk.write_refusal_summaries)
        except Exception:  # the audit log failing must not end the flusher
            log.exception("writing refused-renewal summaries failed")


def create_front_door_app(settings: Settings, token: str, named_tokens: dict[str, str],
                          desk: FrontDoorDesk) -> FastAPI:
    """The front door's app around ``desk`` (its audit log is closed by the lifespan)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.safety_pool = ThreadPoolExecutor(max_workers=2,
                                                   thread_name_prefix="front-safety")
        flusher = asyncio.get_running_loop().create_task(_flush_refusals(app, desk))
        try:
            yield
        finally:
            flusher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await flusher
            app.state.safety_pool.shutdown(wait=False)
            desk.close()
            desk.audit.close()

    app = FastAPI(title=f"{settings.title} (front door)", lifespan=lifespan,
                  openapi_url=None, docs_url=None, redoc_url=None)
    app.state.settings = settings
    app.state.token = token
    app.state.named_tokens = dict(named_tokens)
    app.state.service = desk
    app.state.audit = desk.audit
    register_error_handlers(app)
    install_limits(app, settings.max_body_bytes)
    access.install(app, settings)
    app.add_middleware(CloseAfterResponse, timing=True)
    app.include_router(safety.stop_router, prefix="/api")
    app.include_router(lease.router, prefix="/api")

    @app.api_route("/{path:path}", methods=["GET", "POST", "PUT", "PATCH", "DELETE", "HEAD",
                                             "OPTIONS"], include_in_schema=False)
    async def service_busy(request: Request, path: str) -> None:
        raise ServiceBusy("the motion service is not taking requests at the moment (stop "
                          "and e-stop still are); retry shortly")

    return app
