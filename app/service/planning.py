"""Planning a motion: IK candidates, planar scene, clearance ladder, trajectory, certified 3D
check and plan hash (``PlanComputer``), and the bounded pool of worker processes that runs it
(``PlannerPool``).

The computation needs nothing from the running service but its inputs (``PlanInputs``: the
arm, goal, speed, margin, joint state and zones at the time of the request), so it runs in a
worker process: a plan in progress can never hold a lock, a thread or the interpreter that a
stop, a renewal or the telemetry needs. When every worker is busy a new request is refused at
once (``PlannerBusy``, 503 with Retry-After), never queued.

Units: SI inside (m, rad, s). A plan comes out as an app.service.results.MotionPlan in SI;
the HTTP API converts it to degrees and millimetres (app.api.convert). What comes in is the
request's: the goal models (app.service.models, angles in degrees, converted to radians here)
and the clearance in millimetres, which the clearance ladder (``ServiceOptions``, in mm) is
compared with; each margin is handed to the planner, and recorded in the plan, in metres.

Motions of all six active joints. A pose goal may need the lift J1 and the wrist J4-J6 to move
as well as J2 and J3. J2 and J3 are planned by the planar C-space planner; J1 and J4-J6 move
*together* with them, each interpolating linearly from its start to its goal value in the arc
length parameter of the planned (J2, J3) polyline, which gives an (N, 6) polyline of straight
segments in all six joints; a segment's (J2, J3) part is the planner's. For the planar model
to stand for every instant of that motion (robot_description.extraction): the moving arm's
height band is swept over the whole lift range of the motion (start lift to goal lift), so the
other arms' parts that enter or leave the band during the lift are obstacles, and its planar
forearm covers the wrist and end at every wrist angle between start and goal. The (N, 6)
polyline is then what the certified 3D check (robot_description.path_check, all six joints
moving) proves free and what the trajectory (app.motion.trajectory) times, so the robot executes
exactly what was certified.

Why the band over the lift range and not a sequenced lift (lift first, then plan in the band at
the goal lift, or the reverse): a sequenced lift is safe only where the lift itself is free at
the start (or goal) J2/J3, which needs its own proof per motion, and its planar step would plan
in a band that does not hold during the lift. The swept band is conservative (an obstacle
anywhere in the lift range blocks the whole motion in the plane) but sound for one combined
motion, and the 3D check certifies the combination in any case.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import logging
import math
import os
import re
import threading
import time
import uuid
from collections.abc import Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Literal, get_args

import numpy as np

import planner
from app.bridge.base import TrackingLimits
from app.motion.blending import Blended, blend
from app.motion.trajectory import JointTrajectory, parameterise
from app.service import errors as err
from app.service.envelope import Envelope, envelope
from app.service.models import ElbowChoice, Goal, JointGoal, PositionGoal
from app.service.options import ServiceOptions
from app.service.results import (
    JointKind,
    MotionPlan,
    PlannerAttempt,
    PlannerReport,
    TrajectoryProfile,
    VerificationResult,
)
from robot_description.collision import EnvironmentReport, RobotCollisionChecker
from robot_description.errors import RobotDescriptionError
from robot_description.kinematics import (
    IKFailure,
    IKSolution,
    forward_kinematics,
    rpy_matrix,
    solve_ik_all,
)
from robot_description.parameters import ARM_NAMES, ArmParams, JointLimits, RobotParams
from robot_description.path_check import MotionBound, PathCheckReport, check_path, path_checker
from robot_description.planning_scene import PlanningScene, planning_scene
from robot_description.position_ik import solve_tool_position
from robot_description.zones import (
    Zone,
    start_inside_footprint,
    zone_meshes,
    zones_payload,
)

log = logging.getLogger(__name__)

_HELD_SUFFIXES = ("j1_lift", "j4_wrist_yaw", "j5_wrist_pitch", "j6_wrist_roll")
"""The joints that are not planned in the plane: they interpolate along the planned path."""


def _r(x: float, nd: int = 9) -> float:
    return round(float(x), nd)


ELBOW_CHOICES: tuple[str, ...] = get_args(ElbowChoice)
"""The plan request's elbow choices: ``"auto"`` (every branch, the best plan wins),
``"elbow_up"``, ``"elbow_down"``."""

WristName = Literal["no_flip", "flip"]


@dataclass(frozen=True)
class GoalCandidate:
    """One goal the planner tries: an IK solution within the joint limits (or a joint goal).

    Attributes:
        branch: ``"elbow_up"``, ``"elbow_down"`` or ``"joints"``.
        wrist: ``"no_flip"`` or ``"flip"`` (robot_description.wrist); None for a joint goal.
        q: (6,) goal of J1..J6 [m, rad].
    """

    branch: str
    wrist: WristName | None
    q: np.ndarray

    @property
    def label(self) -> str:
        """The candidate's name in messages and as a key (``"elbow_up (wrist flipped)"``)."""
        return candidate_label(self.branch, self.wrist)


