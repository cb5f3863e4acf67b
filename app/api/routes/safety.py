"""Stop, e-stop and resets (commands; stop and e-stop are always accepted)."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import ClientDep, ServiceDep
from app.service.models import CommandResult

router = APIRouter(tags=["safety"])


@router.post("/stop", response_model=CommandResult)
def stop(service: ServiceDep, client: ClientDep) -> CommandResult:
    """Controlled stop: decelerate within the limits along the planned path."""
    return service.stop(client)


@router.post("/estop", response_model=CommandResult)
def estop(service: ServiceDep, client: ClientDep) -> CommandResult:
    """Emergency stop: halt every arm at once; latched until /estop/reset."""
    return service.estop(client)


@router.post("/estop/reset", response_model=CommandResult)
def reset_estop(service: ServiceDep, client: ClientDep) -> CommandResult:
    """Release the e-stop latch."""
    return service.reset_estop(client)


@router.post("/fault/reset", response_model=CommandResult)
def reset_fault(service: ServiceDep, client: ClientDep) -> CommandResult:
    """Clear a latched fault (refused while its cause persists)."""
    return service.reset_fault(client)
