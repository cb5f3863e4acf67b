"""Collects the routers under /api."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.routes import (
    bridge,
    control,
    lease,
    log,
    plans,
    procedure,
    safety,
    state,
    targets,
    telemetry,
    zones,
)

api_router = APIRouter()
api_router.include_router(state.router)
api_router.include_router(plans.router)
api_router.include_router(safety.stop_router)
api_router.include_router(safety.router)
api_router.include_router(lease.router)
api_router.include_router(log.router)
api_router.include_router(telemetry.router)
api_router.include_router(zones.router)
api_router.include_router(control.router)
api_router.include_router(targets.router)
api_router.include_router(bridge.router)
api_router.include_router(procedure.router)
