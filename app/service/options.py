"""ServiceOptions: the motion service's tunables (planning, verification, leases)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ServiceOptions:
    """Options of the motion service.

    Attributes:
        clearance_ladder_mm: Margins tried in order when a request gives none [mm]; the first
            (largest) at which a path exists wins.
        resolution_deg: Planner grid resolution [deg].
        verify_step_rad: Largest joint step between two 3D-verification samples [rad]; the
            certified check (robot_description.path_check) takes smaller steps near obstacles.
        verify_min_distance_m: Below this distance to anything the moving links can hit [m]
            a path is not certified (the adaptive steps would shrink towards zero).
        verify_min_tol_m: The reported minimum distances are refined to within this of their
            certified lower bounds [m].
        state_tolerance: Largest change of any joint [m or rad] between planning and
            approve/execute before the plan counts as stale.
        held_tolerance: How close an IK solution's J1/J4-J6 must be to the current values to
            count as held [m or rad] (snapped to them; farther ones move along the path).
        dt: Trajectory sampling step [s].
        max_plans: Plans kept for GET /plans/{id} (oldest dropped first).
        search_footprints: Plans whose search footprint (the cells the planner's search
            expanded and the corridor it used) is kept for GET /plans/{id}/search: the latest
            ones, up to this many; 0: none is recorded (the planner then keeps nothing of it).
        lease_timeout_s: Operator-presence lease timeout [s] (no renewal for this long: stop).
        lease_check_hz: Rate of the lease watchdog [Hz], >= 20.
        plan_workers: Planning worker processes (0: plan in the calling thread, for tools).
        calibration_margin_m: Robot and registration error allowed for in every plan's
            tracking envelope [m] (app.service.envelope).
        envelope_velocity_scale: The speed at which GET /api/state reports each arm's
            envelope (a plan reports its own, at its speed).
        blend_share: Share of a plan's slack (its certified clearance above its tracking
            envelope) that corner blends may use (app.motion.blending), in [0, 1]; 0: the
            motion stops at every waypoint. Half by default: the proof needs none of it kept,
            the other half is kept against what the model does not know.
    """

    clearance_ladder_mm: tuple[float, ...] = (20.0, 10.0, 5.0, 2.0, 0.0)
    resolution_deg: float = 1.0
    verify_step_rad: float = 0.05
    verify_min_distance_m: float = 5e-5
    verify_min_tol_m: float = 5e-4
    state_tolerance: float = 1e-4
    held_tolerance: float = 1e-4
    dt: float = 0.01
    max_plans: int = 200
    search_footprints: int = 20
    lease_timeout_s: float = 0.6
    lease_check_hz: float = 50.0
    plan_workers: int = 2
    calibration_margin_m: float = 0.002
    envelope_velocity_scale: float = 0.25
    blend_share: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lease_timeout_s) and self.lease_timeout_s > 0):
            raise ValueError(f"lease_timeout_s must be finite and > 0, got {self.lease_timeout_s}")
        if not (math.isfinite(self.lease_check_hz) and self.lease_check_hz >= 20):
            raise ValueError(f"lease_check_hz must be >= 20 Hz, got {self.lease_check_hz}")
        if self.search_footprints < 0:
            raise ValueError(f"search_footprints must be >= 0, got {self.search_footprints}")
        if not (math.isfinite(self.blend_share) and 0.0 <= self.blend_share <= 1.0):
            raise ValueError(f"blend_share must be in [0, 1], got {self.blend_share}")
        for name in ("verify_step_rad", "verify_min_distance_m", "verify_min_tol_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):  # else every plan would fail in _verify
                raise ValueError(f"{name} must be finite and > 0, got {v}")