def candidate_label(branch: str, wrist: str | None) -> str:
    """``"elbow_up"`` for the default wrist, ``"elbow_up (wrist flipped)"`` for the flip."""
    return branch if wrist in (None, "no_flip") else f"{branch} (wrist flipped)"


def _candidates_text(pairs: Sequence[tuple[str, str | None]]) -> str:
    """The (branch, wrist) candidates a reason belongs to, e.g. ``"elbow_up and elbow_down
    (wrist flipped)"``."""
    norm = [(b, "flip" if w == "flip" else "no_flip") for b, w in pairs]
    branches = list(dict.fromkeys(b for b, _ in norm))
    wrists = set(w for _, w in norm)
    if set(norm) != {(b, w) for b in branches for w in wrists}:
        return " and ".join(candidate_label(b, w) for b, w in norm)
    names = " and ".join(branches)
    if wrists == {"no_flip", "flip"}:
        return f"{names}, either wrist solution"
    return candidate_label(names, wrists.pop())


def _display(lim: JointLimits, value: float) -> str:
    """``value`` [m or rad] as the operator reads it: mm for the lift, deg otherwise."""
    if lim.kind == "prismatic":
        return f"{value * 1e3:.2f} mm"
    return f"{math.degrees(value):.2f} deg"


def _limit_text(lim: JointLimits, value: float) -> str:
    """``"<joint> needs <value>, outside its limits [<lower>, <upper>]"`` in mm or deg."""
    lo, hi = _display(lim, lim.lower), _display(lim, lim.upper)
    unit = lo.split()[-1]
    return (f"{lim.name} needs {_display(lim, value)}, outside its limits "
            f"[{lo.split()[0]}, {hi.split()[0]}] {unit}")


def _failure_text(arm: ArmParams, f: IKFailure, subject: str) -> str:
    """An IK failure for the operator: the joint, its needed value and its limits (mm, deg),
    or how far ``subject`` (the wrist centre, the tool point) lies from where the arm can
    reach (mm)."""
    if f.kind == "joint_limit" and f.joint is not None and f.value is not None:
        text = _limit_text(arm.joint(f.joint), f.value)
        if "share one axis" in f.message:  # the singular wrist's own explanation
            text += "; " + f.message.split("; ", 1)[1]
        return text
    if f.distance is not None and f.bound is not None:
        d, b = f.distance * 1e3, f.bound * 1e3
        if f.kind == "out_of_reach":
            return f"{subject} is {d:.1f} mm from the J2 axis, beyond the reach {b:.1f} mm"
        if f.kind == "too_close":
            return (f"{subject} is {d:.1f} mm from the J2 axis, inside the inner radius "
                    f"{b:.1f} mm")
        if f.kind == "wrong_height":
            return (f"the tool height is fixed at z = {b:.1f} mm by J1 and the wrist (target "
                    f"z = {d:.1f} mm); a position goal moves only J2 and J3")
    return f.message


_PLANNER_CLEARANCE = re.compile(r"\(clearance (-?\d+(?:\.\d+)?) mm\)")


def _overlap_text(planner_message: str) -> str:
    """What the planner's ``"goal collides (clearance -24.34 mm)"`` adds to a sentence that
    says what collides and at which clearance: ``": 24.34 mm too close"``, or ``""``. The
    planner's clearance is the gap minus the margin [mm]; quoted whole, "collides" and
    "clearance" came twice and read as two findings (issue 13 defect 5)."""
    m = _PLANNER_CLEARANCE.search(planner_message)
    if m is None:  # not the form above: quote it rather than lose it
        return f" ({planner_message})" if planner_message else ""
    return f": {max(0.0, -float(m.group(1))):.2f} mm too close"


