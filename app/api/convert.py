"""From the service's SI results (app.service.results) to the HTTP response models
(app.api.responses): the one place where metres become millimetres and radians degrees.

Measured and computed values convert exactly as ``x * 1e3`` and ``math.degrees(x)``
(app.core.units); figures that were chosen in millimetres or degrees (the clearance margins,
the planner's grid resolution) come back to that figure (``chosen_mm`` / ``chosen_deg``).
Joint values convert by the joint's kind: the lift J1 stays in m (m/s), the revolute joints
go to deg (deg/s).
"""

from __future__ import annotations

import base64
import math

import numpy as np

from app.api.responses import (
    Candidate,
    CommandResult,
    ExecutionStarted,
    LeaseStatus,
    Plan,
    PlannerStats,
    PlanSearchFootprint,
    PlanStatus,
    PlanTrajectory,
    RobotState,
    TrajectorySummary,
    Verification,
)
from app.core.units import chosen_deg, chosen_mm, deg, mm
from app.service.envelope import Envelope
from app.service.results import (
    CommandOutcome,
    JointKind,
    LeaseRenewal,
    MotionPlan,
    PlannerAttempt,
    PlannerReport,
    PlanSearch,
    PlanStanding,
    RobotSnapshot,
    StartedExecution,
    TrajectoryProfile,
    TrajectorySamples,
    VerificationResult,
)


def _joint_display(kind: JointKind, value: float) -> float:
    """A joint value [m or rad, or per second] in the API's unit: m for the lift, deg else."""
    return float(value) if kind == "prismatic" else math.degrees(float(value))


def _joint_unit(kind: JointKind) -> str:
    return "m" if kind == "prismatic" else "deg"


def envelope_mm(env: Envelope) -> dict[str, float]:
    """A tracking envelope [m] as the API shows it: its parts and total in mm."""
    return {"tracking_mm": mm(env.tracking), "holding_mm": mm(env.holding),
            "stopping_mm": mm(env.stopping), "calibration_mm": mm(env.calibration),
            "total_mm": mm(env.total)}


def trajectory_summary(profile: TrajectoryProfile) -> TrajectorySummary:
    """A plan's trajectory summary (peak speeds and limits in deg/s, m/s for the lift)."""
    joints = tuple(zip(profile.joint_names, profile.joint_kinds, strict=True))
    return TrajectorySummary(
        duration_s=profile.duration_s, velocity_scale=profile.velocity_scale,
        dt_s=profile.dt_s, n_samples=profile.n_samples, joint_names=profile.joint_names,
        waypoint_times_s=profile.waypoint_times_s,
        peak_speeds={name: _joint_display(kind, v)
                     for (name, kind), v in zip(joints, profile.peak_speeds, strict=True)},
        speed_limits={name: _joint_display(kind, v)
                      for (name, kind), v in zip(joints, profile.speed_limits, strict=True)},
        rest_to_rest_duration_s=profile.rest_to_rest_s or profile.duration_s,
        blend_deviation_mm=profile.blend_deviation_m * 1e3)


def verification(result: VerificationResult) -> Verification:
    """The 3D check, in mm and deg."""
    return Verification(
        passed=result.passed, certified=result.certified, n_samples=result.n_samples,
        step_deg=deg(result.max_step_rad),
        min_cross_arm_clearance_mm=mm(result.min_cross_arm_clearance_m),
        min_distance_mm=mm(result.min_distance_m), closest_pair=result.closest_pair,
        cross_arm_pair=result.cross_arm_pair)


def candidate(attempt: PlannerAttempt) -> Candidate:
    """One planner call, in mm and deg."""
    return Candidate(branch=attempt.branch, clearance_mm=chosen_mm(attempt.clearance_m),
                     status=attempt.status, length_deg=deg(attempt.length_rad),
                     wrist=attempt.wrist)


def planner_stats(report: PlannerReport) -> PlannerStats:
    """The planner's report, in deg and ms."""
    return PlannerStats(
        message=report.message, expanded=report.expanded, length_deg=deg(report.length_rad),
        resolution_deg=chosen_deg(report.resolution_rad), map_ms=report.map_s * 1e3,
        search_ms=report.search_s * 1e3, shortcut_ms=report.shortcut_s * 1e3,
        total_ms=report.total_s * 1e3,
        candidates=tuple(candidate(a) for a in report.attempts))


