"""Plans: create (command), read (open), approve and execute (commands)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, BackgroundTasks, Path, Query
from starlette.concurrency import run_in_threadpool

from app.api.convert import (
    execution_response,
    plan_response,
    plan_status_response,
    search_response,
    trajectory_response,
)
from app.api.deps import CallerDep, ClientDep, ServiceDep
from app.api.responses import (
    ExecutionStarted,
    Plan,
    PlanSearchFootprint,
    PlanStatus,
    PlanTrajectory,
)
from app.api.schemas import ApproveRequest, PlanRequest
from app.service.motion import MotionService

router = APIRouter(prefix="/plans", tags=["plans"])

PlanId = Annotated[str, Path(min_length=1, max_length=64, pattern="^[0-9a-f]+$")]


@router.post("", response_model=Plan, status_code=201)
async def create_plan(body: PlanRequest, service: ServiceDep, client: ClientDep) -> Plan:
    """Plan, time-parameterise and 3D-verify a motion; the plan must then be approved. Plans
    run on worker processes; when all are busy the answer is 503 with Retry-After at once."""
    service.check_planner_free()  # 503 at once, on the event loop, without taking a thread
    plan = await run_in_threadpool(service.plan, body.arm, body.goal, body.velocity_scale,
                                   body.clearance_mm, client, body.elbow)
    return plan_response(plan)


@router.get("/{plan_id}", response_model=PlanStatus)
def read_plan(plan_id: PlanId, service: ServiceDep) -> PlanStatus:
    """A plan and whether it is the latest for its arm and approved."""
    return plan_status_response(service.get_plan(plan_id))


@router.get("/{plan_id}/trajectory", response_model=PlanTrajectory)
def read_trajectory(plan_id: PlanId, service: ServiceDep,
                    max_samples: Annotated[int, Query(ge=2, le=5000)] = 500) -> PlanTrajectory:
    """A plan's sampled joint trajectory (for the console's joint plot and path preview)."""
    return trajectory_response(service.trajectory(plan_id, max_samples))


@router.get("/{plan_id}/search", response_model=PlanSearchFootprint)
def read_search(plan_id: PlanId, service: ServiceDep) -> PlanSearchFootprint:
    """Where the planner's search went for a plan: the cells it expanded and the corridor it
    used (for the console's map). 409 footprint_unavailable when the plan's footprint is no
    longer kept (only the latest plans keep theirs)."""
    return search_response(service.search_footprint(plan_id))


@router.post("/{plan_id}/approve", response_model=PlanStatus)
def approve_plan(plan_id: PlanId, body: ApproveRequest, service: ServiceDep,
                 client: ClientDep) -> PlanStatus:
    """Approve the latest verified plan; the body echoes the plan's hash."""
    return plan_status_response(service.approve(plan_id, body.hash, client))


@router.post("/{plan_id}/execute", response_model=ExecutionStarted, status_code=202)
def execute_plan(plan_id: PlanId, service: ServiceDep, caller: CallerDep,
                 after: BackgroundTasks) -> ExecutionStarted:
    """Start the approved plan (refused when stale, busy or e-stopped, or when a stop came
    after the approval); only the same token can renew its lease, whose clock restarts once
    this answer has been sent (background tasks run after the response)."""
    started = service.execute(plan_id, caller)
    after.add_task(_start_lease_clock, service, started.lease_id)
    return execution_response(started)


async def _start_lease_clock(service: MotionService, lease_id: str) -> None:
    # On the event loop, not the shared worker pool: a saturated pool would delay the
    # restart to a moment unrelated to the answer. One message on the safety pipe.
    service.start_lease_clock(lease_id)