def zones_digest(zones: tuple[Zone, ...]) -> str:
    """SHA-256 of the zones' canonical JSON (part of the plan's standing: stale when changed)."""
    blob = json.dumps(zones_payload(zones), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


@dataclass(frozen=True)
class PlanInputs:
    """Everything a plan depends on, taken from the service at the time of the request.

    Attributes:
        arm: The moving arm.
        goal: The goal (joints, pose or tool position).
        velocity_scale: Fraction of the joint speed limits, in [0.01, 1].
        clearance_mm: Requested margin [mm], or None for the ladder.
        active: The 18 active joints [m or rad].
        passive: The passive joints [m or rad].
        zones: The keep-out zones.
        tracking: The bridge's following-error windows, trip delay and halt deceleration.
        calibration_m: The calibration and registration margin [m].
        elbow: The elbow branches a pose or position goal may use (``ELBOW_CHOICES``).
    """

    arm: str
    goal: Goal
    velocity_scale: float
    clearance_mm: float | None
    active: Mapping[str, float]
    passive: Mapping[str, float]
    zones: tuple[Zone, ...]
    tracking: TrackingLimits
    calibration_m: float
    elbow: ElbowChoice = "auto"


@dataclass(frozen=True)
class PlanOutcome:
    """A computed, verified plan.

    Attributes:
        plan: The plan (SI).
        traj: Its sampled trajectory (what the robot executes).
        branch: The IK branch (or "joints", which the plan itself reports as None).
        wrist: The wrist solution (``"no_flip"``, ``"flip"``; None for a joint goal).
        footprint: The winning planner call's search footprint (packed bits and two short
            cell lists: small to send back from the worker), when the options record it.
    """

    plan: MotionPlan
    traj: JointTrajectory
    branch: str
    wrist: str | None = None
    footprint: planner.SearchFootprint | None = None


class PlanComputer:
    """The planning pipeline (not thread-safe: one per worker process, or behind a lock).

    Args:
        params: The robot parameters.
        options: Service options (ladder, resolution, verification steps, sampling).
        checker: A 3D collision checker (built from ``params`` when None).
    """

    def __init__(self, params: RobotParams, options: ServiceOptions,
                 checker: RobotCollisionChecker | None = None) -> None:
        self.params = params
        self.options = options
        self._checker = checker or RobotCollisionChecker(params)
        self._checker_lock = threading.Lock()
        self._zones_env: tuple[Zone, ...] | None = None
        self._passive: dict[str, float] = {}

    def _arm(self, arm: str) -> ArmParams:
        try:
            return self.params.arm(arm)
        except RobotDescriptionError as exc:
            raise err.InvalidGoal(str(exc)) from None

    def _full_state(self, positions: Mapping[str, float]) -> dict[str, float]:
        out = {k: float(v) for k, v in positions.items()}
        out.update(self._passive)
        return out

    def compute(self, inputs: PlanInputs) -> PlanOutcome:
        """Plan, time-parameterise and 3D-verify the motion ``inputs`` ask for.

        Raises:
            ServiceError subclasses (InvalidGoal, GoalUnreachable, StartInCollision,
            GoalInCollision, NoPathFound, VerificationFailed).
        """
        self._passive = {k: float(v) for k, v in inputs.passive.items()}
        return self._plan(inputs)

    @staticmethod
    def _active_names(arm: ArmParams) -> tuple[str, ...]:
        """The arm's six active joints in chain order (J1 .. J6)."""
        return tuple(j.name for j in arm.joints if not j.passive)

    def _goal_candidates(self, arm: ArmParams, goal: Goal, state: Mapping[str, float],
                         elbow: ElbowChoice = "auto") -> list[GoalCandidate]:
        """The IK candidates of ``goal`` (each a (6,) goal of J1..J6 [m, rad]).

        ``elbow``: ``"auto"`` keeps every elbow branch, ``"elbow_up"`` / ``"elbow_down"`` only
        that one (a joint goal fixes its branch by J3 and takes ``"auto"`` only).
        """
        j2, j3 = arm.joint("j2_shoulder"), arm.joint("j3_elbow")
        if elbow not in ELBOW_CHOICES:
            raise err.InvalidGoal(f"elbow must be one of {', '.join(ELBOW_CHOICES)}; "
                                  f"got {elbow!r}")
        if isinstance(goal, JointGoal):
            if elbow != "auto":
                raise err.InvalidGoal(f"elbow {elbow!r} applies to pose and position goals; a "
                                      "joint goal fixes the elbow branch by the sign of J3")
            q = np.radians([goal.j2_deg, goal.j3_deg])
            for lim, v in ((j2, q[0]), (j3, q[1])):
                if not lim.contains(float(v)):
                    raise err.InvalidGoal(
                        f"goal {lim.name} = {math.degrees(v):.4f} deg is outside its limits "
                        f"[{math.degrees(lim.lower):.4f}, {math.degrees(lim.upper):.4f}] deg")
            full = np.array([float(state[n]) for n in self._active_names(arm)])
            full[1:3] = q
            return [GoalCandidate("joints", None, full)]
        if isinstance(goal, PositionGoal):
            try:
                ik = solve_tool_position(self.params, arm.name, np.array(goal.position_m),
                                         self._full_state(state))
            except RobotDescriptionError as exc:
                raise err.InvalidGoal(str(exc)) from None
            entries: tuple[IKSolution | IKFailure, ...] = (ik.elbow_up, ik.elbow_down)
            what = "position"
        else:
            T = np.eye(4)
            roll, pitch, yaw = (math.radians(a) for a in goal.rpy_deg)
            T[:3, :3] = rpy_matrix((roll, pitch, yaw))
            T[:3, 3] = goal.position_m
            passive = {n: v for n, v in self._passive.items() if n.startswith(f"{arm.name}_")}
            try:
                entries = solve_ik_all(self.params, arm.name, T, passive=passive).candidates
            except RobotDescriptionError as exc:
                raise err.InvalidGoal(str(exc)) from None
            what = "pose"
        if elbow != "auto":
            entries = tuple(e for e in entries if e.branch == elbow)
        return self._ik_candidates(entries, arm, state, what, elbow)

    def _ik_candidates(self, entries: Sequence[IKSolution | IKFailure], arm: ArmParams,
                       state: Mapping[str, float], what: str = "pose",
                       elbow: ElbowChoice = "auto") -> list[GoalCandidate]:
        """The candidates of the IK ``entries`` that have a solution within the limits.

        All six joints come from the IK; a J1 or J4-J6 value within ``held_tolerance`` of the
        current one is taken as the current one (the joint is held, not moved by a rounding).
        Two solutions with the same six joint values are one candidate.

        Raises:
            GoalUnreachable: no entry has a solution; the message names, for each distinct
                reason, the joint, the value it needs and its limits (mm, deg), and which
                elbow branch and wrist solution it belongs to.
        """
        out: list[GoalCandidate] = []
        reasons: dict[str, list[tuple[str, str | None]]] = {}
        names = self._active_names(arm)
        for sol in entries:
            label = (sol.branch, sol.wrist)
            if not isinstance(sol, IKSolution):
                subject = "the wrist centre" if what == "pose" else "the tool point"
                reasons.setdefault(_failure_text(arm, sol, subject), []).append(label)
                continue
            q = np.array([float(sol[n]) for n in names])
            bad = ""
            for k, name in enumerate(names):
                lim = arm.joint(name)
                if name.endswith(_HELD_SUFFIXES) and (
                        abs(q[k] - state[name]) <= self.options.held_tolerance):
                    q[k] = float(state[name])
                if not lim.contains(float(q[k])):
                    bad = _limit_text(lim, float(q[k]))
                    break
            if bad:
                reasons.setdefault(bad, []).append(label)
                continue
            if any(np.array_equal(q, c.q) for c in out):
                continue
            out.append(GoalCandidate(sol.branch, sol.wrist, q))
        if not out:
            scope = "" if elbow == "auto" else f" with the {elbow.replace('_', ' ')} branch"
            if len(reasons) == 1:
                text, pairs = next(iter(reasons.items()))
                detail = f"{text} ({_candidates_text(pairs)})"
            else:
                detail = "; ".join(f"{_candidates_text(pairs)}: {text}"
                                   for text, pairs in reasons.items())
            raise err.GoalUnreachable(f"no IK solution reaches the {what}{scope}: {detail}")
        return out

    def _verify(self, arm: str, path: np.ndarray, state: Mapping[str, float],
                zones: tuple[Zone, ...] = ()) -> tuple[PathCheckReport, EnvironmentReport, int]:
        """Certified 3D check of ``arm``'s polyline ``path``: (N, 6) of J1..J6 [m, rad] (or
        (N, 2) of (J2, J3) [rad] with J1 and J4-J6 held at ``state``).

        robot_description.path_check: adaptive steps whose displacement bound stays below the
        sampled distance to everything that can be hit (the other arms, the arm's own checked
        links, the keep-out zones), so the continuous motion is covered, not only the samples;
        ``verify_step_rad`` caps the step. A path that is not certified (a contact, a distance
        below ``verify_min_distance_m``, or the sample budget) comes back ``in_collision``
        (robot) or with ``env.in_collision`` (zone), which ``_plan`` rejects.

        Returns:
            (robot report, zone report in the shape of ``check_environment``, samples checked).
        """
        opts = self.options
        with self._checker_lock:
            self._use_zones(zones)
            report = check_path(self._checker, arm, state, np.asarray(path, dtype=float),
                                max_step_rad=opts.verify_step_rad,
                                min_distance_m=opts.verify_min_distance_m,
                                min_tol_m=opts.verify_min_tol_m)
        if not report.certified:
            # _plan names only the sample index and pairs; keep the full reason in the log.
            log.warning("%s path not certified: %s at sample %s of %d (arc %.4f rad, q = %s, "
                        "pairs %s)", arm, report.reason, report.first_collision_index,
                        report.n_samples, report.first_collision_s or 0.0,
                        report.first_collision_q, report.first_collision_pairs)
        return report, report.environment_report(), report.n_samples

    @staticmethod
    def joint_path(start: np.ndarray, goal: np.ndarray, planar: np.ndarray) -> np.ndarray:
        """The (N, 6) J1..J6 polyline [m, rad] of a planned (J2, J3) polyline ``planar`` (N, 2)
        [rad] from ``start`` to ``goal`` (6,): J2, J3 from ``planar``, J1 and J4-J6 linear in
        its arc length parameter (start at the first row, goal at the last; for a planar path
        of zero length, linear in the row index). The last row is ``goal`` exactly.
        """
        p = np.asarray(planar, dtype=float)
        if len(p) == 1:
            p = np.vstack([p, p])
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        total = float(seg.sum())
        u = (np.concatenate([[0.0], np.cumsum(seg)]) / total if total > 0.0
             else np.linspace(0.0, 1.0, len(p)))
        u[-1] = 1.0
        full = start[None, :] + u[:, None] * (goal - start)[None, :]
        full[:, 1:3] = p
        full[-1] = goal
        full[-1, 1:3] = p[-1]
        return full

    def _moving_links(self, arm: str) -> list[str]:
        """The links of ``arm`` that J2 and J3 carry (everything but column and carriage)."""
        fixed = {f"{arm}_base", f"{arm}_carriage"}
        return [lk for lk in self._checker.links if lk.startswith(f"{arm}_") and lk not in fixed]

    def _use_zones(self, zones: tuple[Zone, ...]) -> None:
        """Give the checker ``zones`` as its environment (checker lock held)."""
        if self._zones_env != zones:
            self._checker.set_environment(zone_meshes(zones))
            self._zones_env = zones

    @staticmethod
    def _hash(arm: str, state: Mapping[str, float], obstacles: tuple[Any, ...],
              path: np.ndarray, traj: JointTrajectory, zones: tuple[Zone, ...] = (),
              tracking: Any = None, joint_path: np.ndarray | None = None) -> str:
        """sha256 of the plan's inputs and motion. ``path``: the (N, 2) (J2, J3) polyline
        [rad]; ``joint_path``: the (N, 6) J1..J6 polyline [m, rad], in the payload when it moves
        J1 or J4-J6 (otherwise it is ``path`` with the state's J1, J4-J6, already covered, and
        the hash of a (J2, J3) motion is what it always was)."""
        obs = []
        for o in obstacles:
            if isinstance(o, planner.SegmentObstacle):
                obs.append(["segment", *map(_r, (*o.a, *o.b, o.radius))])
            else:
                obs.append(["point", *map(_r, (*o.p, o.radius))])
        payload = {
            "arm": arm,
            "state": {k: _r(v) for k, v in sorted(state.items())},
            "obstacles": obs,
            "zones": zones_payload(zones),
            "tracking": tracking,
            "path": [[_r(x) for x in row] for row in path],
            "timing": {
                "velocity_scale": _r(traj.velocity_scale),
                "dt": _r(traj.dt),
                "duration": _r(traj.duration),
                "waypoint_times": [_r(t) for t in traj.waypoint_times],
            },
        }
        if joint_path is not None:
            jp = np.asarray(joint_path, dtype=float)
            if np.any(jp[:, [0, 3, 4, 5]] != jp[0, [0, 3, 4, 5]]):
                payload["joint_path"] = [[_r(x) for x in row] for row in jp]
        blob = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    def _plan(self, inputs: PlanInputs) -> PlanOutcome:
        t0 = time.perf_counter()
        arm = self._arm(inputs.arm)
        goal, velocity_scale, clearance_mm = (inputs.goal, inputs.velocity_scale,
                                              inputs.clearance_mm)
        if not (0.01 <= velocity_scale <= 1.0):
            raise err.InvalidGoal(f"velocity_scale must be in [0.01, 1], got {velocity_scale}")
        if clearance_mm is not None and not (0.0 <= clearance_mm <= 100.0):
            raise err.InvalidGoal(f"clearance_mm must be in [0, 100] mm, got {clearance_mm}")
        zones = tuple(inputs.zones)
        active = {k: float(v) for k, v in inputs.active.items()}
        state = self._full_state(active)
        candidates = self._goal_candidates(arm, goal, state, inputs.elbow)
        names = self._active_names(arm)
        start6 = np.array([float(state[n]) for n in names])
        # One planar scene per candidate: the band and the wrist's envelope follow its lift and
        # wrist motion (module docstring).
        scenes: dict[str, tuple[planner.PlanarArm, tuple[Any, ...]]] = {}
        for cand in candidates:
            q = cand.q
            moving = {n: float(q[k]) for k, n in enumerate(names)
                      if n.endswith(_HELD_SUFFIXES) and q[k] != start6[k]}
            try:
                scene = planning_scene(self.params, state, arm.name, zones,
                                       goal=moving or None)
            except RobotDescriptionError as exc:
                raise err.InvalidGoal(f"cannot build the planning scene: {exc}") from None
            self._check_start_clear_of_zones(arm.name, state, zones, scene)
            start = scene.start
            scenes[cand.label] = (scene.arm, scene.obstacles)
        bounds = self.bounds(state)  # every arm's, at the planning state: once per plan
        env = envelope(arm.name, bounds, self.params, inputs.tracking, velocity_scale,
                       inputs.calibration_m)
        ladder = self._ladder(clearance_mm, env)
        tried: list[PlannerAttempt] = []
        found: list[tuple[GoalCandidate, planner.PlanResult]] = []
        last: dict[type[planner.PlanningFailed], str] = {}  # the last message of each kind
        margin = 0.0
        for margin in ladder:
            opts = planner.PlannerOptions(resolution=math.radians(self.options.resolution_deg),
                                          clearance=margin / 1e3,
                                          footprint=self.options.search_footprints > 0)
            for cand in candidates:
                parm, obstacles = scenes[cand.label]
                try:
                    res = planner.plan(parm, obstacles, start, cand.q[1:3], opts)
                except planner.InvalidInput as exc:
                    raise err.InvalidGoal(str(exc)) from None
                tried.append(PlannerAttempt(branch=cand.branch, clearance_m=opts.clearance,
                                            status=res.status, length_rad=float(res.length),
                                            wrist=cand.wrist))
                failed = res.failure()
                if failed is None:
                    found.append((cand, res))
                else:
                    last[type(failed)] = str(failed)
            if found:
                break
        if not found:
            where = f"at clearance {ladder[-1]:g} mm"
            if clearance_mm is None:
                where += (f" (the tracking envelope of this motion at velocity_scale "
                          f"{velocity_scale:g}, below which no plan is offered)")
            if planner.NoPath in last:
                raise err.NoPathFound(f"no collision-free path {where}: {last[planner.NoPath]}")
            if planner.GoalInCollision in last:
                raise err.GoalInCollision(
                    f"the goal collides{_overlap_text(last[planner.GoalInCollision])} {where}")
            if clearance_mm is None:  # the last rung is the envelope: say what it is made of
                raise err.StartInCollision(
                    f"the {arm.name} arm is already closer to an obstacle than the tracking "
                    f"envelope of this motion ({env.total * 1e3:.2f} mm at velocity_scale "
                    f"{velocity_scale:g}: tracking {env.tracking * 1e3:.2f}, holding "
                    f"{env.holding * 1e3:.2f}, stopping {env.stopping * 1e3:.2f}, calibration "
                    f"{env.calibration * 1e3:.2f} mm); a slower motion has a smaller envelope "
                    f"({last.get(planner.StartInCollision, '')})")
            raise err.StartInCollision(
                f"the {arm.name} arm's current configuration collides"
                f"{_overlap_text(last.get(planner.StartInCollision, ''))} {where}")
        # The shortest (J2, J3) path first; at equal length the smaller motion of J1, J4-J6
        # (a flipped wrist turns J4 and J6 by half a turn for the same planar path).
        found.sort(key=lambda cr: (round(cr[1].length, 9),
                                   float(np.abs(cr[0].q - start6)[[0, 3, 4, 5]].sum())))
        if found[0][1].length < 1e-9 and np.array_equal(found[0][0].q, start6):
            # a plan to where the arm is could never execute
            raise err.InvalidGoal(f"the {arm.name} arm is already at the goal; nothing to plan")
        failures = []
        for cand, res in found:
            branch = cand.label
            full = self.joint_path(start6, cand.q, res.path)
            traj = parameterise(self.params, arm.name, full, {}, velocity_scale,
                                self.options.dt)
            report, zone_rep, n_samples = self._verify(arm.name, full, state, zones)
            if report.in_collision:
                failures.append(f"{branch}: sample {report.first_collision_index} of {n_samples} "
                                f"collides ({report.first_collision_pairs})")
                continue
            if zone_rep.in_collision:
                failures.append(f"{branch}: sample {zone_rep.first_collision_index} of "
                                f"{n_samples} enters a keep-out zone "
                                f"({zone_rep.first_collision_pairs})")
                continue
            # The certified lower bounds, not the sampled minima: a sampled minimum is an
            # attained value, up to verify_min_tol_m above the true minimum between samples.
            closest = min(report.min_cross_arm_bound, report.env_min_bound)
            # This motion's own envelope: with the bound of the joints it moves (a lift or
            # wrist motion adds their stopping travel); the ladder's floor was J2/J3's.
            env_c = envelope(arm.name, {**bounds, arm.name: report.bound},
                             self.params, inputs.tracking, velocity_scale, inputs.calibration_m)
            if closest < env_c.total:
                failures.append(
                    f"{branch}: certified clearance {closest * 1e3:.2f} mm is below the "
                    f"tracking envelope {env_c.total * 1e3:.2f} mm (tracking "
                    f"{env_c.tracking * 1e3:.2f}, holding {env_c.holding * 1e3:.2f}, stopping "
                    f"{env_c.stopping * 1e3:.2f}, calibration {env_c.calibration * 1e3:.2f} mm)")
                continue
            env = env_c
            # Blend the corners within a share of the certified slack: the blended motion
            # keeps the certificate and the envelope (app.motion.blending). Same-arm pairs
            # keep at least the check's own floor.
            slack = min(closest - env_c.total,
                        report.min_distance_bound - self.options.verify_min_distance_m)
            blended = blend(traj, report.bound.radii, self.options.blend_share * slack)
            break
        else:
            raise err.VerificationFailed("3D verification rejected every path: "
                                         + "; ".join(failures))
        obstacles = scenes[branch][1]
        traj = blended.trajectory
        digest = self._hash(arm.name, state, obstacles, full[:, 1:3], traj, zones,
                            (inputs.tracking.digest(), round(inputs.calibration_m, 9)), full)
        plan = self._motion_plan(arm, cand, res, blended, report, n_samples, margin / 1e3,
                                 tried, digest, t0, goal, env)
        return PlanOutcome(plan, traj, cand.branch, cand.wrist, res.footprint)

    def bounds(self, state: Mapping[str, float]) -> dict[str, MotionBound]:
        """Every arm's displacement bound (radii r2, r3) at ``state``."""
        frames = forward_kinematics(self.params, state)  # once for the three arms
        return {a: path_checker(self._checker, a).motion_bound(state, frames=frames)
                for a in ARM_NAMES}

    def envelope(self, arm: str, state: Mapping[str, float], tracking: TrackingLimits,
                 velocity_scale: float, calibration_m: float) -> Envelope:
        """The tracking envelope of a motion of ``arm`` from ``state`` (app.service.envelope)."""
        return envelope(arm, self.bounds(state), self.params, tracking, velocity_scale,
                        calibration_m)

    def _ladder(self, clearance_mm: float | None, env: Envelope) -> tuple[float, ...]:
        """The margins to try [mm]: never below the envelope, which is the last rung.

        Raises:
            InvalidGoal: an explicit margin below the envelope.
        """
        floor = math.ceil(env.total * 1e5) / 100  # [mm], rounded up to 0.01 mm
        if clearance_mm is not None:
            if clearance_mm < floor:
                raise err.InvalidGoal(
                    f"clearance_mm {clearance_mm:g} is below the tracking envelope "
                    f"{floor:.2f} mm (the real arm may be that far off its commanded path); "
                    f"ask for at least {floor:.2f} mm")
            return (clearance_mm,)
        return (*sorted((m for m in self.options.clearance_ladder_mm if m > floor),
                        reverse=True), floor)

    def _check_start_clear_of_zones(self, arm: str, state: Mapping[str, float],
                                    zones: tuple[Zone, ...], scene: PlanningScene) -> None:
        """Raise StartInCollision for a start inside a zone: inside a box's footprint (the
        planar map only has its edges) or touching one in 3D."""
        if not zones:
            return
        parm = scene.arm
        t1, t2 = float(scene.start[0]), float(scene.start[1])
        s = np.linspace(0.0, 1.0, 64)[:, None]
        elbow = parm.l1 * np.array([math.cos(t1), math.sin(t1)])
        tip = elbow + parm.l2 * np.array([math.cos(t1 + t2), math.sin(t1 + t2)])
        pts = np.vstack([s * elbow, elbow + s * (tip - elbow)])
        inside = start_inside_footprint(zones, scene.to_planar, scene.band, pts)
        if inside is not None:
            raise err.StartInCollision(
                f"the {arm} arm starts inside the footprint of keep-out zone {inside.id}")
        # The certified checker's unsigned distances, not check_environment: fcl's signed
        # distance can abort the process at an exact touch (robot_description.path_check).
        opts = self.options
        with self._checker_lock:
            self._use_zones(zones)
            env = check_path(self._checker, arm, state, scene.start[None, :],
                             max_step_rad=opts.verify_step_rad,
                             min_distance_m=opts.verify_min_distance_m,
                             min_tol_m=None).environment_report()
        if env.in_collision:
            raise err.StartInCollision(
                f"the {arm} arm's current configuration touches a keep-out zone "
                f"({env.first_collision_pairs})")

    def _motion_plan(self, arm: ArmParams, cand: GoalCandidate, res: planner.PlanResult,
                     blended: Blended, report: PathCheckReport, n_samples: int,
                     margin_m: float, tried: list[PlannerAttempt], digest: str, t0: float,
                     goal: Goal, env: Envelope) -> MotionPlan:
        """The verified plan (SI): the winning planner call ``res`` at margin ``margin_m`` [m],
        its (blended) trajectory, the 3D ``report`` over ``n_samples`` samples and the
        ``tried`` calls."""
        traj = blended.trajectory
        kinds: tuple[JointKind, ...] = tuple(arm.joint(n).kind for n in traj.joint_names)
        goal_q = res.path[-1]
        full = traj.joint_waypoints
        return MotionPlan(
            id=uuid.uuid4().hex,
            hash=digest,
            arm=arm.name,
            created_at=datetime.now(UTC),
            goal_rad=(float(goal_q[0]), float(goal_q[1])),
            branch=None if isinstance(goal, JointGoal) else cand.branch,
            wrist=None if isinstance(goal, JointGoal) else cand.wrist,
            path_rad=full[:, 1:3],
            joint_names=traj.joint_names,
            goal_joints={n: float(v) for n, v in zip(traj.joint_names, full[-1], strict=True)},
            joint_path=full,
            clearance_margin_m=margin_m,
            trajectory=TrajectoryProfile(
                duration_s=traj.duration, velocity_scale=traj.velocity_scale, dt_s=traj.dt,
                n_samples=int(traj.times.size), joint_names=traj.joint_names,
                joint_kinds=kinds,
                waypoint_times_s=tuple(float(t) for t in traj.waypoint_times),
                peak_speeds=tuple(float(v) for v in traj.peak_velocity),
                speed_limits=tuple(float(v) for v in traj.max_velocity),
                rest_to_rest_s=blended.rest_to_rest_s,
                blend_deviation_m=max((c.deviation_m for c in blended.corners), default=0.0)),
            verification=VerificationResult(
                passed=True, certified=bool(report.certified), n_samples=n_samples,
                max_step_rad=self.options.verify_step_rad,
                min_cross_arm_clearance_m=float(report.min_cross_arm_distance),
                min_distance_m=float(report.min_distance),
                closest_pair=report.closest_pair,
                cross_arm_pair=report.cross_arm_pair),
            planner=PlannerReport(
                message=res.message, expanded=res.expanded, length_rad=float(res.length),
                resolution_rad=math.radians(self.options.resolution_deg),
                map_s=res.timing.map_ms / 1e3, search_s=res.timing.search_ms / 1e3,
                shortcut_s=res.timing.shortcut_ms / 1e3, total_s=res.timing.total_ms / 1e3,
                attempts=tuple(tried)),
            planning_time_s=time.perf_counter() - t0,
            envelope=env,
        )


# ---------------------------------------------------------------------------------------------
# The worker pool
# ---------------------------------------------------------------------------------------------
_WORKER: PlanComputer | None = None


SERVICE_CHECK_S = 0.5
"""How often a planning worker checks that its service still runs [s]."""


def _service_gone(pid: int) -> bool:
    """True once process ``pid`` has ended (gone, or a zombie not yet reaped)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[-1].split()[0] == b"Z"
    except OSError:
        return True


def _exit_with(service_pid: int) -> None:
    """End this worker when the service has ended. Its parent is the fork server, not the
    service, so neither the pool's shutdown nor a parent-death signal reaches it after the
    service was killed; without this it would wait on its queue for ever."""
    while not _service_gone(service_pid):
        time.sleep(SERVICE_CHECK_S)
    os._exit(0)


def _init_worker(params: RobotParams, options: ServiceOptions, nice: int,
                 service_pid: int) -> None:
    """Worker initialiser: behind the control process and the service, end with the service,
    then build the model."""
    global _WORKER
    try:  # absolute: the fork server inherited the service's (raised) priority
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError:
        pass
    threading.Thread(target=_exit_with, args=(service_pid,), name="service-watch",
                     daemon=True).start()
    _WORKER = PlanComputer(params, options)


def _compute_in_worker(inputs: PlanInputs) -> PlanOutcome:
    if _WORKER is None:  # pragma: no cover - the initialiser always ran
        raise RuntimeError("planning worker not initialised")
    return _WORKER.compute(inputs)


def _warm() -> bool:
    return _WORKER is not None


class PlannerPool:
    """A bounded pool of planning worker processes (or the calling thread, for ``workers=0``).

    Args:
        params: The robot parameters.
        options: Service options.
        workers: Worker processes; 0 computes in the calling thread (one at a time).
        nice: Niceness added to the workers (they yield to the control process and service).
        checker: For ``workers=0``: the collision checker to use (built when None).
    """

    def __init__(self, params: RobotParams, options: ServiceOptions, workers: int = 1,
                 nice: int = 5, checker: RobotCollisionChecker | None = None) -> None:
        if workers < 0:
            raise ValueError(f"workers must be >= 0, got {workers}")
        self.params = params
        self.options = options
        self.workers = workers
        self._nice = nice
        self._slots = threading.BoundedSemaphore(max(workers, 1))
        self._in_use = 0  # slots taken (read without the lock by check_free: a hint)
        self._count_lock = threading.Lock()
        self._local = PlanComputer(params, options, checker) if workers == 0 else None
        self._local_lock = threading.Lock()
        self._pool_lock = threading.Lock()
        self._pool: cf.ProcessPoolExecutor | None = None
        if workers > 0:
            self._pool = self._new_pool()
            for _ in range(workers):  # start and initialise every worker now, not on demand
                self._pool.submit(_warm)

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        from app.core.processes import PROCESS_CONTEXT  # the shared fork server

        return cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=PROCESS_CONTEXT,
                                      initializer=_init_worker,
                                      initargs=(self.params, self.options, self._nice,
                                                os.getpid()))

    def close(self) -> None:
        """Stop the workers (a plan in progress is abandoned)."""
        with self._pool_lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def check_free(self) -> None:
        """Raise PlannerBusy when no worker is free now (a hint: compute() decides)."""
        if self._in_use >= max(self.workers, 1):
            raise err.PlannerBusy(
                f"all {max(self.workers, 1)} planning workers are busy; retry shortly")

    def compute(self, inputs: PlanInputs, timeout_s: float = 120.0) -> PlanOutcome:
        """Run the plan on a free worker and wait for it.

        Raises:
            PlannerBusy: every worker is busy (at once; the request is not queued).
            ServiceError subclasses from the computation; PlannerFailed when a worker died.
        """
        if not self._slots.acquire(blocking=False):
            raise err.PlannerBusy(
                f"all {max(self.workers, 1)} planning workers are busy; retry shortly")
        with self._count_lock:
            self._in_use += 1
        try:
            if self._local is not None:
                with self._local_lock:
                    return self._local.compute(inputs)
            with self._pool_lock:
                pool = self._pool
            if pool is None:
                raise err.PlannerFailed("the planner is shut down")
            try:
                return pool.submit(_compute_in_worker, inputs).result(timeout=timeout_s)
            except BrokenProcessPool:
                log.error("a planning worker died; starting new workers")
                with self._pool_lock:
                    if self._pool is pool:
                        self._pool = self._new_pool()
                pool.shutdown(wait=False, cancel_futures=True)
                raise err.PlannerFailed("the planning worker died while planning; retry") \
                    from None
            except cf.TimeoutError:
                raise err.PlannerFailed(f"planning took longer than {timeout_s:g} s") from None
        finally:
            with self._count_lock:
                self._in_use -= 1
            self._slots.release()