def plan_response(plan: MotionPlan) -> Plan:
    """A plan as POST /api/plans answers it."""
    return Plan(
        id=plan.id, hash=plan.hash, arm=plan.arm,
        created_at=plan.created_at.isoformat(timespec="milliseconds"),
        goal_deg=(deg(plan.goal_rad[0]), deg(plan.goal_rad[1])),
        branch=plan.branch,
        wrist=plan.wrist,
        path_deg=tuple((deg(a), deg(b)) for a, b in plan.path_rad),
        goal_joints={n: float(v) for n, v in plan.goal_joints.items()},
        joint_names=plan.joint_names,
        joint_path=(() if plan.joint_path is None
                    else tuple(tuple(float(x) for x in row) for row in plan.joint_path)),
        clearance_margin_mm=chosen_mm(plan.clearance_margin_m),
        trajectory=trajectory_summary(plan.trajectory),
        verification=verification(plan.verification),
        planner=planner_stats(plan.planner),
        planning_ms=plan.planning_time_s * 1e3,
        envelope=envelope_mm(plan.envelope))


def plan_status_response(standing: PlanStanding) -> PlanStatus:
    """A plan with its standing (GET /api/plans/{id}, approve)."""
    return PlanStatus(plan=plan_response(standing.plan),
                      latest_for_arm=standing.latest_for_arm, approved=standing.approved)


def _cells(cells: np.ndarray) -> tuple[tuple[int, int], ...]:
    """(K, 2) cell indices as pairs of ints."""
    return tuple((int(i), int(j)) for i, j in cells)


def search_response(search: PlanSearch) -> PlanSearchFootprint:
    """GET /api/plans/{id}/search: the grid in deg, the expanded cells as base64 packed bits
    (app.api.responses.FootprintEncoding), the corridor as cell indices."""
    fp = search.footprint
    n1, n2 = fp.shape
    r = fp.resolution
    return PlanSearchFootprint(
        plan_id=search.plan_id, arm=search.arm,
        clearance_mm=chosen_mm(search.clearance_margin_m), resolution_deg=chosen_deg(r),
        theta1_range_deg=(deg(fp.lo[0]), deg(fp.lo[0] + n1 * r)),
        theta2_range_deg=(deg(fp.lo[1]), deg(fp.lo[1] + n2 * r)),
        shape=(n1, n2), expanded=base64.b64encode(fp.expanded_bits).decode("ascii"),
        expanded_count=fp.expanded_count, expanded_total=search.expanded_total,
        path_cells=_cells(fp.path_cells), path_count=len(fp.path_cells),
        polyline_cells=_cells(fp.polyline_cells), polyline_count=len(fp.polyline_cells))


def trajectory_response(samples: TrajectorySamples) -> PlanTrajectory:
    """A plan's sampled trajectory: columns in deg, the lift in m."""
    cols = np.array(samples.positions, dtype=float)
    for c, kind in enumerate(samples.joint_kinds):
        if kind != "prismatic":
            cols[:, c] = np.degrees(cols[:, c])
    return PlanTrajectory(
        plan_id=samples.plan_id, joint_names=samples.joint_names,
        units=tuple(_joint_unit(kind) for kind in samples.joint_kinds),
        times_s=tuple(float(t) for t in samples.times_s),
        positions=tuple(tuple(float(v) for v in row) for row in cols))


def robot_state_response(snap: RobotSnapshot) -> RobotState:
    """GET /api/state: the joints stay SI (m / rad), the envelopes go to mm."""
    return RobotState(
        state=snap.state, reason=snap.reason, last_event=snap.last_event,
        positions=dict(snap.positions), velocities=dict(snap.velocities), moving=snap.moving,
        estop_latched=snap.estop_latched, fault=snap.fault,
        latest_plans=dict(snap.latest_plans), approved_plan=snap.approved_plan,
        executing_plan=snap.executing_plan, passive=dict(snap.passive),
        envelope_mm={arm: envelope_mm(env) for arm, env in snap.envelopes.items()},
        recovery=snap.recovery)


def execution_response(started: StartedExecution) -> ExecutionStarted:
    """The answer of execute."""
    return ExecutionStarted(
        plan_id=started.plan_id, execution_id=started.execution_id, state=started.state,
        duration_s=started.duration_s, lease_id=started.lease_id,
        lease_timeout_s=started.lease_timeout_s,
        lease_renew_interval_s=started.lease_renew_interval_s)


def lease_response(renewal: LeaseRenewal) -> LeaseStatus:
    """The answer of a lease renewal (HTTP and the telemetry WebSocket)."""
    return LeaseStatus(lease_id=renewal.lease_id, plan_id=renewal.plan_id,
                       execution_id=renewal.execution_id, timeout_s=renewal.timeout_s,
                       expires_in_s=renewal.expires_in_s, renewals=renewal.renewals)


def command_response(outcome: CommandOutcome) -> CommandResult:
    """The answer of stop, e-stop, the resets and the recovery acknowledgement."""
    return CommandResult(state=outcome.state, detail=outcome.detail)
