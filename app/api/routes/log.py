"""GET /log: the audit log, newest first, paged by id (open)."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any

from fastapi import APIRouter, Query
from pydantic import BaseModel

from app.api.deps import AuditDep
from app.audit import MAX_PAGE

router = APIRouter(prefix="/log", tags=["log"])


class LogRecord(BaseModel):
    """One audit record."""

    id: int
    timestamp: str
    kind: str
    client: str
    arm: str | None
    plan_id: str | None
    plan_hash: str | None
    detail: dict[str, Any]


class LogPage(BaseModel):
    """A page of records; pass ``next_before_id`` as ``before_id`` for the next page."""

    records: list[LogRecord]
    next_before_id: int | None


@router.get("", response_model=LogPage)
def read_log(
    audit: AuditDep,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = 50,
    before_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
) -> LogPage:
    """Audit records, newest first."""
    rows = audit.page(limit=limit, before_id=before_id)
    records = [LogRecord(**dataclasses.asdict(r)) for r in rows]
    nxt = records[-1].id if len(records) == limit else None
    return LogPage(records=records, next_before_id=nxt)
