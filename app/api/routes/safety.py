"""Stop, e-stop and resets (commands; stop and e-stop are always accepted).

``stop_router`` holds stop and e-stop alone: the service serves it, and so does the front door
(app.gateway), where ``app.state.service`` is a FrontDoorDesk with the same ``act_*`` and
``record_*`` methods. ``router`` holds the resets (the service only).

Stop and e-stop are ``async`` routes with ``async`` dependencies: they run on the event loop
and never wait for a thread of the shared worker pool that plan requests and reads may hold.
The stop reaches the control process first, straight from the event loop (one small message
on the safety pipe, answered by a thread that does nothing else); the audit record and the
state change then run on the service's own safety threads, and the answer follows the record.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any, TypeVar

from fastapi import APIRouter, Request

from app.api.convert import command_response
from app.api.deps import ClientDep, ServiceDep
from app.api.responses import CommandResult

stop_router = APIRouter(tags=["safety"])
router = APIRouter(tags=["safety"])


_T = TypeVar("_T")


def _note(request: Request, stage: str, t0: float) -> None:
    """Note ``stage``'s duration since ``t0`` [perf_counter s] for the front door's
    Server-Timing header (a no-op where no middleware collects it)."""
    stages = getattr(request.state, "timing", None)
    if isinstance(stages, dict):
        stages[stage] = (time.perf_counter() - t0) * 1e3


async def on_safety_thread(request: Request, fn: Callable[..., _T], *args: Any) -> _T:
    """Run ``fn(*args)`` on the safety threads (not the shared worker pool) and await it;
    its time is noted as the stage ``rec``.

    Where the service object says ``records_on_loop`` (the front door's desk: its record is
    one write of a preallocated journal slot, bounded and needing no lock another process
    holds), ``fn`` runs right here on the event loop instead: two thread hand-overs fewer on
    the stop path, each of which waits for a core on a saturated machine.
    """
    t0 = time.perf_counter()
    try:
        if getattr(request.app.state.service, "records_on_loop", False):
            return fn(*args)
        pool = request.app.state.safety_pool
        return await asyncio.get_running_loop().run_in_executor(pool, fn, *args)
    finally:
        _note(request, "rec", t0)


@stop_router.post("/stop", response_model=CommandResult)
async def stop(request: Request, service: ServiceDep, client: ClientDep) -> CommandResult:
    """Controlled stop: decelerate within the limits along the planned path."""
    t0 = time.perf_counter()
    acted = service.act_stop()
    _note(request, "ctl", t0)
    return command_response(await on_safety_thread(request, service.record_stop, client,
                                                   acted))


@stop_router.post("/estop", response_model=CommandResult)
async def estop(request: Request, service: ServiceDep, client: ClientDep) -> CommandResult:
    """Emergency stop: halt every arm at once; latched until /estop/reset."""
    t0 = time.perf_counter()
    acted = service.act_estop()
    _note(request, "ctl", t0)
    return command_response(await on_safety_thread(request, service.record_estop, client,
                                                   acted))


@router.post("/estop/reset", response_model=CommandResult)
def reset_estop(service: ServiceDep, client: ClientDep) -> CommandResult:
    """Release the e-stop latch."""
    return command_response(service.reset_estop(client))


@router.post("/fault/reset", response_model=CommandResult)
def reset_fault(service: ServiceDep, client: ClientDep) -> CommandResult:
    """Clear a latched fault (refused while its cause persists)."""
    return command_response(service.reset_fault(client))


@router.post("/recovery/acknowledge", response_model=CommandResult)
def acknowledge_recovery(service: ServiceDep, client: ClientDep) -> CommandResult:
    """After an unclean end (RECOVERY): the operator checked the robot; plans are accepted
    again."""
    return command_response(service.acknowledge(client))
