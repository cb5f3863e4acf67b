"""The one place that maps errors to HTTP: JSON bodies ``{"error": code, "detail": message}``.

Domain refusals (ServiceError subclasses) carry their own code and status; invalid requests
answer 422; anything unexpected answers 500 with no traceback (the traceback goes to the log).
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.deps import COMMAND_METHODS, command_auth_refusal
from app.audit import AuditError, InvalidAuditInput
from app.bridge.base import BridgeError
from app.motion.trajectory import TrajectoryError
from app.service.errors import ServiceError
from app.service.motion import client_name

log = logging.getLogger(__name__)


def _body(code: str, detail: Any, status: int, headers: dict[str, str] | None = None
          ) -> JSONResponse:
    return JSONResponse({"error": code, "detail": detail}, status_code=status, headers=headers)


def _describe(errors: list[dict[str, Any]]) -> str:
    parts = []
    for e in errors[:5]:
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body") or "body"
        parts.append(f"{loc}: {e.get('msg', 'invalid')}")
    more = f" (+{len(errors) - 5} more)" if len(errors) > 5 else ""
    return "; ".join(parts) + more


def register_error_handlers(app: FastAPI) -> None:
    """Install the handlers on ``app``."""

    @app.exception_handler(ServiceError)
    async def service_error(request: Request, exc: ServiceError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        retry = getattr(exc, "retry_after_s", None)
        if retry is not None:  # 503: busy workers or a restarting planner, never queued
            headers = {"Retry-After": str(retry)}
        return _body(exc.code, exc.message, exc.status, headers)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        refusal = command_auth_refusal(request)  # malformed JSON is caught before auth runs
        if refusal is not None:
            return await service_error(request, refusal)
        # Only the location and message are used: the offending ``input`` may be raw bytes that
        # are not UTF-8 (a text/plain body), which jsonable_encoder cannot encode (it raised,
        # and the client got a 500 instead of a 422).
        errors = jsonable_encoder([{"loc": e.get("loc", ()), "msg": e.get("msg", "invalid")}
                                   for e in exc.errors()], custom_encoder={Exception: str})
        detail = _describe(errors)
        audit = getattr(request.app.state, "audit", None)
        if request.method in COMMAND_METHODS and audit is not None:
            try:  # refused commands are logged too (auth has passed, checked just above)
                host = request.client.host if request.client else None
                client = client_name(request.headers.get("x-client"), host)
                audit.append("refused", client=client, detail={
                    "command": f"{request.method} {request.url.path}", "error": "invalid_input",
                    "reason": detail[:1000]})
            except AuditError:
                log.exception("could not log a refused request")
        return _body("invalid_input", detail, 422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400:  # an unparsable body (bad UTF-8, too deep, huge integer)
            refusal = command_auth_refusal(request)
            if refusal is not None:
                return await service_error(request, refusal)
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return _body(code, str(exc.detail), exc.status_code, getattr(exc, "headers", None))

    @app.exception_handler(InvalidAuditInput)
    async def bad_log_query(request: Request, exc: InvalidAuditInput) -> JSONResponse:
        return _body("invalid_input", str(exc), 422)

    @app.exception_handler(AuditError)
    async def audit_failed(request: Request, exc: AuditError) -> JSONResponse:
        log.error("audit log failure: %s", exc)
        return _body("audit_unavailable", "the audit log could not store the record; the "
                     "command was not acknowledged", 503)

    @app.exception_handler(TrajectoryError)
    async def trajectory_error(request: Request, exc: TrajectoryError) -> JSONResponse:
        return _body("invalid_trajectory", str(exc), 422)

    @app.exception_handler(BridgeError)
    async def bridge_error(request: Request, exc: BridgeError) -> JSONResponse:
        return _body("bridge_refused", str(exc), 409)

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return _body("internal_error", "internal error; it was logged on the server", 500)
