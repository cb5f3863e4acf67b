"""What the motion service returns: frozen dataclasses in SI units (m, rad, s).

The service (app.service.motion, app.service.planning, app.service.plan_store) builds, holds
and returns these; the HTTP API turns them into its response models, in degrees and
millimetres, in one place (app.api.convert). Names carry their unit where it is not obvious
(``_rad``, ``_m``, ``_s``); arrays are numpy, read-only, with the shapes given.

Joint values follow the joint's kind: metres (m/s) for the prismatic lift J1, radians (rad/s)
for the revolute joints (``joint_kinds`` says which).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from typing import Literal

import numpy as np

from app.service.envelope import Envelope
from planner.footprint import SearchFootprint

JointKind = Literal["prismatic", "revolute"]


def _readonly(values: object, ndim: int) -> np.ndarray:
    """A read-only float copy of ``values`` with ``ndim`` dimensions."""
    arr = np.array(values, dtype=float)
    if arr.ndim != ndim:
        raise ValueError(f"expected a {ndim}-D array, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class TrajectoryProfile:
    """The time-parameterised trajectory of a plan, summarised (ruckig, jerk-limited, at rest at
    every waypoint).

    Attributes:
        duration_s: Total time [s].
        velocity_scale: Fraction of the joint limits, in [0.01, 1].
        dt_s: Sampling step [s].
        n_samples: Samples of the executed trajectory.
        joint_names: The arm's active joints, in chain order.
        joint_kinds: Per joint: ``"prismatic"`` (the lift) or ``"revolute"``.
        waypoint_times_s: When each path waypoint is reached [s], one per row of the path.
        peak_speeds: Per joint, aligned with ``joint_names``: the largest speed reached
            [m/s or rad/s].
        speed_limits: Per joint: the scaled speed limits [m/s or rad/s].
        rest_to_rest_s: The duration of the same path stopping at every waypoint [s] (equal
            to ``duration_s`` when no corner is blended).
        blend_deviation_m: The largest bound, over the blended corners, on how much nearer
            the motion comes to anything than at the corner [m] (0: none blended).
    """

    duration_s: float
    velocity_scale: float
    dt_s: float
    n_samples: int
    joint_names: tuple[str, ...]
    joint_kinds: tuple[JointKind, ...]
    waypoint_times_s: tuple[float, ...]
    peak_speeds: tuple[float, ...]
    speed_limits: tuple[float, ...]
    rest_to_rest_s: float = 0.0
    blend_deviation_m: float = 0.0


@dataclass(frozen=True)
class VerificationResult:
    """The certified 3D check of a plan's path (robot_description.path_check, every link of
    every arm, and the keep-out zones).

    Attributes:
        passed: The path passed.
        certified: The continuous motion was proven collision-free, not only the samples.
        n_samples: Samples the check took.
        max_step_rad: The largest joint step allowed between two samples [rad].
        min_cross_arm_clearance_m: The smallest distance to the other arms [m].
        min_distance_m: The smallest distance to anything checked [m].
        closest_pair: The two links (or link and zone) at ``min_distance_m``.
        cross_arm_pair: The two links (of different arms) at ``min_cross_arm_clearance_m``
            (("", "") when no other arm was checked).
    """

    passed: bool
    certified: bool
    n_samples: int
    max_step_rad: float
    min_cross_arm_clearance_m: float
    min_distance_m: float
    closest_pair: tuple[str, str]
    cross_arm_pair: tuple[str, str] = ("", "")


@dataclass(frozen=True)
class PlannerAttempt:
    """One planner call: one goal branch at one clearance margin.

    Attributes:
        branch: The IK branch (``"elbow_up"``, ``"elbow_down"``) or ``"joints"``.
        clearance_m: The margin the planner kept to the obstacles [m].
        status: The planner's status: ``"ok"``, ``"no_path"``, ``"invalid_start"`` or
            ``"invalid_goal"``.
        length_rad: The path's length in (J2, J3) space [rad] (0 without a path).
        wrist: The wrist solution of the goal (``"no_flip"``, ``"flip"``); None for a joint
            goal.
    """

    branch: str
    clearance_m: float
    status: str
    length_rad: float
    wrist: str | None = None


@dataclass(frozen=True)
class PlannerReport:
    """The winning planner call and every attempt made.

    Attributes:
        message: The planner's message.
        expanded: Grid cells the search expanded.
        length_rad: The path's length in (J2, J3) space [rad].
        resolution_rad: The planner's grid resolution [rad].
        map_s, search_s, shortcut_s, total_s: Time spent building the C-space map,
            searching, shortcutting and in total [s].
        attempts: Every planner call, in the order they were made.
    """

    message: str
    expanded: int
    length_rad: float
    resolution_rad: float
    map_s: float
    search_s: float
    shortcut_s: float
    total_s: float
    attempts: tuple[PlannerAttempt, ...]


@dataclass(frozen=True, eq=False)
class MotionPlan:
    """A verified plan of one arm's motion (all six active joints; J2, J3 planned in the plane).

    ``hash`` is the sha256 over the robot state at planning time, the obstacles, the zones, the
    tracking limits, the path and the timing (app.service.planning.PlanComputer); approve
    echoes it back, execute re-checks the robot against the plan.

    Attributes:
        id: The plan's id (hex).
        hash: See above (64 hex digits).
        arm: The moving arm.
        created_at: When it was made (UTC).
        goal_rad: (J2, J3) reached [rad].
        branch: The IK branch for a pose or position goal; None for a joint goal.
        path_rad: (N, 2) the (J2, J3) waypoints [rad], from the start to the goal.
        joint_names: The arm's six active joints J1..J6 (the columns of ``joint_path``).
        goal_joints: Joint name -> goal value of all six active joints [m for J1, rad].
        joint_path: (N, 6) the waypoints of all six active joints [m, rad], from the start to
            the goal; its (J2, J3) columns are ``path_rad``. J1 and J4-J6 move along it too
            (linear in the (J2, J3) arc length); this is the path certified and executed.
        clearance_margin_m: The margin the path was found at [m].
        trajectory: The timed trajectory, summarised.
        verification: The 3D check.
        planner: The planner's report.
        planning_time_s: Wall time the whole plan took [s].
        envelope: The tracking envelope the plan keeps free [m] (app.service.envelope).
        wrist: The wrist solution of a pose or position goal (``"no_flip"``: cos(J5) >= 0,
            ``"flip"``: cos(J5) <= 0, robot_description.wrist); None for a joint goal.
    """

    id: str
    hash: str
    arm: str
    created_at: datetime
    goal_rad: tuple[float, float]
    branch: str | None
    path_rad: np.ndarray
    clearance_margin_m: float
    trajectory: TrajectoryProfile
    verification: VerificationResult
    planner: PlannerReport
    planning_time_s: float
    envelope: Envelope
    joint_names: tuple[str, ...] = ()
    goal_joints: Mapping[str, float] = field(default_factory=dict)
    joint_path: np.ndarray | None = None
    wrist: str | None = None

    def __post_init__(self) -> None:
        path = _readonly(self.path_rad, 2)
        if path.shape[1] != 2:
            raise ValueError(f"path_rad must be (N, 2), got {path.shape}")
        object.__setattr__(self, "path_rad", path)
        if self.joint_path is not None:
            full = _readonly(self.joint_path, 2)
            if full.shape != (path.shape[0], len(self.joint_names)):
                raise ValueError(f"joint_path must be ({path.shape[0]}, "
                                 f"{len(self.joint_names)}), got {full.shape}")
            object.__setattr__(self, "joint_path", full)
        object.__setattr__(self, "goal_joints", dict(self.goal_joints))  # a copy (picklable)


@dataclass(frozen=True)
class PlanStanding:
    """A plan with its standing.

    Attributes:
        plan: The plan.
        latest_for_arm: It is the latest plan for its arm.
        approved: It is the approved plan.
    """

    plan: MotionPlan
    latest_for_arm: bool
    approved: bool


@dataclass(frozen=True, eq=False)
class PlanSearch:
    """Where the planner's search went for a plan (the winning planner call: the plan's
    branch at its clearance margin), for GET /plans/{id}/search.

    Attributes:
        plan_id: The plan.
        arm: The moving arm.
        clearance_margin_m: The margin of the planner call [m].
        expanded_total: Cells the call's searches expanded, summed over them (the
            PlannerReport's ``expanded``); ``footprint.expanded_count`` counts each cell once.
        footprint: The expanded cells and corridor on the (J2, J3) grid, theta1 = J2 and
            theta2 = J3 [rad] (planner.footprint).
    """

    plan_id: str
    arm: str
    clearance_margin_m: float
    expanded_total: int
    footprint: SearchFootprint


@dataclass(frozen=True, eq=False)
class TrajectorySamples:
    """A plan's sampled trajectory, decimated (every waypoint instant kept).

    Attributes:
        plan_id: The plan.
        joint_names: The arm's active joints (the columns of ``positions``).
        joint_kinds: Per joint: ``"prismatic"`` (m) or ``"revolute"`` (rad).
        times_s: (K,) sample instants [s].
        positions: (K, J) joint positions [m or rad per ``joint_kinds``].
    """

    plan_id: str
    joint_names: tuple[str, ...]
    joint_kinds: tuple[JointKind, ...]
    times_s: np.ndarray
    positions: np.ndarray

    def __post_init__(self) -> None:
        times, positions = _readonly(self.times_s, 1), _readonly(self.positions, 2)
        if positions.shape != (times.size, len(self.joint_names)):
            raise ValueError(f"positions must be ({times.size}, {len(self.joint_names)}), got "
                             f"{positions.shape}")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "positions", positions)


@dataclass(frozen=True)
class RobotSnapshot:
    """The service state and all 18 active joints, at one instant.

    Attributes:
        state: The state machine's state (``"IDLE"``, ``"PLANNED"``, ...).
        reason: Why it is in that state.
        last_event: The event that led there, or None.
        positions, velocities: Per active joint [m, m/s for J1; rad, rad/s otherwise].
        moving: Any joint is moving.
        estop_latched: The e-stop is latched.
        fault: The latched fault's reason, or None.
        latest_plans: Per arm: the id of its latest plan.
        approved_plan, executing_plan: Plan ids, or None.
        passive: The hand-set passive joints [m or rad].
        envelopes: Per arm: its tracking envelope at the current joints and the reporting
            speed [m].
        recovery: Why the previous run ended uncleanly while RECOVERY waits for an
            acknowledgement; else None.
    """

    state: str
    reason: str
    last_event: str | None
    positions: Mapping[str, float]
    velocities: Mapping[str, float]
    moving: bool
    estop_latched: bool
    fault: str | None
    latest_plans: Mapping[str, str]
    approved_plan: str | None
    executing_plan: str | None
    passive: Mapping[str, float]
    envelopes: Mapping[str, Envelope]
    recovery: str | None


@dataclass(frozen=True)
class StartedExecution:
    """An execution that started under an operator-presence lease.

    Attributes:
        plan_id: The plan being executed.
        execution_id: The control process's id of the motion.
        state: The state machine's state (``"EXECUTING"``).
        duration_s: The motion's duration [s].
        lease_id: The lease the client renews.
        lease_timeout_s: Without a renewal for this long the motion stops [s].
        lease_renew_interval_s: How often to renew [s].
    """

    plan_id: str
    execution_id: int
    state: str
    duration_s: float
    lease_id: str
    lease_timeout_s: float
    lease_renew_interval_s: float


@dataclass(frozen=True)
class LeaseRenewal:
    """A renewed lease.

    Attributes:
        lease_id, plan_id, execution_id: The lease, its plan and its execution.
        timeout_s: The lease's timeout [s].
        expires_in_s: Time left until it expires without another renewal [s].
        renewals: Renewals so far, this one included.
    """

    lease_id: str
    plan_id: str
    execution_id: int
    timeout_s: float
    expires_in_s: float
    renewals: int


@dataclass(frozen=True)
class CommandOutcome:
    """The outcome of stop, e-stop, the resets and the recovery acknowledgement.

    Attributes:
        state: The state machine's state after the command.
        detail: What happened, for the operator.
    """

    state: str
    detail: str
