"""The surgical team's confirmations during a procedure ("left end effector fixed to the left
bone segment"), recorded in the audit log (a command: the token, durable before the answer).

A confirmation moves nothing. It is the record that the team said a step was done, with who
said it, so that the log tells the whole procedure: motions and the hands-on steps between
them.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, Body
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import AuditDep, ClientDep

router = APIRouter(prefix="/procedure", tags=["procedure"])

# Printable text only: the record is shown to people (no control characters, no newlines).
_TEXT = r"^[^\x00-\x1f\x7f]+$"


class ConfirmationRequest(BaseModel):
    """One confirmation by the surgical team."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    procedure: Annotated[str, Field(min_length=1, max_length=64, pattern=_TEXT)]
    step: Annotated[int, Field(ge=1, le=999, description="1-based action number")]
    text: Annotated[str, Field(min_length=1, max_length=200, pattern=_TEXT)]


class ConfirmationRecord(BaseModel):
    """The audit record that holds the confirmation."""

    id: int
    timestamp: datetime
    client: str
    procedure: str
    step: int
    text: str


@router.post("/confirmations", response_model=ConfirmationRecord, status_code=201)
def confirm(body: Annotated[ConfirmationRequest, Body()], audit: AuditDep,
            client: ClientDep) -> ConfirmationRecord:
    """Record a confirmation (durable before this answer); it moves nothing."""
    rec = audit.append("confirmation", client=client, detail={
        "procedure": body.procedure, "step": body.step, "text": body.text})
    return ConfirmationRecord(id=rec.id, timestamp=datetime.fromisoformat(rec.timestamp),
                              client=rec.client, procedure=body.procedure, step=body.step,
                              text=body.text)
