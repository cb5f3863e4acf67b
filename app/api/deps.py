"""FastAPI dependencies as Annotated aliases: settings, the motion service, the audit log, auth."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from app.audit import AuditLog
from app.core.config import Settings, get_settings
from app.service.errors import ServiceError
from app.service.motion import MotionService, client_name

SettingsDep = Annotated[Settings, Depends(get_settings)]


class AuthMissing(ServiceError):
    """No bearer token on a command endpoint."""

    code = "unauthorized"
    status = 401


class AuthInvalid(ServiceError):
    """A bearer token that is not the service's."""

    code = "forbidden"
    status = 403


def get_service(request: Request) -> MotionService:
    """The MotionService created by the lifespan."""
    return request.app.state.service


def get_audit(request: Request) -> AuditLog:
    """The AuditLog created by the lifespan."""
    return request.app.state.audit


_bearer = HTTPBearer(auto_error=False, description="the service token (printed at start-up "
                     "when none is configured)")


def require_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> str:
    """Check the bearer token; returns the client name for the audit log.

    The name is the ``X-Client`` header when given (e.g. "console-1"), else the peer address.
    """
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise AuthMissing("this command needs 'Authorization: Bearer <token>'")
    token: str = request.app.state.token
    if not secrets.compare_digest(credentials.credentials.encode(), token.encode()):
        raise AuthInvalid("the bearer token is not valid")
    host = request.client.host if request.client else None
    return client_name(request.headers.get("x-client"), host)


ServiceDep = Annotated[MotionService, Depends(get_service)]
AuditDep = Annotated[AuditLog, Depends(get_audit)]
ClientDep = Annotated[str, Depends(require_token)]
