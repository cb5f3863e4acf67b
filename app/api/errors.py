"""The one place that maps errors to HTTP: JSON bodies ``{"error": code, "detail": message}``.

:data:`HTTP_ANSWERS` is the table from exception class to HTTP answer (status, code, headers);
an exception is answered by the entry of the nearest class in its MRO, the same rule by which
Starlette picks the handler. Domain errors carry no HTTP status: the refusals of the service
(``ServiceError``) carry their own ``code`` (the audit log records it too), the others are
named here. Invalid requests answer 422; anything without an entry (unexpected) answers 500
with no traceback (the traceback goes to the log).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.deps import COMMAND_METHODS, AuthInvalid, AuthMissing, command_auth_refusal
from app.audit import AuditError, InvalidAuditInput
from app.bridge.errors import BridgeError
from app.motion.trajectory import TrajectoryError
from app.service import errors as err
from app.service.errors import ServiceError
from app.service.motion import client_name
from planner.errors import MandibleError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HttpAnswer:
    """How the API answers one exception class.

    Attributes:
        status: The HTTP status.
        code: The body's ``"error"``; None for a refusal (a ServiceError), whose own ``code``
            it is.
        retry_after_s: A ``Retry-After`` header [s]: worth retrying at once, nothing changed.
        detail: A fixed ``"detail"`` in place of the exception's message, which then goes to
            the log only.
    """

    status: int
    code: str | None = None
    retry_after_s: int | None = None
    detail: str | None = None


HTTP_ANSWERS: Final[Mapping[type[MandibleError], HttpAnswer]] = {
    # The service's refusals (every ServiceError subclass has its own entry:
    # tests/app/test_error_table.py), in the order of app.service.errors.
    ServiceError: HttpAnswer(409),
    err.InvalidGoal: HttpAnswer(422),
    err.GoalUnreachable: HttpAnswer(422),
    err.StartInCollision: HttpAnswer(409),
    err.GoalInCollision: HttpAnswer(409),
    err.NoPathFound: HttpAnswer(409),
    err.VerificationFailed: HttpAnswer(409),
    err.PlanNotFound: HttpAnswer(404),
    err.PlanSuperseded: HttpAnswer(409),
    err.HashMismatch: HttpAnswer(409),
    err.NotApproved: HttpAnswer(409),
    err.StalePlan: HttpAnswer(409),
    err.IllegalState: HttpAnswer(409),
    err.BridgeRefused: HttpAnswer(409),
    err.LeaseNotFound: HttpAnswer(404),
    err.LeaseEnded: HttpAnswer(409),
    err.ZoneNotFound: HttpAnswer(404),
    err.ZoneLimit: HttpAnswer(409),
    err.FootprintUnavailable: HttpAnswer(409),
    err.PlannerBusy: HttpAnswer(503, retry_after_s=1),  # busy workers: refused, never queued
    err.ServiceBusy: HttpAnswer(503, retry_after_s=1),  # the front door kept the request
    err.PlannerFailed: HttpAnswer(503, retry_after_s=1),  # a worker died or timed out
    err.StopRequested: HttpAnswer(409),
    err.ControlUnavailable: HttpAnswer(503),
    err.LeaseForbidden: HttpAnswer(403),
    err.ZoneStoreFailed: HttpAnswer(503),
    err.NoRegistration: HttpAnswer(409),
    err.RegistrationRefused: HttpAnswer(422),
    # The API's own refusals (app.api.deps).
    AuthMissing: HttpAnswer(401),
    AuthInvalid: HttpAnswer(403),
    # Errors of the layers below that reach a route as they are.
    InvalidAuditInput: HttpAnswer(422, "invalid_input"),
    AuditError: HttpAnswer(503, "audit_unavailable", detail=(
        "the audit log could not store the record; the command was not acknowledged")),
    TrajectoryError: HttpAnswer(422, "invalid_trajectory"),
    BridgeError: HttpAnswer(409, "bridge_refused"),
}


def answer_for(exc_type: type[BaseException]) -> HttpAnswer | None:
    """The entry of the nearest class in ``exc_type``'s MRO, or None (an unexpected error)."""
    for cls in exc_type.__mro__:
        if issubclass(cls, MandibleError) and cls in HTTP_ANSWERS:
            return HTTP_ANSWERS[cls]
    return None


def _body(code: str, detail: Any, status: int, headers: dict[str, str] | None = None
          ) -> JSONResponse:
    return JSONResponse({"error": code, "detail": detail}, status_code=status, headers=headers)


def domain_error_response(exc: MandibleError) -> JSONResponse:
    """The answer to ``exc`` from :data:`HTTP_ANSWERS` (``exc``'s class must have an entry)."""
    answer = answer_for(type(exc))
    if answer is None:  # not ours to answer: the catch-all logs it and answers 500
        raise exc
    if answer.code is not None:
        code = answer.code
    else:
        assert isinstance(exc, ServiceError), f"{type(exc).__name__} needs a code in the table"
        code = exc.code
    if answer.detail is not None:
        log.error("%s (answered %d %s): %s", type(exc).__name__, answer.status, code, exc)
        detail = answer.detail
    else:
        detail = exc.message if isinstance(exc, ServiceError) else str(exc)
    headers = None
    if answer.retry_after_s is not None:
        headers = {"Retry-After": str(answer.retry_after_s)}
    elif answer.status == 401:
        headers = {"WWW-Authenticate": "Bearer"}
    return _body(code, detail, answer.status, headers)


def _describe(errors: list[dict[str, Any]]) -> str:
    parts = []
    for e in errors[:5]:
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body") or "body"
        parts.append(f"{loc}: {e.get('msg', 'invalid')}")
    more = f" (+{len(errors) - 5} more)" if len(errors) > 5 else ""
    return "; ".join(parts) + more


def register_error_handlers(app: FastAPI) -> None:
    """Install the handlers on ``app``: one for every class of :data:`HTTP_ANSWERS`."""

    async def domain_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, MandibleError)  # registered for HTTP_ANSWERS' classes only
        return domain_error_response(exc)

    for cls in HTTP_ANSWERS:
        app.add_exception_handler(cls, domain_error)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        refusal = command_auth_refusal(request)  # malformed JSON is caught before auth runs
        if refusal is not None:
            return domain_error_response(refusal)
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
                return domain_error_response(refusal)
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return _body(code, str(exc.detail), exc.status_code, getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return _body("internal_error", "internal error; it was logged on the server", 500)
