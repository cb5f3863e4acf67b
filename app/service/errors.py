"""Errors of the motion service; app/api/errors.py maps each ``code`` to one HTTP status."""

from __future__ import annotations


class ServiceError(Exception):
    """Root of the service's refusals.

    Attributes:
        code: Stable machine-readable code, the ``"error"`` field of the JSON body.
        status: HTTP status the API answers with.
    """

    code = "service_error"
    status = 409

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class InvalidGoal(ServiceError):
    """A goal outside the joint limits, or a pose the arm's planar motion cannot reach."""

    code = "invalid_goal"
    status = 422


class GoalUnreachable(ServiceError):
    """No IK branch reaches the pose (out of reach, joint limits, or needs J1/J4-J6 to move)."""

    code = "goal_unreachable"
    status = 422


class StartInCollision(ServiceError):
    """The arm's current configuration already collides (with the requested margin)."""

    code = "start_in_collision"
    status = 409


class GoalInCollision(ServiceError):
    """The goal configuration collides with the other arms."""

    code = "goal_in_collision"
    status = 409


class NoPathFound(ServiceError):
    """Start and goal are free but not connected at any margin of the ladder."""

    code = "no_path"
    status = 409


class VerificationFailed(ServiceError):
    """The planned trajectory collides in the 3D model: the plan is rejected."""

    code = "verification_failed"
    status = 409


class PlanNotFound(ServiceError):
    """No plan with that id."""

    code = "plan_not_found"
    status = 404


class PlanSuperseded(ServiceError):
    """The plan is not the latest one."""

    code = "plan_superseded"
    status = 409


class HashMismatch(ServiceError):
    """The hash the client echoed is not the plan's hash."""

    code = "hash_mismatch"
    status = 409


class NotApproved(ServiceError):
    """Execute of a plan that is not the approved one."""

    code = "not_approved"
    status = 409


class StalePlan(ServiceError):
    """The robot moved since planning: the plan's hash input no longer matches; re-plan."""

    code = "stale_plan"
    status = 409


class IllegalState(ServiceError):
    """The state machine refused the command (the message names the state and what is needed)."""

    code = "illegal_transition"
    status = 409


class BridgeRefused(ServiceError):
    """The robot bridge refused the command (busy, latched, trajectory rejected)."""

    code = "bridge_refused"
    status = 409


class LeaseNotFound(ServiceError):
    """A renewal for a lease id the service never issued (or forgot)."""

    code = "lease_not_found"
    status = 404


class LeaseEnded(ServiceError):
    """A renewal for a lease that expired or whose execution has ended."""

    code = "lease_ended"
    status = 409


class ZoneNotFound(ServiceError):
    """No keep-out zone with that id."""

    code = "zone_not_found"
    status = 404


class ZoneLimit(ServiceError):
    """Too many keep-out zones."""

    code = "zone_limit"
    status = 409


class PlannerBusy(ServiceError):
    """Every planning worker is busy; the request is refused at once (503, Retry-After)."""

    code = "planner_busy"
    status = 503
    retry_after_s = 1


class ServiceBusy(ServiceError):
    """The front door could not hand the request to the service (it is not taking
    connections fast enough, or restarting); stop and e-stop are still served (503)."""

    code = "service_busy"
    status = 503
    retry_after_s = 1


class PlannerFailed(ServiceError):
    """A planning worker died or timed out (the plan was not made; nothing changed)."""

    code = "planner_failed"
    status = 503
    retry_after_s = 1


class StopRequested(ServiceError):
    """An execute cancelled by a stop accepted after the plan's approval (nothing moved)."""

    code = "stop_requested"
    status = 409


class ControlUnavailable(ServiceError):
    """The control process is gone or not answering: nothing can be commanded."""

    code = "control_unavailable"
    status = 503



class LeaseForbidden(ServiceError):
    """A renewal by another identity than the one that started the execution."""

    code = "lease_not_yours"
    status = 403


class ZoneStoreFailed(ServiceError):
    """The zones file could not be written: the zone change did not take effect."""

    code = "zone_store_failed"
    status = 503


class NoRegistration(ServiceError):
    """An image-frame target before any fiducial registration was accepted."""

    code = "no_registration"
    status = 409


class RegistrationRefused(ServiceError):
    """A fiducial set the registration refuses (too few, collinear, error above the limits)."""

    code = "registration_refused"
    status = 422
