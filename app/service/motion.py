"""MotionService: plan -> approve -> execute on a RobotBridge, with stop, e-stop and an audit log.

Thread safety. One re-entrant lock (``_lock``) guards the state machine, the plan table and the
execution bookkeeping; every command checks and changes them under it, so two clients racing
to execute the same plan cannot both start it. The expensive part of planning (planner calls,
3D verification) runs outside that lock; the 3D checker, which is not thread-safe, has its own
lock. ``stop()`` and ``estop()`` reach the bridge before they take the lock, so they act within
one control period even while a plan is being computed.

Operator presence (dead-man lease). Every execution carries a lease that the commanding client
renews (about every 200 ms). A watchdog thread checks it at ``lease_check_hz`` (50 Hz); once
``lease_timeout_s`` passes without a renewal it requests a controlled stop from the bridge, logs
a ``stop`` record (cause ``lease_expired``), and the execution ends STOPPED with the reason
"operator lease expired". A renewal that arrives after the deadline is refused and expires the
lease itself, so late renewals never extend an unattended motion.

Events. State changes and lease expiries are delivered to event listeners (the telemetry hub)
as small dicts, on the thread that caused them; listeners must be quick and thread-safe.

Audit. Every command is appended to the AuditLog before it is acknowledged; a refused command
is appended as ``"refused"`` with the reason, then raised. Zone changes are logged as ``"zone"``.

Keep-out zones (app/service/zones.py). Boxes, vertical cylinders and spheres in the robot frame
are obstacles for every plan: projected into the moving arm's plane (disks for cylinders and
spheres, the four footprint edges for boxes; a start inside a box footprint, or touching a zone
in 3D, is a start in collision), checked in 3D against the moving arm's links that J2 and J3
carry at every verification sample, and part of the plan hash: a plan made before a zone was
added or removed is stale at approve and execute. Zone changes do not affect a motion that is
already running. Zones live in memory only.

Units: SI inside (m, rad, s); degrees and millimetres only in the Plan model (the API boundary).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import secrets
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

import planner
from app.audit import AuditLog
from app.bridge.base import BridgeError, BridgeEvent, EventKind, Outcome, RobotBridge
from app.motion.state_machine import (
    Event,
    IllegalTransition,
    MotionStateMachine,
    State,
    illegal_reason,
)
from app.motion.trajectory import JointTrajectory, parameterise
from app.service import errors as err
from app.service.models import (
    Candidate,
    CommandResult,
    ExecutionStarted,
    Goal,
    JointGoal,
    LeaseStatus,
    Plan,
    PlannerStats,
    PlanStatus,
    PlanTrajectory,
    PositionGoal,
    RobotState,
    TrajectorySummary,
    Verification,
)
from app.service.zones import (
    MAX_ZONES,
    Zone,
    ZoneList,
    ZoneSpec,
    planar_zone_obstacles,
    start_inside_footprint,
    zone_meshes,
    zones_payload,
)
from robot_description.collision import EnvironmentReport, RobotCollisionChecker
from robot_description.errors import RobotDescriptionError
from robot_description.extraction import moving_arm_model, planar_scene
from robot_description.kinematics import IKSolution, cspace_frame, rpy_matrix, solve_ik
from robot_description.parameters import ArmParams, RobotParams
from robot_description.path_check import PathCheckReport, check_path
from robot_description.position_ik import solve_tool_position

log = logging.getLogger(__name__)

_HELD_SUFFIXES = ("j1_lift", "j4_wrist_yaw", "j5_wrist_pitch", "j6_wrist_roll")
_OUTCOME_EVENT = {
    Outcome.DONE: Event.FINISHED,
    Outcome.STOPPED: Event.STOP,
    Outcome.FAULT: Event.FAULT,
    Outcome.ESTOP: Event.ESTOP,
}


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
        held_tolerance: How close an IK solution's J1/J4-J6 must be to the current values
            [m or rad] (the planar planner moves only J2 and J3).
        dt: Trajectory sampling step [s].
        max_plans: Plans kept for GET /plans/{id} (oldest dropped first).
        lease_timeout_s: Operator-presence lease timeout [s] (no renewal for this long: stop).
        lease_check_hz: Rate of the lease watchdog [Hz], >= 20.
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
    lease_timeout_s: float = 0.6
    lease_check_hz: float = 50.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lease_timeout_s) and self.lease_timeout_s > 0):
            raise ValueError(f"lease_timeout_s must be finite and > 0, got {self.lease_timeout_s}")
        if not (math.isfinite(self.lease_check_hz) and self.lease_check_hz >= 20):
            raise ValueError(f"lease_check_hz must be >= 20 Hz, got {self.lease_check_hz}")
        for name in ("verify_step_rad", "verify_min_distance_m", "verify_min_tol_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):  # else every plan would fail in _verify
                raise ValueError(f"{name} must be finite and > 0, got {v}")


@dataclass(frozen=True)
class _Record:
    """A plan with what the service needs to approve and execute it."""

    plan: Plan
    traj: JointTrajectory
    state: Mapping[str, float]  # the 18 active joints at planning time [m or rad]
    zones: str = ""  # digest of the keep-out zones at planning time


@dataclass
class _Lease:
    """The operator-presence lease of the running execution (mutated under the service lock)."""

    id: str
    execution_id: int
    plan_id: str
    arm: str
    plan_hash: str
    client: str
    timeout: float
    issued: float  # time.monotonic() [s]
    deadline: float  # time.monotonic() [s]
    renewals: int = 0
    expired: bool = False
    stop_requested: bool = False  # an operator stop is already bringing the motion to rest


LEASE_EXPIRED = "operator lease expired"
"""The state machine's reason when a motion was stopped because its lease ran out."""

