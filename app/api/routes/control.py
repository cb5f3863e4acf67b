"""GET /control: the control process as the service sees it (open, read-only).

Whether it is alive, its pid, the control loop's measured period, the stop count and the armed
lease, and the front door process (app.gateway) with its restarts: what an OR technician or a
benchmark needs to see that the safety core is healthy.
"""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict

from app.bridge.errors import BridgeError

router = APIRouter(tags=["control"])

_CONFIG = ConfigDict(frozen=True, extra="forbid")


class LoopTiming(BaseModel):
    """The control loop's tick intervals over its last (up to 4095) ticks [s]."""

    model_config = _CONFIG
    samples: int
    nominal_period_s: float
    median_period_s: float
    p99_period_s: float
    max_period_s: float
    rate_hz: float


class GcFigures(BaseModel):
    """One process's garbage-collector figures (app.core.gc_pauses): a pass stops every
    thread of its process, so the longest full pass bounds what a stop can wait for there."""

    model_config = _CONFIG
    frozen_objects: int
    passes: tuple[int, int, int]
    longest_pause_ms: tuple[float, float, float]
    total_pause_ms: float


class ProcessGc(BaseModel):
    """The collector figures of the processes on the stop path (None: not known yet)."""

    model_config = _CONFIG
    service: GcFigures
    control: GcFigures | None
    front_door: GcFigures | None


class ControlStatus(BaseModel):
    """The control process's health."""

    model_config = _CONFIG
    alive: bool
    mode: str
    pid: int | None
    lost_reason: str | None
    loop: LoopTiming | None
    stop_epoch: int
    lease_execution_id: int | None
    lease_expires_in_s: float | None
    lease_expired: bool
    published_age_s: float
    front_door_pid: int | None = None
    front_door_restarts: int = 0
    gc: ProcessGc | None = None


@router.get("/control", response_model=ControlStatus)
def control_status(request: Request) -> ControlStatus:
    """The control process: alive, pid, loop timing, stop count, armed lease."""
    control = request.app.state.control
    snap = control.snapshot()
    now = time.monotonic()
    loop = None
    try:
        st = control.loop_stats()
        loop = LoopTiming(samples=st.samples, nominal_period_s=control.control_period,
                          median_period_s=st.median_period, p99_period_s=st.p99_period,
                          max_period_s=st.max_period, rate_hz=st.rate_hz)
    except BridgeError:
        pass  # lost: alive is False and lost_reason says why
    gc = _gc(request, control)
    lost = control.lost
    door = getattr(request.app.state, "front_door", None)  # app.gateway.fronted
    return ControlStatus(
        alive=lost is None and snap.alive, mode=control.mode, pid=control.pid,
        lost_reason=lost.reason if lost else None, loop=loop, stop_epoch=snap.stop_epoch,
        lease_execution_id=snap.lease_exec or None,
        lease_expires_in_s=(snap.lease_deadline - now) if snap.lease_exec else None,
        lease_expired=snap.lease_expired, published_age_s=max(0.0, now - snap.heartbeat),
        front_door_pid=door.pid if door is not None and door.alive() else None,
        front_door_restarts=door.restarts if door is not None else 0, gc=gc)


def _gc(request: Request, control: Any) -> ProcessGc | None:
    """The collector figures of the service, the control process and the front door."""
    watch = getattr(request.app.state, "gc", None)
    if watch is None:
        return None
    try:
        ctl: GcFigures | None = GcFigures(**control.gc_report())
    except (BridgeError, TypeError, ValueError, AttributeError):
        ctl = None  # lost, or an in-process bridge without a control process
    door = getattr(request.app.state, "front_door_gc", None)
    return ProcessGc(service=GcFigures(**watch.report().as_dict()), control=ctl,
                     front_door=GcFigures(**door) if isinstance(door, dict) else None)
