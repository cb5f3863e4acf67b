"""The motion service's refusals: every one derives from ServiceError (under app.errors.AppError).

A refusal has a stable ``code``, its name in the audit log (``refused`` records), on the
telemetry socket and in the API's error body. How the API answers each one is app.api.errors'
concern (its table), not the refusal's. The refusals that the planner also reports
(StartInCollision, GoalInCollision, NoPathFound) derive from the planner's classes of the same
failure, so the tree has one concept for each: ``except planner.StartInCollision`` catches the
service's too.
"""

from __future__ import annotations

import planner.errors as planner_errors
from app.errors import AppError


class ServiceError(AppError):
    """Root of the service's refusals.

    Attributes:
        code: Stable machine-readable code: the ``"error"`` of the audit record and of the
            API's JSON body.
    """

    code = "service_error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class InvalidGoal(ServiceError):
    """A goal outside the joint limits, or a pose the arm's planar motion cannot reach."""

    code = "invalid_goal"


class GoalUnreachable(ServiceError):
    """No IK branch reaches the pose (out of reach, joint limits, or needs J1/J4-J6 to move)."""

    code = "goal_unreachable"


class StartInCollision(ServiceError, planner_errors.StartInCollision):
    """The arm's current configuration already collides (with the requested margin)."""

    code = "start_in_collision"


class GoalInCollision(ServiceError, planner_errors.GoalInCollision):
    """The goal configuration collides with the other arms."""

    code = "goal_in_collision"


class NoPathFound(ServiceError, planner_errors.NoPath):
    """Start and goal are free but not connected at any margin of the ladder."""

    code = "no_path"


class VerificationFailed(ServiceError):
    """The planned trajectory collides in the 3D model: the plan is rejected."""

    code = "verification_failed"


class PlanNotFound(ServiceError):
    """No plan with that id."""

    code = "plan_not_found"


class PlanSuperseded(ServiceError):
    """The plan is not the latest one."""

    code = "plan_superseded"


class HashMismatch(ServiceError):
    """The hash the client echoed is not the plan's hash."""

    code = "hash_mismatch"


class NotApproved(ServiceError):
    """Execute of a plan that is not the approved one."""

    code = "not_approved"


class StalePlan(ServiceError):
    """The robot moved since planning: the plan's hash input no longer matches; re-plan."""

    code = "stale_plan"


class IllegalState(ServiceError):
    """The state machine refused the command (the message names the state and what is needed)."""

    code = "illegal_transition"


class BridgeRefused(ServiceError):
    """The robot bridge refused the command (busy, latched, trajectory rejected)."""

    code = "bridge_refused"


class LeaseNotFound(ServiceError):
    """A renewal for a lease id the service never issued (or forgot)."""

    code = "lease_not_found"


class LeaseEnded(ServiceError):
    """A renewal for a lease that expired or whose execution has ended."""

    code = "lease_ended"


class ZoneNotFound(ServiceError):
    """No keep-out zone with that id."""

    code = "zone_not_found"


class ZoneLimit(ServiceError):
    """Too many keep-out zones."""

    code = "zone_limit"


class FootprintUnavailable(ServiceError):
    """The plan exists but its search footprint is not kept (only the latest plans keep it,
    or the service records none)."""

    code = "footprint_unavailable"


class PlannerBusy(ServiceError):
    """Every planning worker is busy; the request is refused at once, never queued (retry)."""

    code = "planner_busy"


class ServiceBusy(ServiceError):
    """The front door could not hand the request to the service (it is not taking
    connections fast enough, or restarting); stop and e-stop are still served."""

    code = "service_busy"


class PlannerFailed(ServiceError):
    """A planning worker died or timed out (the plan was not made; nothing changed)."""

    code = "planner_failed"


class StopRequested(ServiceError):
    """An execute cancelled by a stop accepted after the plan's approval (nothing moved)."""

    code = "stop_requested"


class ControlUnavailable(ServiceError):
    """The control process is gone or not answering: nothing can be commanded."""

    code = "control_unavailable"


class LeaseForbidden(ServiceError):
    """A renewal by another identity than the one that started the execution."""

    code = "lease_not_yours"


class ZoneStoreFailed(ServiceError):
    """The zones file could not be written: the zone change did not take effect."""

    code = "zone_store_failed"


class NoRegistration(ServiceError):
    """An image-frame target before any fiducial registration was accepted."""

    code = "no_registration"


class RegistrationRefused(ServiceError):
    """A fiducial set the registration refuses (too few, collinear, error above the limits)."""

    code = "registration_refused"
