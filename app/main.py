"""Assembles the FastAPI app: settings, lifespan (bridge, audit log, motion service), routers.

No routes and no logic here; see app/api/ and app/service/.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
from collections.abc import AsyncIterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager

import anyio.to_thread
import numpy as np
from fastapi import FastAPI
from fastapi.routing import APIRoute

from app.api import access
from app.api.errors import register_error_handlers
from app.api.limits import install_limits
from app.api.main import api_router
from app.audit import AuditLog
from app.control import BridgeSpec, ControlClient, ControlOptions
from app.core.config import Settings, get_settings, resolve_token
from app.core.gc_pauses import freeze_startup_heap, watch_gc_pauses
from app.core.tokens import load_named_tokens
from app.gateway.stop_journal import journal_path, read_entries
from app.recordings.recorder import Recorder
from app.service.motion import MotionService, ServiceOptions
from app.service.recovery import assess, record_service_start, record_service_stop
from app.service.targets import TargetBoard
from app.service.telemetry import TelemetryHub
from app.service.zone_store import ZoneStore, cross_check
from robot_description.kinematics import arm_forward_kinematics, tool_link
from robot_description.parameters import ARM_NAMES, RobotParams, load_parameters
from robot_description.presets import preset_state
from robot_description.zones import Zone

log = logging.getLogger(__name__)


def _unique_id(route: APIRoute) -> str:
    return f"{route.tags[0]}-{route.name}" if route.tags else route.name


def _raise_priority(nice: int) -> None:
    """Run the service (the HTTP side of the stop path) ahead of ordinary processes: browsers,
    other tools, load. The control process runs higher still (SCHED_FIFO), planning workers
    and the console lower (app.service.planning, app.console.process). Best effort: without
    root or CAP_SYS_NICE the priority stays as it is."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError:
        log.info("service priority left as it is (setpriority %d refused)", nice)


def _recorder(settings: Settings, params: RobotParams, control: ControlClient,
              passive: Mapping[str, float]) -> Recorder:
    """Every execution's MCAP recording, in ``<data dir>/recordings`` (app.recordings); the
    tool pose is the URDF FK of the executed joints with the passive joints as they are."""

    def tool_pose(arm: str, values: Mapping[str, float]) -> np.ndarray:
        mine = {k: v for k, v in {**passive, **values}.items() if k.startswith(f"{arm}_")}
        return arm_forward_kinematics(params, arm, mine)[tool_link(arm)]

    return Recorder(settings.data_dir / "recordings", tuple(control.joint_names),
                    control.snapshot, control.control_period, tool_pose)


def _bridge_spec(settings: Settings, joint_state: dict[str, float]) -> BridgeSpec:
    """The bridge the control process builds: its kind, channel and start positions."""
    active = set(active_joint_names())
    initial = {k: v for k, v in joint_state.items() if k in active}
    return BridgeSpec(kind=settings.bridge, initial_positions=initial,
                      can_interface=settings.can_interface, can_channel=settings.can_channel,
                      bridge_config=settings.bridge_config,
                      sim_following_error=(math.radians(settings.sim_following_error_deg),
                                           settings.sim_following_error_lift_mm / 1e3),
                      data_dir=settings.data_dir)


def _restore(audit: AuditLog, settings: Settings
             ) -> tuple[str | None, tuple[Zone, ...], ZoneStore]:
    """What the previous run left: why it ended uncleanly (None: cleanly), the keep-out zones
    and their store; records this run's start.

    Raises:
        ZoneStoreCorrupt: the zones file is unreadable (the service refuses to start rather
            than run without zones it was told to keep).
    """
    # Stops a front door journaled but did not copy before it died are part of the trail
    # the assessment reads (app.gateway.stop_journal).
    copied = audit.copy_journaled(read_entries(journal_path(settings.data_dir)))
    if copied:
        log.info("stop journal: %d record(s) present in the audit log", len(copied))
    finding = assess(audit)
    store = ZoneStore.in_data_dir(settings.data_dir)
    zones = store.load()
    reasons = [finding.reason] if finding else []
    mismatch = cross_check(zones, audit)
    if mismatch is not None:
        reasons.append(f"the keep-out zones on file disagree with the audit trail: "
                       f"{mismatch.reason}")
    record_service_start(audit, finding, detail={
        "bridge": settings.bridge, "zones_restored": [z.id for z in zones],
        **({"zones_mismatch": mismatch.reason} if mismatch else {})})
    return ("; ".join(reasons) or None), zones, store


