"""POST /lease/{id}/renew: keep the operator-presence (dead-man) lease of an execution alive."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request

from app.api.convert import lease_response
from app.api.deps import CallerDep, ServiceDep
from app.api.responses import LeaseStatus
from app.api.routes.safety import on_safety_thread

router = APIRouter(prefix="/lease", tags=["lease"])

LeaseId = Annotated[str, Path(min_length=1, max_length=64, pattern="^[0-9a-f]+$")]


@router.post("/{lease_id}/renew", response_model=LeaseStatus)
async def renew_lease(request: Request, lease_id: LeaseId, service: ServiceDep,
                      caller: CallerDep) -> LeaseStatus:
    """Renew the lease execute returned (about every 200 ms), with the token that executed;
    unknown ids answer 404, another token 403, leases that expired or whose execution ended
    409. Served on the safety threads, like stop, so planning load cannot let it lapse."""
    return lease_response(await on_safety_thread(request, service.renew, lease_id, caller))
