"""The HTTP API's response models: the contract, in degrees and millimetres (names ending
``_deg`` / ``_mm``).

The service returns SI dataclasses (app.service.results); app.api.convert turns them into these.
The request bodies are in app.api.schemas (the goals in app.service.models). Every model is
frozen, forbids unknown fields and refuses NaN and infinities.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from app.service.models import ArmName

_CONFIG = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class TrajectorySummary(BaseModel):
    """The time-parameterised trajectory (ruckig, jerk-limited; corners blended within the
    certified slack, app.motion.blending)."""

    model_config = _CONFIG
    duration_s: float
    velocity_scale: float = Field(description="fraction of the joint limits, 0.01-1")
    dt_s: float
    n_samples: int
    joint_names: tuple[str, ...]
    waypoint_times_s: tuple[float, ...]
    peak_speeds: dict[str, float] = Field(description="per joint: deg/s (revolute), m/s (lift)")
    speed_limits: dict[str, float] = Field(description="scaled limits, same units")
    rest_to_rest_duration_s: float = Field(
        0.0, description="the same path stopping at every waypoint; equal to duration_s "
                         "when no corner is blended")
    blend_deviation_mm: float = Field(
        0.0, description="largest bound on how much nearer a blended corner comes to "
                         "anything than the corner itself (0: none blended)")


class Verification(BaseModel):
    """3D check of the path (RobotCollisionChecker geometry, every link of every arm).

    ``certified``: the continuous motion was proven collision-free (robot_description.path_check:
    adaptive samples whose displacement bound stays below the sampled clearance), not only the
    samples. It defaults to False (nothing claimed) for a Verification built without it.
    ``step_deg`` is the largest joint step allowed between two samples [deg].
    """

    model_config = _CONFIG
    passed: bool
    n_samples: int
    step_deg: float
    min_cross_arm_clearance_mm: float
    min_distance_mm: float
    closest_pair: tuple[str, str]
    cross_arm_pair: tuple[str, str] = Field(
        ("", ""), description="the links of different arms at min_cross_arm_clearance_mm "
        "(closest_pair belongs to min_distance_mm, which may be two links of one arm)")
    certified: bool = False


class Candidate(BaseModel):
    """One planner call (goal branch x clearance margin)."""

    model_config = _CONFIG
    branch: str
    clearance_mm: float
    status: str
    length_deg: float
    wrist: str | None = Field(None, description="wrist solution of the goal: no_flip "
                              "(cos J5 >= 0) or flip (cos J5 <= 0); None for a joint goal")


class PlannerStats(BaseModel):
    """Statistics of the winning planner call and of the candidates tried."""

    model_config = _CONFIG
    message: str
    expanded: int
    length_deg: float
    resolution_deg: float
    map_ms: float
    search_ms: float
    shortcut_ms: float
    total_ms: float
    candidates: tuple[Candidate, ...]


class Plan(BaseModel):
    """A verified plan; ``hash`` is sha256 over the robot state at planning time, the obstacles,
    the path and the timing. Approve echoes it back; execute re-checks the robot against it."""

    model_config = _CONFIG
    id: str
    hash: str
    arm: ArmName
    created_at: str
    goal_deg: tuple[float, float] = Field(description="(J2, J3) reached [deg]")
    branch: str | None = Field(description="IK elbow branch for a pose or position goal, "
                               "else None")
    wrist: str | None = Field(None, description="wrist solution for a pose or position goal: "
                              "no_flip (cos J5 >= 0) or flip (cos J5 <= 0), else None")
    path_deg: tuple[tuple[float, float], ...]
    goal_joints: dict[str, float] = Field(
        default_factory=dict, description="all six active joints of the goal by name, SI "
        "(m for J1, rad otherwise), as RobotState.positions")
    joint_names: tuple[str, ...] = Field(
        default=(), description="the columns of joint_path: the arm's six active joints")
    joint_path: tuple[tuple[float, ...], ...] = Field(
        default=(), description="the waypoints of all six active joints, one row per "
        "waypoint, columns as joint_names, SI (m for J1, rad otherwise); path_deg is its "
        "(J2, J3) part in deg. J1 and J4-J6 move along it with J2 and J3")
    clearance_margin_mm: float
    trajectory: TrajectorySummary
    verification: Verification
    planner: PlannerStats
    planning_ms: float
    envelope: dict[str, float] = Field(
        default_factory=dict, description="the tracking envelope this plan keeps free [mm]: "
        "tracking_mm, holding_mm, stopping_mm, calibration_mm and total_mm (app.service."
        "envelope); the certified clearance to the other arms and zones is at least total_mm")


class PlanStatus(BaseModel):
    """A plan with its standing."""

    model_config = _CONFIG
    plan: Plan
    latest_for_arm: bool
    approved: bool


class ExecutionStarted(BaseModel):
    """Answer of execute: the motion is running under an operator-presence lease.

    The client renews ``lease_id`` (POST /api/lease/{id}/renew or ``{"renew": id}`` on the
    telemetry WebSocket) about every ``lease_renew_interval_s``; after ``lease_timeout_s``
    without a renewal the motion comes to a controlled stop (STOPPED, "operator lease expired").
    """

    model_config = _CONFIG
    plan_id: str
    execution_id: int
    state: str
    duration_s: float
    lease_id: str
    lease_timeout_s: float
    lease_renew_interval_s: float


class LeaseStatus(BaseModel):
    """Answer of a lease renewal."""

    model_config = _CONFIG
    lease_id: str
    plan_id: str
    execution_id: int
    timeout_s: float
    expires_in_s: float
    renewals: int


class CommandResult(BaseModel):
    """Answer of stop / e-stop / resets."""

    model_config = _CONFIG
    state: str
    detail: str


class RobotState(BaseModel):
    """The service state and all 18 active joints (SI: m for J1, rad otherwise)."""

    model_config = _CONFIG
    state: str
    reason: str
    last_event: str | None
    positions: dict[str, float]
    velocities: dict[str, float]
    moving: bool
    estop_latched: bool
    fault: str | None
    latest_plans: dict[str, str]
    approved_plan: str | None
    executing_plan: str | None
    passive: dict[str, float] = Field(
        default_factory=dict, description="the hand-set passive joints (m or rad)")
    envelope_mm: dict[str, dict[str, float]] = Field(
        default_factory=dict, description="per arm: its tracking envelope at the current "
        "joints and the reporting speed [mm] (tracking, holding, stopping, calibration, total)")
    recovery: str | None = Field(
        None, description="why the previous run ended uncleanly, while RECOVERY waits for "
        "POST /api/recovery/acknowledge; else null")


FootprintEncoding = Literal["packbits-msb-row-major-base64"]
"""How ``PlanSearchFootprint.expanded`` encodes the expanded cells: the (n1, n2) bool grid,
row-major (cell (i, j) is bit ``i * n2 + j``), packed eight cells to a byte with the first cell
in the most significant bit (numpy.packbits), zero-padded to whole bytes, then base64."""


class PlanSearchFootprint(BaseModel):
    """Where the planner's search went for a plan (GET /api/plans/{id}/search): the cells it
    expanded and the corridor it used, on the (J2, J3) C-space grid of the winning planner call.

    Cell (i, j) covers J2 in [theta1_range_deg[0] + i resolution_deg, + resolution_deg) and J3
    in [theta2_range_deg[0] + j resolution_deg, + resolution_deg) [deg]; i runs along J2
    (theta1), j along J3 (theta2)."""

    model_config = _CONFIG
    plan_id: str
    arm: ArmName
    clearance_mm: float = Field(description="the margin of the planner call that made the "
                                "plan's path [mm]")
    resolution_deg: float = Field(description="grid cell size [deg]")
    theta1_range_deg: tuple[float, float] = Field(
        description="J2 (theta1) at the grid's lower and upper edge [deg]")
    theta2_range_deg: tuple[float, float] = Field(
        description="J3 (theta2) at the grid's lower and upper edge [deg]")
    shape: tuple[int, int] = Field(description="(n1, n2): cells along J2 and along J3")
    encoding: FootprintEncoding = Field(
        "packbits-msb-row-major-base64",
        description="how expanded is encoded: the (n1, n2) bool grid, row-major (cell (i, j) "
        "is bit i * n2 + j), 8 cells a byte, first cell in the most significant bit, "
        "zero-padded to whole bytes, base64")
    expanded: str = Field(description="the expanded cells (the search's closed set), encoded "
                          "as encoding says")
    expanded_count: int = Field(description="expanded cells, each counted once")
    expanded_total: int = Field(description="expansions summed over the searches of the call "
                                "(the plan's planner.expanded; a cell expanded by both the "
                                "coarse corridor's search and the whole grid's counts twice)")
    path_cells: tuple[tuple[int, int], ...] = Field(
        description="the search's path before shortcutting, cell (i, j) by cell, from the "
        "start's cell to the goal's (empty when the straight motion was free: no search ran)")
    path_count: int
    polyline_cells: tuple[tuple[int, int], ...] = Field(
        description="the cells the plan's certified (J2, J3) polyline passes through, in path "
        "order (cells beyond the grid's last whole cell left out)")
    polyline_count: int


class PlanTrajectory(BaseModel):
    """The sampled trajectory of a plan (for plots and previews), decimated to at most
    ``max_samples`` samples; every waypoint instant is kept."""

    model_config = _CONFIG
    plan_id: str
    joint_names: tuple[str, ...]
    units: tuple[str, ...] = Field(description="per joint: 'deg' (revolute) or 'm' (lift)")
    times_s: tuple[float, ...]
    positions: tuple[tuple[float, ...], ...] = Field(
        description="one row per sample, columns as joint_names, in the joints' units")
