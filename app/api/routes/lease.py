"""POST /lease/{id}/renew: keep the operator-presence (dead-man) lease of an execution alive."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from app.api.deps import ClientDep, ServiceDep
from app.service.models import LeaseStatus

router = APIRouter(prefix="/lease", tags=["lease"])

LeaseId = Annotated[str, Path(min_length=1, max_length=64, pattern="^[0-9a-f]+$")]


@router.post("/{lease_id}/renew", response_model=LeaseStatus)
def renew_lease(lease_id: LeaseId, service: ServiceDep, client: ClientDep) -> LeaseStatus:
    """Renew the lease execute returned (about every 200 ms); unknown ids answer 404, leases that
    expired or whose execution ended answer 409."""
    return service.renew(lease_id, client)