_MAX_ENDED_LEASES = 64

EventListener = Callable[[dict[str, Any]], None]


def _r(x: float, nd: int = 9) -> float:
    return round(float(x), nd)


def _to_display(lim_kind: str, value: float) -> float:
    return float(value) if lim_kind == "prismatic" else math.degrees(float(value))


class MotionService:
    """The robot's motion service (see the module docstring).

    Args:
        params: The robot parameters.
        bridge: A connected robot bridge.
        audit: The audit log.
        passive: Values of the passive joints [m or rad] (hand-set; the bridge does not
            report them); missing ones are 0.
        options: Service options.
        checker: A 3D collision checker (built from ``params`` when None).
    """

    def __init__(self, params: RobotParams, bridge: RobotBridge, audit: AuditLog,
                 passive: Mapping[str, float] | None = None,
                 options: ServiceOptions | None = None,
                 checker: RobotCollisionChecker | None = None) -> None:
        self.params = params
        self.bridge = bridge
        self.audit = audit
        self.options = options or ServiceOptions()
        self._passive = {j.name: float((passive or {}).get(j.name, 0.0))
                         for a in params.arms.values() for j in a.joints if j.passive}
        self._checker = checker or RobotCollisionChecker(params)
        self._checker_lock = threading.Lock()
        self._lock = threading.RLock()
        self._sm = MotionStateMachine()
        self._plans: OrderedDict[str, _Record] = OrderedDict()
        self._latest: dict[str, str] = {}
        self._current: str | None = None  # the plan the state machine's PLANNED refers to
        self._approved: str | None = None
        self._exec: tuple[int, str] | None = None  # (execution id, plan id)
        self._lease: _Lease | None = None
        self._ended_leases: OrderedDict[str, str] = OrderedDict()  # lease id -> why it ended
        self._event_listeners: list[EventListener] = []
        self._zones: OrderedDict[str, Zone] = OrderedDict()
        self._zones_env: tuple[Zone, ...] | None = None  # zones the checker holds now
        self._sm.add_observer(self._on_state_change)
        self._remove_listener = bridge.add_listener(self._on_bridge_event)
        self._quit = threading.Event()
        self._watchdog = threading.Thread(target=self._watch_leases, name="lease-watchdog",
                                          daemon=True)
        self._watchdog.start()

    def close(self) -> None:
        """Stop the lease watchdog and stop listening to the bridge (the caller closes bridge
        and audit log)."""
        self._quit.set()
        self._watchdog.join(timeout=2.0)
        self._remove_listener()

    # -- events --------------------------------------------------------------------------------
    def add_event_listener(self, listener: EventListener) -> Callable[[], None]:
        """Receive state changes and lease expiries as dicts with a ``kind``; returns a remover.

        The listener runs on the thread that caused the event (sometimes under the service
        lock): it must be quick, thread-safe and must not call back into the service.
        """
        self._event_listeners.append(listener)

        def remove() -> None:
            if listener in self._event_listeners:
                self._event_listeners.remove(listener)

        return remove

    def _publish(self, event: dict[str, Any]) -> None:
        for listener in list(self._event_listeners):
            try:
                listener(event)
            except Exception:
                log.exception("event listener %r failed", listener)

    def _on_state_change(self, old: Any, new: Any) -> None:
        self._publish({"kind": "state_change", "state": new.state.value,
                       "previous": old.state.value,
                       "event": new.event.value if new.event else None, "reason": new.reason})

    # -- helpers -------------------------------------------------------------------------------
    @contextmanager
    def _command(self, kind: str, client: str, arm: str | None = None,
                 plan_id: str | None = None, plan_hash: str | None = None) -> Iterator[None]:
        """Log a refusal (any ServiceError raised in the block) as 'refused', then re-raise."""
        try:
            yield
        except err.ServiceError as exc:
            self.audit.append("refused", client=client, arm=arm, plan_id=plan_id,
                              plan_hash=plan_hash or None,
                              detail={"command": kind, "error": exc.code, "reason": exc.message})
            raise

    def _transition(self, event: Event, reason: str = "") -> State:
        try:
            return self._sm.transition(event, reason)
        except IllegalTransition as exc:
            raise err.IllegalState(str(exc)) from None

    def _require(self, event: Event) -> None:
        snap = self._sm.snapshot()
        if not self._sm.can(event):
            raise err.IllegalState(
                f"event {event.value!r} is illegal in state {snap.state.value}: "
                f"{illegal_reason(snap.state, event)}")

    def _full_state(self, positions: Mapping[str, float]) -> dict[str, float]:
        out = {k: float(v) for k, v in positions.items()}
        out.update(self._passive)
        return out

    def _arm(self, arm: str) -> ArmParams:
        try:
            return self.params.arm(arm)
        except RobotDescriptionError as exc:
            raise err.InvalidGoal(str(exc)) from None

    def _check_unchanged(self, rec: _Record) -> None:
        """Raise StalePlan when the zones changed or any active joint moved since planning."""
        if rec.zones != self._zones_digest(tuple(self._zones.values())):
            raise err.StalePlan(
                f"plan {rec.plan.id} is stale: the keep-out zones changed since planning; "
                "re-plan")
        now = self.bridge.read_state()
        tol = self.options.state_tolerance
        for name, then in rec.state.items():
            cur = float(now.positions[name])
            if abs(cur - then) > tol:
                raise err.StalePlan(
                    f"plan {rec.plan.id} is stale: {name} moved from {then:.6g} to {cur:.6g} "
                    f"(tolerance {tol:g}) since planning; re-plan")
        if now.moving:
            raise err.StalePlan(f"plan {rec.plan.id}: the robot is moving; wait and re-plan")

    def _check_limits(self, rec: _Record) -> None:
        """Re-check the trajectory against the joint position and (scaled) velocity limits."""
        arm = self._arm(rec.plan.arm)
        tr = rec.traj
        for c, name in enumerate(tr.joint_names):
            lim = arm.joint(name)
            col = tr.positions[:, c]
            if col.min() < lim.lower - 1e-9 or col.max() > lim.upper + 1e-9:
                raise err.VerificationFailed(
                    f"plan {rec.plan.id}: {name} leaves its limits [{lim.lower:.6g}, "
                    f"{lim.upper:.6g}]")
            if tr.peak_velocity[c] > lim.velocity * tr.velocity_scale * (1 + 1e-6):
                raise err.VerificationFailed(
                    f"plan {rec.plan.id}: {name} peak speed {tr.peak_velocity[c]:.6g} exceeds "
                    f"{lim.velocity * tr.velocity_scale:.6g}")

    def _get(self, plan_id: str) -> _Record:
        rec = self._plans.get(plan_id)
        if rec is None:
            raise err.PlanNotFound(f"no plan with id {plan_id!r}")
        return rec

    # -- planning ------------------------------------------------------------------------------
    def _goal_candidates(self, arm: ArmParams, goal: Goal,
                         state: Mapping[str, float]) -> list[tuple[str, np.ndarray]]:
        j2, j3 = arm.joint("j2_shoulder"), arm.joint("j3_elbow")
        if isinstance(goal, JointGoal):
            q = np.radians([goal.j2_deg, goal.j3_deg])
            for lim, v in ((j2, q[0]), (j3, q[1])):
                if not lim.contains(float(v)):
                    raise err.InvalidGoal(
                        f"goal {lim.name} = {math.degrees(v):.4f} deg is outside its limits "
                        f"[{math.degrees(lim.lower):.4f}, {math.degrees(lim.upper):.4f}] deg")
            return [("joints", q)]
        if isinstance(goal, PositionGoal):
            try:
                ik = solve_tool_position(self.params, arm.name, np.array(goal.position_m),
                                         self._full_state(state))
            except RobotDescriptionError as exc:
                raise err.InvalidGoal(str(exc)) from None
            return self._ik_candidates(ik.elbow_up, ik.elbow_down, arm, state)
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(tuple(math.radians(a) for a in goal.rpy_deg))
        T[:3, 3] = goal.position_m
        passive = {n: v for n, v in self._passive.items() if n.startswith(f"{arm.name}_")}
        try:
            ik = solve_ik(self.params, arm.name, T, passive=passive)
        except RobotDescriptionError as exc:
            raise err.InvalidGoal(str(exc)) from None
        return self._ik_candidates(ik.elbow_up, ik.elbow_down, arm, state)

    def _ik_candidates(self, up: Any, down: Any, arm: ArmParams,
                       state: Mapping[str, float]) -> list[tuple[str, np.ndarray]]:
        """The (branch, (J2, J3)) goals of IK solutions that keep J1 and J4-J6 where they are."""
        out: list[tuple[str, np.ndarray]] = []
        reasons: list[str] = []
        for branch, sol in (("elbow_up", up), ("elbow_down", down)):
            if not isinstance(sol, IKSolution):
                reasons.append(f"{branch}: {sol.message}")
                continue
            moved = []
            for suffix in _HELD_SUFFIXES:
                name = f"{arm.name}_{suffix}"
                if abs(sol[suffix] - state[name]) > self.options.held_tolerance:
                    lim = arm.joint(name)
                    unit = "m" if lim.kind == "prismatic" else "deg"
                    moved.append(f"{name} = {_to_display(lim.kind, sol[suffix]):.4f} {unit} "
                                 f"(now {_to_display(lim.kind, state[name]):.4f})")
            if moved:
                reasons.append(f"{branch}: needs {', '.join(moved)}; only J2 and J3 are planned")
                continue
            out.append((branch, np.array([sol["j2_shoulder"], sol["j3_elbow"]])))
        if not out:
            raise err.GoalUnreachable("no IK branch reaches the pose: " + "; ".join(reasons))
        return out

    def _verify(self, arm: str, path: np.ndarray, state: Mapping[str, float],
                zones: tuple[Zone, ...] = ()) -> tuple[PathCheckReport, EnvironmentReport, int]:
        """Certified 3D check of the (J2, J3) polyline ``path`` (N, 2) [rad] of ``arm``.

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
            self._check_zones(arm, [], zones)  # the checker's environment = these zones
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

    def _moving_links(self, arm: str) -> list[str]:
        """The links of ``arm`` that J2 and J3 carry (everything but column and carriage)."""
        fixed = {f"{arm}_base", f"{arm}_carriage"}
        return [lk for lk in self._checker.links if lk.startswith(f"{arm}_") and lk not in fixed]

    def _check_zones(self, arm: str, states: list[dict[str, float]],
                     zones: tuple[Zone, ...]) -> EnvironmentReport:
        """Give the checker ``zones`` as its environment, then check the moving arm against
        them at ``states`` (checker lock held); no states: only the former (an empty report)."""
        if self._zones_env != zones:
            self._checker.set_environment(zone_meshes(zones))
            self._zones_env = zones
        if not states:
            return EnvironmentReport(0, None, (), math.inf, 0, ("", ""))
        return self._checker.check_environment(states, self._moving_links(arm))

    @staticmethod
    def _zones_digest(zones: tuple[Zone, ...]) -> str:
        blob = json.dumps(zones_payload(zones), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def _hash(self, arm: str, state: Mapping[str, float], obstacles: tuple[Any, ...],
              path: np.ndarray, traj: JointTrajectory, zones: tuple[Zone, ...] = ()) -> str:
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
            "path": [[_r(x) for x in row] for row in path],
            "timing": {
                "velocity_scale": _r(traj.velocity_scale),
                "dt": _r(traj.dt),
                "duration": _r(traj.duration),
                "waypoint_times": [_r(t) for t in traj.waypoint_times],
            },
        }
        blob = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    def plan(self, arm: str, goal: Goal, velocity_scale: float = 0.25,
             clearance_mm: float | None = None, client: str = "anonymous") -> Plan:
        """Plan, time-parameterise and 3D-verify a motion of ``arm`` to ``goal``.

        Raises:
            ServiceError subclasses (InvalidGoal, GoalUnreachable, StartInCollision,
            GoalInCollision, NoPathFound, VerificationFailed, IllegalState).
        """
        with self._command("plan", client, arm):
            return self._plan(arm, goal, velocity_scale, clearance_mm, client)

    def _plan(self, arm_name: str, goal: Goal, velocity_scale: float,
              clearance_mm: float | None, client: str) -> Plan:
        t0 = time.perf_counter()
        arm = self._arm(arm_name)
        if not (0.01 <= velocity_scale <= 1.0):
            raise err.InvalidGoal(f"velocity_scale must be in [0.01, 1], got {velocity_scale}")
        if clearance_mm is not None and not (0.0 <= clearance_mm <= 100.0):
            raise err.InvalidGoal(f"clearance_mm must be in [0, 100] mm, got {clearance_mm}")
        with self._lock:
            self._require(Event.PLAN)
            snap = self.bridge.read_state()
            if snap.moving:
                raise err.IllegalState("the robot is moving; plan when it is at rest")
            zones = tuple(self._zones.values())
        active = {k: float(v) for k, v in snap.positions.items()}
        state = self._full_state(active)
        candidates = self._goal_candidates(arm, goal, state)
        try:
            parm, obstacles, start = planar_scene(self.params, state, arm.name)
        except RobotDescriptionError as exc:
            raise err.InvalidGoal(f"cannot build the planning scene: {exc}") from None
        obstacles = obstacles + self._zone_scene(arm.name, state, zones, parm, start)
        ladder = ((clearance_mm,) if clearance_mm is not None
                  else self.options.clearance_ladder_mm)
        tried: list[Candidate] = []
        found: list[tuple[str, planner.PlanResult]] = []
        last: dict[str, str] = {}
        margin = 0.0
        for margin in ladder:
            opts = planner.PlannerOptions(resolution=math.radians(self.options.resolution_deg),
                                          clearance=margin / 1e3)
            for branch, q in candidates:
                try:
                    res = planner.plan(parm, obstacles, start, q, opts)
                except planner.InvalidInput as exc:
                    raise err.InvalidGoal(str(exc)) from None
                tried.append(Candidate(branch=branch, clearance_mm=margin, status=res.status,
                                       length_deg=math.degrees(res.length)))
                last[res.status] = res.message
                if res.ok:
                    found.append((branch, res))
            if found:
                break
        if not found:
            where = f"at clearance {ladder[-1]:g} mm"
            if "no_path" in last:
                raise err.NoPathFound(f"no collision-free path {where}: {last['no_path']}")
            if "invalid_goal" in last:
                raise err.GoalInCollision(f"the goal collides {where}: {last['invalid_goal']}")
            raise err.StartInCollision(
                f"the {arm.name} arm's current configuration collides {where}: "
                f"{last.get('invalid_start', '')}")
        found.sort(key=lambda br: br[1].length)
        held = {n: active[n] for n in (j.name for j in arm.joints if not j.passive)}
        failures = []
        for branch, res in found:
            traj = parameterise(self.params, arm.name, res.path, held, velocity_scale,
                                self.options.dt)
            report, env, n_samples = self._verify(arm.name, res.path, state, zones)
            if report.in_collision:
                failures.append(f"{branch}: sample {report.first_collision_index} of {n_samples} "
                                f"collides ({report.first_collision_pairs})")
                continue
            if env.in_collision:
                failures.append(f"{branch}: sample {env.first_collision_index} of {n_samples} "
                                f"enters a keep-out zone ({env.first_collision_pairs})")
                continue
            break
        else:
            raise err.VerificationFailed("3D verification rejected every path: "
                                         + "; ".join(failures))
        digest = self._hash(arm.name, state, obstacles, res.path, traj, zones)
        plan = self._make_plan(arm, branch, res, traj, report, n_samples, margin, tried,
                               digest, t0, goal)
        with self._lock:
            self._require(Event.PLAN)
            now = self.bridge.read_state()
            moved = [n for n, v in active.items()
                     if abs(now.positions[n] - v) > self.options.state_tolerance]
            if moved or now.moving:
                raise err.StalePlan(f"the robot moved while planning ({moved}); re-plan")
            if tuple(self._zones.values()) != zones:
                raise err.StalePlan("the keep-out zones changed while planning; re-plan")
            self.audit.append("plan", client=client, arm=arm.name, plan_id=plan.id,
                              plan_hash=plan.hash, detail={
                                  "goal_deg": list(plan.goal_deg), "branch": branch,
                                  "clearance_mm": margin, "velocity_scale": velocity_scale,
                                  "duration_s": plan.trajectory.duration_s,
                                  "min_clearance_mm":
                                      plan.verification.min_cross_arm_clearance_mm,
                                  "zones": len(zones)})
            self._transition(Event.PLAN, f"plan {plan.id} for the {arm.name} arm")
            self._plans[plan.id] = _Record(plan, traj, dict(active), self._zones_digest(zones))
            while len(self._plans) > self.options.max_plans:
                self._plans.popitem(last=False)
            self._latest[arm.name] = plan.id
            self._current = plan.id
            self._approved = None
        return plan

    def _zone_scene(self, arm: str, state: Mapping[str, float], zones: tuple[Zone, ...],
                    parm: planner.PlanarArm, start: np.ndarray) -> tuple[Any, ...]:
        """Planar obstacles of the zones; raises StartInCollision for a start inside one."""
        if not zones:
            return ()
        _, band = moving_arm_model(self.params, state, arm)
        Cinv = np.linalg.inv(cspace_frame(self.params, arm, state[f"{arm}_j1_lift"]))
        t1, t2 = float(start[0]), float(start[1])
        s = np.linspace(0.0, 1.0, 64)[:, None]
        elbow = parm.l1 * np.array([math.cos(t1), math.sin(t1)])
        tip = elbow + parm.l2 * np.array([math.cos(t1 + t2), math.sin(t1 + t2)])
        pts = np.vstack([s * elbow, elbow + s * (tip - elbow)])
        inside = start_inside_footprint(zones, Cinv, band, pts)
        if inside is not None:
            raise err.StartInCollision(
                f"the {arm} arm starts inside the footprint of keep-out zone {inside.id}")
        # The certified checker's unsigned distances, not check_environment: fcl's signed
        # distance can abort the process at an exact touch (robot_description.path_check).
        opts = self.options
        with self._checker_lock:
            self._check_zones(arm, [], zones)
            env = check_path(self._checker, arm, state, np.asarray(start, dtype=float)[None, :],
                             max_step_rad=opts.verify_step_rad,
                             min_distance_m=opts.verify_min_distance_m,
                             min_tol_m=None).environment_report()
        if env.in_collision:
            raise err.StartInCollision(
                f"the {arm} arm's current configuration touches a keep-out zone "
                f"({env.first_collision_pairs})")
        return planar_zone_obstacles(zones, Cinv, band)

    # -- keep-out zones ------------------------------------------------------------------------
    def list_zones(self) -> ZoneList:
        """All keep-out zones, oldest first."""
        with self._lock:
            return ZoneList(zones=tuple(self._zones.values()))

    def add_zone(self, spec: ZoneSpec, client: str = "anonymous") -> Zone:
        """Add a keep-out zone (audit-logged before it takes effect); every plan made before
        is stale from now on."""
        with self._lock, self._command("zone_add", client):
            if len(self._zones) >= MAX_ZONES:
                raise err.ZoneLimit(f"at most {MAX_ZONES} keep-out zones; delete one first")
            zone = Zone(id=uuid.uuid4().hex,
                        created_at=datetime.now(UTC).isoformat(timespec="milliseconds"),
                        zone=spec)
            self.audit.append("zone", client=client, detail={
                "action": "add", "id": zone.id, "zone": spec.model_dump(mode="json")})
            self._zones[zone.id] = zone
            return zone

    def delete_zone(self, zone_id: str, client: str = "anonymous") -> Zone:
        """Remove a keep-out zone (audit-logged first); returns it."""
        with self._lock, self._command("zone_delete", client):
            zone = self._zones.get(zone_id)
            if zone is None:
                raise err.ZoneNotFound(f"no keep-out zone with id {zone_id!r}")
            self.audit.append("zone", client=client, detail={
                "action": "delete", "id": zone.id, "zone": zone.zone.model_dump(mode="json")})
            del self._zones[zone_id]
            return zone

    @property
    def passive_state(self) -> dict[str, float]:
        """The hand-set passive joint values [rad or m]."""
        return dict(self._passive)

    def _make_plan(self, arm: ArmParams, branch: str, res: planner.PlanResult,
                   traj: JointTrajectory, report: Any, n_samples: int, margin: float,
                   tried: list[Candidate], digest: str, t0: float, goal: Goal) -> Plan:
        speeds, limits = {}, {}
        for c, name in enumerate(traj.joint_names):
            kind = arm.joint(name).kind
            speeds[name] = _to_display(kind, traj.peak_velocity[c])
            limits[name] = _to_display(kind, traj.max_velocity[c])
        goal_q = res.path[-1]
        return Plan(
            id=uuid.uuid4().hex,
            hash=digest,
            arm=arm.name,  # type: ignore[arg-type]
            created_at=datetime.now(UTC).isoformat(timespec="milliseconds"),
            goal_deg=(math.degrees(goal_q[0]), math.degrees(goal_q[1])),
            branch=None if isinstance(goal, JointGoal) else branch,
            path_deg=tuple((math.degrees(a), math.degrees(b)) for a, b in res.path),
            clearance_margin_mm=margin,
            trajectory=TrajectorySummary(
                duration_s=traj.duration, velocity_scale=traj.velocity_scale, dt_s=traj.dt,
                n_samples=int(traj.times.size), joint_names=traj.joint_names,
                waypoint_times_s=tuple(float(t) for t in traj.waypoint_times),
                peak_speeds=speeds, speed_limits=limits),
            verification=Verification(
                passed=True, certified=bool(report.certified), n_samples=n_samples,
                step_deg=math.degrees(self.options.verify_step_rad),
                min_cross_arm_clearance_mm=report.min_cross_arm_distance * 1e3,
                min_distance_mm=report.min_distance * 1e3,
                closest_pair=report.closest_pair),
            planner=PlannerStats(
                message=res.message, expanded=res.expanded,
                length_deg=math.degrees(res.length), resolution_deg=self.options.resolution_deg,
                map_ms=res.timing.map_ms, search_ms=res.timing.search_ms,
                shortcut_ms=res.timing.shortcut_ms, total_ms=res.timing.total_ms,
                candidates=tuple(tried)),
            planning_ms=(time.perf_counter() - t0) * 1e3,
        )

    # -- approve / execute ---------------------------------------------------------------------
    def get_plan(self, plan_id: str) -> PlanStatus:
        """A plan with its standing (latest for its arm, approved)."""
        with self._lock:
            rec = self._get(plan_id)
            return PlanStatus(plan=rec.plan,
                              latest_for_arm=self._latest.get(rec.plan.arm) == plan_id,
                              approved=self._approved == plan_id)

    def trajectory(self, plan_id: str, max_samples: int = 500) -> PlanTrajectory:
        """A plan's sampled trajectory, decimated to at most ``max_samples`` (>= 2) samples
        (waypoint instants and the last sample always kept), in deg (revolute) and m (lift)."""
        with self._lock:
            rec = self._get(plan_id)
        traj = rec.traj
        k = traj.times.size
        keep = np.unique(np.concatenate([
            np.linspace(0, k - 1, min(k, max(2, max_samples))).round().astype(int),
            np.searchsorted(traj.times, traj.waypoint_times).clip(0, k - 1)]))
        kinds = [self._arm(traj.arm).joint(n).kind for n in traj.joint_names]
        cols = np.array(traj.positions[keep], dtype=float)
        for c, kind in enumerate(kinds):
            if kind != "prismatic":
                cols[:, c] = np.degrees(cols[:, c])
        return PlanTrajectory(
            plan_id=plan_id, joint_names=traj.joint_names,
            units=tuple("m" if kind == "prismatic" else "deg" for kind in kinds),
            times_s=tuple(float(t) for t in traj.times[keep]),
            positions=tuple(tuple(float(v) for v in row) for row in cols))

    def approve(self, plan_id: str, plan_hash: str, client: str = "anonymous") -> PlanStatus:
        """Approve the latest, verified plan whose hash the client echoes."""
        with self._lock:
            arm = self._plans[plan_id].plan.arm if plan_id in self._plans else None
            with self._command("approve", client, arm, plan_id, plan_hash):
                rec = self._get(plan_id)
                # The state comes first: after an e-stop or fault reset (IDLE) or while a
                # motion runs, the refusal must name the state, not claim a later plan exists.
                self._require(Event.APPROVE)
                if self._latest.get(rec.plan.arm) != plan_id:
                    raise err.PlanSuperseded(
                        f"plan {plan_id} is not the latest plan for the {rec.plan.arm} arm "
                        f"(latest: {self._latest.get(rec.plan.arm)})")
                if self._current != plan_id:
                    raise err.PlanSuperseded(
                        f"plan {plan_id} was superseded by a later plan ({self._current}); "
                        "only the most recent plan can be approved")
                if not secrets.compare_digest(str(plan_hash), rec.plan.hash):
                    raise err.HashMismatch(
                        f"the hash does not match plan {plan_id}; fetch the plan and echo its "
                        "hash")
                if not rec.plan.verification.passed:
                    raise err.VerificationFailed(f"plan {plan_id} did not pass 3D verification")
                self._check_limits(rec)
                self._check_unchanged(rec)
                self.audit.append("approve", client=client, arm=rec.plan.arm, plan_id=plan_id,
                                  plan_hash=rec.plan.hash)
                self._transition(Event.APPROVE, f"plan {plan_id} approved by {client}")
                self._approved = plan_id
                return PlanStatus(plan=rec.plan, latest_for_arm=True, approved=True)

    def execute(self, plan_id: str, client: str = "anonymous") -> ExecutionStarted:
        """Start the approved plan after re-checking limits and the robot state."""
        with self._lock:
            rec = self._plans.get(plan_id)
            arm = rec.plan.arm if rec else None
            with self._command("execute", client, arm, plan_id,
                               rec.plan.hash if rec else None):
                rec = self._get(plan_id)
                self._require(Event.EXECUTE)
                if self._approved != plan_id:
                    raise err.NotApproved(
                        f"plan {plan_id} is not the approved plan (approved: {self._approved})")
                self._check_limits(rec)
                self._check_unchanged(rec)
                self.audit.append("execute_start", client=client, arm=arm, plan_id=plan_id,
                                  plan_hash=rec.plan.hash,
                                  detail={"duration_s": rec.plan.trajectory.duration_s})
                try:
                    exec_id = self.bridge.execute(rec.traj.times, rec.traj.positions,
                                                  rec.traj.joint_names)
                except BridgeError as exc:
                    raise err.BridgeRefused(f"the robot refused the trajectory: {exc}") from None
                timeout = self.options.lease_timeout_s
                now = time.monotonic()
                lease = _Lease(id=secrets.token_hex(16), execution_id=exec_id, plan_id=plan_id,
                               arm=rec.plan.arm, plan_hash=rec.plan.hash, client=client,
                               timeout=timeout, issued=now, deadline=now + timeout)
                self._lease = lease
                self._exec = (exec_id, plan_id)
                self._approved = None
                self._transition(Event.EXECUTE, f"executing plan {plan_id}")
                return ExecutionStarted(plan_id=plan_id, execution_id=exec_id,
                                        state=self._sm.state.value,
                                        duration_s=rec.plan.trajectory.duration_s,
                                        lease_id=lease.id, lease_timeout_s=timeout,
                                        lease_renew_interval_s=min(0.2, timeout / 3))

    # -- operator-presence lease ---------------------------------------------------------------
    def renew(self, lease_id: str, client: str = "anonymous") -> LeaseStatus:
        """Renew the running execution's lease (renewals themselves are not audit-logged).

        Raises:
            LeaseNotFound: no such lease was issued (or it was forgotten long ago).
            LeaseEnded: the lease expired (the motion is stopping) or its execution ended.
        """
        with self._lock:
            lease = self._lease
            with self._command("renew", client, lease.arm if lease else None,
                               lease.plan_id if lease else None):
                if lease is None or not secrets.compare_digest(lease.id, str(lease_id)):
                    why = self._ended_leases.get(str(lease_id))
                    if why is not None:
                        raise err.LeaseEnded(f"lease {lease_id} has ended: {why}; the state is "
                                             f"{self._sm.state.value}")
                    raise err.LeaseNotFound(f"no lease with id {lease_id!r}")
                now = time.monotonic()
                if not lease.expired and now > lease.deadline:
                    self._expire(lease, now)  # late: the deadline already passed
                if lease.expired:
                    raise err.LeaseEnded(f"lease {lease_id} expired; the motion is stopping")
                lease.deadline = now + lease.timeout
                lease.renewals += 1
                return LeaseStatus(lease_id=lease.id, plan_id=lease.plan_id,
                                   execution_id=lease.execution_id, timeout_s=lease.timeout,
                                   expires_in_s=lease.timeout, renewals=lease.renewals)

    def _expire(self, lease: _Lease, now: float) -> None:
        """Controlled stop because the lease ran out (service lock held)."""
        lease.expired = True
        self.bridge.stop()  # act first; the audit record follows
        since = now - (lease.deadline - lease.timeout)
        detail = {"cause": "lease_expired", "reason": LEASE_EXPIRED, "lease_id": lease.id,
                  "lease_client": lease.client, "timeout_s": lease.timeout,
                  "since_last_renewal_s": round(since, 4), "renewals": lease.renewals,
                  "during_execution": True, "state": self._sm.state.value}
        log.warning("execution %s: %s (%.3f s without renewal)", lease.execution_id,
                    LEASE_EXPIRED, since)
        try:
            self.audit.append("stop", client="system", arm=lease.arm, plan_id=lease.plan_id,
                              plan_hash=lease.plan_hash, detail=detail)
        finally:
            self._publish({"kind": "lease_expired", "lease_id": lease.id,
                           "plan_id": lease.plan_id, "execution_id": lease.execution_id,
                           "reason": LEASE_EXPIRED, "since_last_renewal_s": round(since, 4)})

    def _watch_leases(self) -> None:
        period = 1.0 / self.options.lease_check_hz
        while not self._quit.wait(period):
            try:
                with self._lock:
                    lease = self._lease
                    now = time.monotonic()
                    if (lease is not None and not lease.expired and not lease.stop_requested
                            and now > lease.deadline):
                        self._expire(lease, now)
            except Exception:  # keep watching; the bridge stop came first in _expire
                log.exception("lease watchdog")

    def _end_lease(self, execution_id: int, why: str) -> _Lease | None:
        """Retire the lease of ``execution_id`` (service lock held); returns it."""
        lease = self._lease
        if lease is None or lease.execution_id != execution_id:
            return None
        self._lease = None
        self._ended_leases[lease.id] = "expired" if lease.expired else why
        while len(self._ended_leases) > _MAX_ENDED_LEASES:
            self._ended_leases.popitem(last=False)
        return lease

    def progress(self) -> dict[str, Any] | None:
        """The running execution: plan id, execution id, t and duration [s]; None when idle."""
        with self._lock:
            if self._exec is None:
                return None
            exec_id, plan_id = self._exec
            rec = self._plans.get(plan_id)
            duration = rec.plan.trajectory.duration_s if rec else 0.0
            issued = self._lease.issued if self._lease else time.monotonic()
        bp = self.bridge.progress()
        if bp is not None and bp.execution_id == exec_id:
            t, duration, stopping = bp.t, bp.duration, bp.stopping
        else:
            t, stopping = min(time.monotonic() - issued, duration), False
        return {"plan_id": plan_id, "execution_id": exec_id, "t": t, "duration": duration,
                "stopping": stopping}

    # -- stop / e-stop -------------------------------------------------------------------------
    def stop(self, client: str = "anonymous") -> CommandResult:
        """Controlled stop (always accepted); withdraws an approval when nothing moves."""
        self.bridge.stop()  # act first: decelerate within one control period
        with self._lock:
            executing = self._exec is not None
            if self._lease is not None:
                self._lease.stop_requested = True
            self.audit.append("stop", client=client,
                              detail={"during_execution": executing,
                                      "state": self._sm.state.value})
            if not executing:
                self._transition(Event.STOP, f"stop by {client}")
                self._approved = None
            return CommandResult(state=self._sm.state.value,
                                 detail="decelerating to rest" if executing else "nothing moving")

    def estop(self, client: str = "anonymous") -> CommandResult:
        """Immediate halt of every arm, latched until reset_estop() (always accepted)."""
        self.bridge.estop()  # act first, before any lock of the service
        with self._lock:
            self.audit.append("estop", client=client, detail={"state": self._sm.state.value})
            self._transition(Event.ESTOP, f"e-stop by {client}")
            self._approved = None
            self._current = None
            return CommandResult(state=self._sm.state.value, detail="all arms halted, latched")

    def reset_estop(self, client: str = "anonymous") -> CommandResult:
        """Release the e-stop latch (the robot stays where it halted); plans must be redone."""
        with self._lock, self._command("reset_estop", client):
            self._require(Event.RESET_ESTOP)
            self.audit.append("reset", client=client, detail={"what": "estop"})
            self.bridge.reset_estop()
            self._transition(Event.RESET_ESTOP, f"e-stop reset by {client}")
            # A fault latched before or during the e-stop outlives it (the e-stop latch only
            # masked it): the service must not report IDLE and accept plans while the bridge
            # still holds the fault.
            faults = self.bridge.faults()
            if faults:
                self._transition(Event.FAULT, faults[-1].reason)
                return CommandResult(state=self._sm.state.value,
                                     detail="e-stop released; a fault is still latched: "
                                     "reset the fault")
            return CommandResult(state=self._sm.state.value, detail="e-stop released; re-plan")

    def reset_fault(self, client: str = "anonymous") -> CommandResult:
        """Clear a latched fault (refused while its cause is present)."""
        with self._lock, self._command("reset_fault", client):
            self._require(Event.RESET_FAULT)
            try:
                self.bridge.reset_fault()
            except BridgeError as exc:
                raise err.BridgeRefused(str(exc)) from None
            self.audit.append("reset", client=client, detail={"what": "fault"})
            self._transition(Event.RESET_FAULT, f"fault reset by {client}")
            return CommandResult(state=self._sm.state.value, detail="fault cleared; re-plan")

    # -- state ---------------------------------------------------------------------------------
    def state(self) -> RobotState:
        """The service state and all joints."""
        with self._lock:
            snap = self._sm.snapshot()
            js = self.bridge.read_state()
            return RobotState(
                state=snap.state.value, reason=snap.reason,
                last_event=snap.event.value if snap.event else None,
                positions=dict(js.positions), velocities=dict(js.velocities),
                moving=js.moving, estop_latched=js.estop_latched,
                fault=js.fault.reason if js.fault else None,
                latest_plans=dict(self._latest), approved_plan=self._approved,
                executing_plan=self._exec[1] if self._exec else None,
                passive=dict(self._passive))

    def current_state(self) -> str:
        """The state machine's state (no service lock; for telemetry)."""
        return self._sm.state.value

    def wait_until(self, predicate: Callable[[RobotState], bool], timeout: float) -> RobotState:
        """Poll state() until predicate holds or timeout [s] passes (for tools and tests)."""
        deadline = time.monotonic() + timeout
        while True:
            st = self.state()
            if predicate(st) or time.monotonic() > deadline:
                return st
            time.sleep(0.01)

    # -- bridge events -------------------------------------------------------------------------
    def _on_bridge_event(self, event: BridgeEvent) -> None:
        try:
            if event.kind is EventKind.EXECUTION_ENDED and event.result is not None:
                self._on_execution_ended(event)
            elif event.kind is EventKind.FAULT and event.execution_id is None:
                with self._lock:
                    self.audit.append("fault", client="system",
                                      detail={"reason": event.reason})
                    self._sm.transition(Event.FAULT, event.reason)
        except Exception:  # never let bookkeeping break the bridge's loop
            log.exception("handling bridge event %s failed", event.kind)

    def _on_execution_ended(self, event: BridgeEvent) -> None:
        result = event.result
        assert result is not None
        with self._lock:
            if self._exec is None or self._exec[0] != result.execution_id:
                return
            _, plan_id = self._exec
            rec = self._plans.get(plan_id)
            self._exec = None
            lease = self._end_lease(result.execution_id, f"execution ended ({result.outcome})")
            reason = result.reason
            if lease is not None and lease.expired and result.outcome is Outcome.STOPPED:
                reason = LEASE_EXPIRED
            self.audit.append("execute_end", client="system",
                              arm=rec.plan.arm if rec else None, plan_id=plan_id,
                              plan_hash=rec.plan.hash if rec else None,
                              detail={"outcome": result.outcome.value, "reason": reason})
            if result.outcome is Outcome.FAULT:
                self.audit.append("fault", client="system", arm=rec.plan.arm if rec else None,
                                  plan_id=plan_id, detail={"reason": result.reason})
            try:
                self._sm.transition(_OUTCOME_EVENT[result.outcome], reason)
            except IllegalTransition:
                log.info("execution %s ended (%s) in state %s", result.execution_id,
                         result.outcome, self._sm.state)


def client_name(raw: str | None, host: str | None) -> str:
    """A printable client name for the audit log (header value or host)."""
    name = (raw or "").strip()[:64]
    if name and name.isprintable():
        return name
    return f"client@{host or 'unknown'}"

