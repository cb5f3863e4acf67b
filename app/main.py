"""Assembles the FastAPI app: settings, lifespan (bridge, audit log, motion service), routers.

No routes and no logic here; see app/api/ and app/service/.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.routing import APIRoute

from app.api.errors import register_error_handlers
from app.api.limits import install_limits
from app.api.main import api_router
from app.audit import AuditLog
from app.bridge.base import RobotBridge
from app.bridge.sim import SimOptions, SimulatedBridge
from app.core.config import Settings, get_settings, resolve_token
from app.core.tokens import load_named_tokens
from app.service.motion import MotionService, ServiceOptions
from app.service.telemetry import TelemetryHub
from robot_description.parameters import ARM_NAMES, load_parameters
from robot_description.presets import preset_state

log = logging.getLogger(__name__)


def _unique_id(route: APIRoute) -> str:
    return f"{route.tags[0]}-{route.name}" if route.tags else route.name


def _make_bridge(settings: Settings, joint_state: dict[str, float]) -> RobotBridge:
    params = load_parameters()
    active = {j.name for a in ARM_NAMES for j in params.arm(a).joints if not j.passive}
    initial = {k: v for k, v in joint_state.items() if k in active}
    if settings.bridge == "canopen":
        # Imported here: python-can and canopen are only needed for the hardware bridge.
        from app.bridge.canopen import CanopenBridge, SimulatedDriveBus, load_config

        config = load_config(settings.bridge_config, params)
        drives = None
        if settings.can_interface == "virtual":
            # No hardware can be on an in-process virtual bus: start simulated drives there
            # (at the preset's joint positions), owned and stopped by the bridge.
            drives = SimulatedDriveBus(config, settings.can_channel, "virtual", initial)
        return CanopenBridge(config, settings.can_interface, settings.can_channel,
                             simulated_drives=drives)
    if settings.bridge != "sim":  # Settings validates the kind
        raise ValueError(f"unknown bridge kind {settings.bridge!r}; valid: 'sim', 'canopen'")
    return SimulatedBridge(params, SimOptions(initial_positions=initial))


def create_app(settings: Settings | None = None,
               service_options: ServiceOptions | None = None) -> FastAPI:
    """The app; resources are created in the lifespan, never at import time."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        token, generated = resolve_token(settings)
        if generated:
            print(f"mandible motion service: no token configured; generated bearer token: "
                  f"{token}", file=sys.stderr, flush=True)
        params = load_parameters()
        state = preset_state(params, settings.preset)
        passive = {j.name: state.get(j.name, 0.0)
                   for a in params.arms.values() for j in a.joints if j.passive}
        audit = AuditLog(settings.data_dir / "audit.sqlite3")
        bridge = _make_bridge(settings, state)
        bridge.connect()
        options = dataclasses.replace(service_options or ServiceOptions(),
                                      lease_timeout_s=settings.lease_timeout_s)
        service = MotionService(params, bridge, audit, passive, options)
        telemetry = TelemetryHub(bridge, service, settings.telemetry_hz)
        telemetry.start()
        app.state.token = token
        app.state.named_tokens = (load_named_tokens(settings.tokens_file)
                                  if settings.tokens_file is not None else {})
        app.state.audit = audit
        app.state.bridge = bridge
        app.state.service = service
        app.state.telemetry = telemetry
        log.info("motion service up: bridge=%s data_dir=%s", settings.bridge, settings.data_dir)
        try:
            yield
        finally:
            telemetry.close()
            service.close()
            bridge.close()
            audit.close()

    app = FastAPI(title=settings.title, lifespan=lifespan, generate_unique_id_function=_unique_id)
    app.dependency_overrides[get_settings] = lambda: settings
    register_error_handlers(app)
    install_limits(app, settings.max_body_bytes)
    app.include_router(api_router, prefix="/api")
    return app
