"""GET /state: the service state and all joints (open)."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.convert import robot_state_response
from app.api.deps import ServiceDep
from app.api.responses import RobotState

router = APIRouter(prefix="/state", tags=["state"])


@router.get("", response_model=RobotState)
def read_state(service: ServiceDep) -> RobotState:
    """State machine state, joint positions (m / rad) and velocities, plans."""
    return robot_state_response(service.state())