def active_joint_names() -> tuple[str, ...]:
    """The 18 active joints in bridge order (left, middle, right; J1-J6)."""
    params = load_parameters()
    return tuple(j.name for a in ARM_NAMES for j in params.arm(a).joints if not j.passive)


def create_app(settings: Settings | None = None,
               service_options: ServiceOptions | None = None) -> FastAPI:
    """The app; resources are created in the lifespan, never at import time."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Threads of this process (reads, plan requests waiting on their workers) hand the
        # interpreter back to the event loop after at most this long, not CPython's 5 ms: a
        # stop's request needs the loop a dozen times between arrival and answer.
        sys.setswitchinterval(settings.switch_interval_s)
        _raise_priority(settings.service_nice)
        # Fewer threads running Python at once in this process: each one competes for the
        # interpreter with the event loop and the safety threads that serve the stop path.
        # Requests beyond the limit wait for a thread without running any Python.
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.worker_threads
        token, generated = resolve_token(settings)
        if generated:
            print(f"mandible motion service: no token configured; generated bearer token: "
                  f"{token}", file=sys.stderr, flush=True)
        params = load_parameters()
        state = preset_state(params, settings.preset)
        passive = {j.name: state.get(j.name, 0.0)
                   for a in params.arms.values() for j in a.joints if j.passive}
        audit = AuditLog(settings.data_dir / "audit.sqlite3")
        try:
            recovery, zones, zone_store = _restore(audit, settings)
        except Exception:
            audit.close()
            raise
        control = ControlClient(
            _bridge_spec(settings, state), active_joint_names(),
            ControlOptions(audit_path=settings.data_dir / "audit.sqlite3",
                           service_timeout_s=settings.service_heartbeat_timeout_s),
            mode=settings.control_mode)
        try:
            control.connect()
        except Exception:
            audit.close()
            raise
        options = dataclasses.replace(service_options or ServiceOptions(),
                                      lease_timeout_s=settings.lease_timeout_s,
                                      plan_workers=settings.plan_workers,
                                      calibration_margin_m=settings.calibration_margin_mm / 1e3)
        service = MotionService(params, control, audit, passive, options,
                                recovery=recovery, zone_store=zone_store, zones=zones,
                                recorder=_recorder(settings, params, control, passive))
        telemetry = TelemetryHub(control, service, settings.telemetry_hz,
                                 max_clients=settings.max_telemetry_clients,
                                 frame_budget_hz=settings.telemetry_frame_budget_hz)
        telemetry.start()
        app.state.safety_pool = ThreadPoolExecutor(max_workers=2,
                                                   thread_name_prefix="safety")
        app.state.token = token
        app.state.named_tokens = (load_named_tokens(settings.tokens_file)
                                  if settings.tokens_file is not None else {})
        app.state.audit = audit
        app.state.bridge = control  # the robot as the service sees it (a RobotBridge)
        app.state.control = control
        app.state.service = service
        app.state.telemetry = telemetry
        app.state.targets = TargetBoard(audit, tuple(ARM_NAMES))
        log.info("motion service up: bridge=%s data_dir=%s", settings.bridge, settings.data_dir)
        # Start-up is done: what it made lives as long as the process, and no collector pass
        # (which stops this process's event loop and safety threads) walks it from now on.
        app.state.gc = watch_gc_pauses()
        freeze_startup_heap()
        try:
            yield
        finally:
            telemetry.close()
            service.close()
            control.close()
            app.state.safety_pool.shutdown(wait=False)
            record_service_stop(audit)  # the last record of a clean end
            audit.close()

    app = FastAPI(title=settings.title, lifespan=lifespan, generate_unique_id_function=_unique_id)
    # On app.state, not as a dependency override: FastAPI re-analyses every dependency of
    # every request while any override is set (a cost the stop path paid under load).
    app.state.settings = settings
    register_error_handlers(app)
    install_limits(app, settings.max_body_bytes)
    access.install(app, settings)  # outermost: Host and Origin before anything else
    app.include_router(api_router, prefix="/api")
    return app
