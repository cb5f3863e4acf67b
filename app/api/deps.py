"""FastAPI dependencies as Annotated aliases: settings, the motion service, the audit log, auth."""

from __future__ import annotations

import hashlib
import secrets
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.security.utils import get_authorization_scheme_param
from starlette.requests import HTTPConnection

from app.audit import AuditLog
from app.core.config import Settings
from app.service.errors import ServiceError
from app.service.motion import Caller, MotionService, client_name


async def get_app_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_app_settings)]


class AuthMissing(ServiceError):
    """No bearer token on a command endpoint."""

    code = "unauthorized"


class AuthInvalid(ServiceError):
    """A bearer token that is not the service's."""

    code = "forbidden"


async def get_service(request: Request) -> MotionService:
    """The MotionService created by the lifespan."""
    return request.app.state.service


async def get_audit(request: Request) -> AuditLog:
    """The AuditLog created by the lifespan."""
    return request.app.state.audit


_bearer = HTTPBearer(auto_error=False, description="the service token (printed at start-up "
                     "when none is configured)")


def token_identity(token: str) -> str:
    """The identity a bearer token stands for (its leases are renewable by it alone): a
    digest, so the token itself is never kept beside the lease."""
    return hashlib.sha256(b"mandible-lease\0" + token.encode()).hexdigest()[:32]


def caller_from(request: HTTPConnection, scheme: str | None, token: str | None) -> Caller:
    """The Caller of a request (or of a WebSocket handshake) with these credentials.

    Raises:
        AuthMissing, AuthInvalid: no valid bearer token.
    """
    refusal = _token_refusal(request, scheme, token)
    if refusal is not None:
        raise refusal
    assert token is not None
    host = request.client.host if request.client else None
    label = client_name(request.headers.get("x-client"), host)
    owner = _token_owner(request, token)
    if owner is None:  # the service's main token: the label names the client
        name = label
    else:  # a named token: its name is the identity; the label only says from where
        name = owner if request.headers.get("x-client") is None else f"{owner}/{label}"
    return Caller(name, token_identity(token))


# async: FastAPI runs a sync dependency in its worker-thread pool, and the stop path must not
# wait for a free thread (app/api/routes/safety.py).
async def require_caller(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Caller:
    """Check the bearer token; the caller (audit name and lease identity)."""
    return caller_from(request, credentials.scheme if credentials else None,
                       credentials.credentials if credentials else None)


async def require_token(caller: Annotated[Caller, Depends(require_caller)]) -> str:
    """Check the bearer token; returns the client name for the audit log.

    The name is the ``X-Client`` header when given (e.g. "console-1"), else the peer address;
    with a named token, the token's owner.
    """
    return caller.name


def _token_owner(request: HTTPConnection, token: str) -> str | None:
    """The name of a named token (app.core.tokens), or None for the main token."""
    named: dict[str, str] = getattr(request.app.state, "named_tokens", {})
    owner = None
    for candidate, name in named.items():  # compare with every one: no early-exit timing
        if secrets.compare_digest(token.encode(), candidate.encode()):
            owner = name
    return owner


def _token_refusal(request: HTTPConnection, scheme: str | None, token: str | None
                   ) -> ServiceError | None:
    """AuthMissing / AuthInvalid for a request without a valid bearer token, else None."""
    if not token or (scheme or "").lower() != "bearer":
        return AuthMissing("this command needs 'Authorization: Bearer <token>'")
    expected: str = request.app.state.token
    if secrets.compare_digest(token.encode(), expected.encode()):
        return None
    if _token_owner(request, token) is not None:
        return None
    return AuthInvalid("the bearer token is not valid")


COMMAND_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
"""Methods of the command endpoints: every one needs the token (reads are open)."""


def command_auth_refusal(request: Request) -> ServiceError | None:
    """For a command request whose body or parameters could not even be parsed (FastAPI
    answers those before the route's dependencies run): the auth refusal, if any.

    Without this, an unauthenticated client would get 400/422 instead of 401/403 and could
    append "refused" records to the audit log.
    """
    if request.method not in COMMAND_METHODS:
        return None
    scheme, token = get_authorization_scheme_param(request.headers.get("authorization"))
    return _token_refusal(request, scheme, token)


ServiceDep = Annotated[MotionService, Depends(get_service)]
AuditDep = Annotated[AuditLog, Depends(get_audit)]
ClientDep = Annotated[str, Depends(require_token)]
CallerDep = Annotated[Caller, Depends(require_caller)]
