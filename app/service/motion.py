"""MotionService: plan -> approve -> execute, with stop, e-stop and an audit log.

The robot is commanded through the control process (app.control): the service holds a
ControlClient, whose reads come from shared memory and whose stop, e-stop and renewals have a
pipe of their own. The service's jobs are the operator's side: the state machine, the plan
store (app.service.plan_store), the approval bound to the plan's hash and to the stop count,
the lease's owner (app.service.leases), keep-out zones and the audit trail. Planning runs in
worker processes (app.service.planning.PlannerPool); the service only gathers the inputs under
its lock and records the result under it.

Thread safety. One re-entrant lock (``_lock``) guards the state machine, the plan store, the
zones and the execution bookkeeping; nothing slow runs under it (no planning, no waiting on
the robot), only audit appends. ``stop()`` and ``estop()`` reach the control process before
they take it (``act_stop`` / ``act_estop``), so they act at once even while the lock is busy.

The STOP/EXECUTE race. ``approve`` records the control process's stop count; ``execute``
hands it to the control process, which refuses to start the motion when a stop was accepted
since (StopRequested), and otherwise starts it under the same lock a stop takes: a stop is
never lost between the approval and the motion, and the lease watchdog (in the control
process) stays armed until the arm is at rest.

Events. State changes and lease expiries are delivered to event listeners (the telemetry hub)
as small dicts, on the thread that caused them; listeners must be quick and thread-safe.

Audit. Every command is appended to the AuditLog before it is acknowledged; a refused command
is appended as ``"refused"`` with the reason, then raised. Refused lease renewals are the one
exception (app.service.refusals): at most one record per client, error and second, with the
count, the rest folded into a summary record a second later. Zone changes are logged as
``"zone"``.

Keep-out zones (robot_description/zones.py) are obstacles for every plan and part of the plan hash:
a plan made before a zone was added or removed is stale at approve and execute.

Units: SI inside (m, rad, s). Every answer is a frozen dataclass in SI (app.service.results:
MotionPlan, PlanStanding, TrajectorySamples, PlanSearch, RobotSnapshot, StartedExecution,
LeaseRenewal, CommandOutcome); the HTTP API converts them to degrees and millimetres
(app.api.convert). The two other places with degrees and millimetres are the inputs a plan
request brings (the goal models of app.service.models and ``clearance_mm``, converted in
app.service.planning) and the audit records, whose ``_deg`` / ``_mm`` fields are converted here
(app.core.units).
"""

from __future__ import annotations

import logging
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

from app.audit import AuditLog
from app.bridge.base import BridgeEvent, EventKind, Outcome
from app.bridge.errors import BridgeError
from app.control import ControlClient, ControlLost, LeaseUnknown, StopRequested
from app.core.units import chosen_mm, deg, mm
from app.motion.state_machine import (
    Event,
    IllegalTransition,
    MotionStateMachine,
    State,
    illegal_reason,
)
from app.recordings.recorder import Recorder, RecordingStart, jsonable
from app.service import errors as err
from app.service.envelope import Envelope
from app.service.leases import Lease, LeaseBook
from app.service.models import ElbowChoice, Goal
from app.service.options import ServiceOptions
from app.service.plan_store import Approval, PlanRecord, PlanStore
from app.service.planning import PlanComputer, PlanInputs, PlannerPool, zones_digest
from app.service.refusals import RefusalLimiter, log_refused_renewal, write_summaries
from app.service.results import (
    CommandOutcome,
    JointKind,
    LeaseRenewal,
    MotionPlan,
    PlanSearch,
    PlanStanding,
    RobotSnapshot,
    StartedExecution,
    TrajectorySamples,
)
from app.service.zone_store import ZoneStore, ZoneStoreError
from robot_description.errors import RobotDescriptionError
from robot_description.parameters import ArmParams, RobotParams
from robot_description.zones import MAX_ZONES, Zone, ZoneList, ZoneSpec

log = logging.getLogger(__name__)

__all__ = ["LEASE_EXPIRED", "Caller", "MotionService", "ServiceOptions", "client_name"]

_OUTCOME_EVENT = {
    Outcome.DONE: Event.FINISHED,
    Outcome.STOPPED: Event.STOP,
    Outcome.FAULT: Event.FAULT,
    Outcome.ESTOP: Event.ESTOP,
}

LEASE_EXPIRED = "operator lease expired"
"""The state machine's reason when a motion was stopped because its lease ran out."""

SERVICE_SILENT = "motion service heartbeat lost"
"""The reason when the control process stopped a motion because the service went silent."""

EventListener = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class Caller:
    """Who sent a command.

    Attributes:
        name: The audit-log name (a named token's owner, else the client's label).
        identity: A digest of the bearer token: the owner of the leases it starts.
    """

    name: str
    identity: str


class MotionService:
    """The robot's motion service (see the module docstring).

    Args:
        params: The robot parameters.
        control: The connected control-process client (the robot).
        audit: The audit log.
        passive: Values of the passive joints [m or rad] (hand-set; the bridge does not
            report them); missing ones are 0.
        options: Service options.
        planner_pool: Where plans are computed (default: ``options.plan_workers`` worker
            processes).
        recovery: Why the previous run ended uncleanly (app.service.recovery), or None: the
            service then starts in RECOVERY and refuses plans until ``acknowledge()``.
        zone_store: Where the keep-out zones persist (None: in memory only).
        zones: The zones restored from ``zone_store`` at start.
    """

    def __init__(self, params: RobotParams, control: ControlClient, audit: AuditLog,
                 passive: Mapping[str, float] | None = None,
                 options: ServiceOptions | None = None,
                 planner_pool: PlannerPool | None = None,
                 recovery: str | None = None,
                 zone_store: ZoneStore | None = None,
                 zones: tuple[Zone, ...] = (),
                 recorder: Recorder | None = None) -> None:
        self.params = params
        self.recorder = recorder  # every execution as an MCAP file (app.recordings)
        self.control = control
        self.audit = audit
        self.options = options or ServiceOptions()
        self._passive = {j.name: float((passive or {}).get(j.name, 0.0))
                         for a in params.arms.values() for j in a.joints if j.passive}
        self._pool = planner_pool or PlannerPool(params, self.options,
                                                 self.options.plan_workers)
        self._lock = threading.RLock()
        self._recovery = recovery
        self._sm = (MotionStateMachine(State.RECOVERY, recovery) if recovery
                    else MotionStateMachine())
        self._store = PlanStore(self.options.max_plans, self.options.search_footprints)
        self._exec: tuple[int, str] | None = None  # (execution id, plan id)
        # The envelope GET /api/state reports needs the meshes' radii: a checker of its own
        # (planning keeps its own in the workers).
        self._envelope_computer = PlanComputer(params, self.options)
        self._envelope_lock = threading.Lock()
        self._envelope_cache: tuple[tuple[float, ...], dict[str, Envelope]] | None = None
        self._leases = LeaseBook()
        self._refusals = RefusalLimiter()
        self._event_listeners: list[EventListener] = []
        self._zones: OrderedDict[str, Zone] = OrderedDict((z.id, z) for z in zones)
        self._zone_store = zone_store
        self._sm.add_observer(self._on_state_change)
        self._remove_listener = control.add_listener(self._on_bridge_event)
        control.add_control_listener(self._on_control_event)
        self._quit = threading.Event()
        self._flusher = threading.Thread(target=self._flush_refusals, name="refusal-flush",
                                         daemon=True)
        self._flusher.start()

    def close(self) -> None:
        """Stop the planning workers and stop listening to the robot (the caller closes the
        control client and the audit log)."""
        self._quit.set()
        self._flusher.join(timeout=2.0)
        self._write_refusal_summaries()
        self._pool.close()
        self._remove_listener()
        if self.recorder is not None:
            self.recorder.close()

    def _flush_refusals(self) -> None:
        while not self._quit.wait(0.5):
            try:
                self._write_refusal_summaries()
            except Exception:  # the audit log failing here must not end the flusher
                log.exception("writing refused-renewal summaries failed")

    def _write_refusal_summaries(self) -> None:
        write_summaries(self._refusals, self.audit)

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
            if not isinstance(exc, err.PlannerBusy):  # not a refusal: come back later
                self.audit.append("refused", client=client, arm=arm, plan_id=plan_id,
                                  plan_hash=plan_hash or None,
                                  detail={"command": kind, "error": exc.code,
                                          "reason": exc.message})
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

    def _require_control(self) -> None:
        lost = self.control.lost
        if lost is not None:
            raise err.ControlUnavailable(f"{lost.reason}; nothing can be commanded: restart "
                                         "the service")

    def _arm(self, arm: str) -> ArmParams:
        try:
            return self.params.arm(arm)
        except RobotDescriptionError as exc:
            raise err.InvalidGoal(str(exc)) from None

    def _check_unchanged(self, rec: PlanRecord) -> None:
        """Raise StalePlan when the zones changed or any active joint moved since planning."""
        if rec.tracking != self.control.tracking_limits().digest():
            raise err.StalePlan(
                f"plan {rec.plan.id} is stale: the bridge's following-error windows changed "
                "since planning (its tracking envelope no longer holds); re-plan")
        if rec.zones != zones_digest(tuple(self._zones.values())):
            raise err.StalePlan(
                f"plan {rec.plan.id} is stale: the keep-out zones changed since planning; "
                "re-plan")
        now = self.control.read_state()
        tol = self.options.state_tolerance
        for name, then in rec.state.items():
            cur = float(now.positions[name])
            if abs(cur - then) > tol:
                raise err.StalePlan(
                    f"plan {rec.plan.id} is stale: {name} moved from {then:.6g} to {cur:.6g} "
                    f"(tolerance {tol:g}) since planning; re-plan")
        if now.moving:
            raise err.StalePlan(f"plan {rec.plan.id}: the robot is moving; wait and re-plan")
        # The start of the full path: every joint the trajectory drives (J1..J6, all of which
        # may move along it) must be where its first sample is, not only J2 and J3.
        start = rec.traj.positions[0]
        for c, name in enumerate(rec.traj.joint_names):
            cur = float(now.positions[name])
            if abs(cur - float(start[c])) > tol:
                raise err.StalePlan(
                    f"plan {rec.plan.id} is stale: its path starts at {name} = "
                    f"{float(start[c]):.6g}, the robot is at {cur:.6g} (tolerance {tol:g}); "
                    "re-plan")

    def _check_limits(self, rec: PlanRecord) -> None:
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

    # -- planning ------------------------------------------------------------------------------
    def plan(self, arm: str, goal: Goal, velocity_scale: float = 0.25,
             clearance_mm: float | None = None, client: str = "anonymous",
             elbow: ElbowChoice = "auto") -> MotionPlan:
        """Plan, time-parameterise and 3D-verify a motion of ``arm`` to ``goal`` (on a worker).

        ``goal`` is the request's goal model (degrees and metres), ``clearance_mm`` the
        requested margin [mm] (None: the clearance ladder) and ``elbow`` the elbow branches a
        pose or position goal may use; the plan comes back in SI.

        Raises:
            ServiceError subclasses (InvalidGoal, GoalUnreachable, StartInCollision,
            GoalInCollision, NoPathFound, VerificationFailed, IllegalState, StalePlan;
            PlannerBusy, not audit-logged, when every worker is busy).
        """
        with self._command("plan", client, arm):
            return self._plan(arm, goal, velocity_scale, clearance_mm, client, elbow)

    def check_planner_free(self) -> None:
        """Raise PlannerBusy at once when every planning worker is busy (no lock, no log)."""
        self._pool.check_free()

    def _plan(self, arm_name: str, goal: Goal, velocity_scale: float,
              clearance_mm: float | None, client: str,
              elbow: ElbowChoice = "auto") -> MotionPlan:
        arm = self._arm(arm_name)
        with self._lock:
            self._require_control()
            self._require(Event.PLAN)
            snap = self.control.read_state()
            if snap.moving:
                raise err.IllegalState("the robot is moving; plan when it is at rest")
            zones = tuple(self._zones.values())
        active = {k: float(v) for k, v in snap.positions.items()}
        out = self._pool.compute(PlanInputs(arm.name, goal, velocity_scale, clearance_mm,
                                            active, dict(self._passive), zones,
                                            self.control.tracking_limits(),
                                            self.options.calibration_margin_m, elbow))
        plan = out.plan
        with self._lock:
            self._require(Event.PLAN)
            now = self.control.read_state()
            moved = [n for n, v in active.items()
                     if abs(now.positions[n] - v) > self.options.state_tolerance]
            if moved or now.moving:
                raise err.StalePlan(f"the robot moved while planning ({moved}); re-plan")
            if tuple(self._zones.values()) != zones:
                raise err.StalePlan("the keep-out zones changed while planning; re-plan")
            self.audit.append("plan", client=client, arm=arm.name, plan_id=plan.id,
                              plan_hash=plan.hash, detail={
                                  "goal_deg": [deg(q) for q in plan.goal_rad],
                                  "goal_joints": dict(plan.goal_joints),
                                  "branch": out.branch,
                                  "wrist": plan.wrist,
                                  "elbow": elbow,
                                  "clearance_mm": chosen_mm(plan.clearance_margin_m),
                                  "velocity_scale": velocity_scale,
                                  "duration_s": plan.trajectory.duration_s,
                                  "min_clearance_mm":
                                      mm(plan.verification.min_cross_arm_clearance_m),
                                  "zones": len(zones)})
            self._transition(Event.PLAN, f"plan {plan.id} for the {arm.name} arm")
            self._store.add(PlanRecord(plan, out.traj, dict(active), zones_digest(zones),
                                       self.control.tracking_limits().digest()), out.footprint)
        return plan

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
            self._persist_zones((*self._zones.values(), zone), client)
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
            self._persist_zones(tuple(z for z in self._zones.values() if z.id != zone_id),
                                client)
            del self._zones[zone_id]
            return zone

    def _persist_zones(self, zones: tuple[Zone, ...], client: str) -> None:
        """Write the zones file (service lock held); a failure is logged and refused, and the
        zones in effect stay as they were."""
        if self._zone_store is None:
            return
        try:
            self._zone_store.save(zones)
        except ZoneStoreError as exc:
            self.audit.append("error", client=client, detail={
                "what": "zones not stored; the change did not take effect",
                "reason": str(exc)})
            raise err.ZoneStoreFailed(f"the keep-out zones could not be stored: {exc}") \
                from None

    @property
    def passive_state(self) -> dict[str, float]:
        """The hand-set passive joint values [rad or m]."""
        return dict(self._passive)

    # -- approve / execute ---------------------------------------------------------------------
    def get_plan(self, plan_id: str) -> PlanStanding:
        """A plan with its standing (latest for its arm, approved)."""
        with self._lock:
            rec = self._store.get(plan_id)
            return PlanStanding(plan=rec.plan,
                                latest_for_arm=self._store.latest.get(rec.plan.arm) == plan_id,
                                approved=self._store.approved == plan_id)

    def trajectory(self, plan_id: str, max_samples: int = 500) -> TrajectorySamples:
        """A plan's sampled trajectory, decimated to at most ``max_samples`` (>= 2) samples
        (waypoint instants and the last sample always kept), in rad (revolute) and m (lift)."""
        with self._lock:
            rec = self._store.get(plan_id)
        traj = rec.traj
        k = traj.times.size
        keep = np.unique(np.concatenate([
            np.linspace(0, k - 1, min(k, max(2, max_samples))).round().astype(int),
            np.searchsorted(traj.times, traj.waypoint_times).clip(0, k - 1)]))
        kinds: tuple[JointKind, ...] = tuple(self._arm(traj.arm).joint(n).kind
                                             for n in traj.joint_names)
        return TrajectorySamples(plan_id=plan_id, joint_names=traj.joint_names,
                                 joint_kinds=kinds, times_s=traj.times[keep],
                                 positions=traj.positions[keep])

    def search_footprint(self, plan_id: str) -> PlanSearch:
        """Where the planner's search went for plan ``plan_id``: the cells it expanded and
        the corridor it used (app.service.results.PlanSearch).

        Raises:
            PlanNotFound: no such plan.
            FootprintUnavailable: the plan's footprint is not kept.
        """
        with self._lock:
            rec = self._store.get(plan_id)
            fp = self._store.footprint(plan_id)
        if fp is None:
            kept = self.options.search_footprints
            why = ("this service records no search footprints (search_footprints = 0)"
                   if kept == 0 else
                   f"only the latest {kept} plans keep theirs; plan again to see it")
            raise err.FootprintUnavailable(
                f"the search footprint of plan {plan_id} is not available: {why}")
        plan = rec.plan
        return PlanSearch(plan_id=plan_id, arm=plan.arm,
                          clearance_margin_m=plan.clearance_margin_m,
                          expanded_total=plan.planner.expanded, footprint=fp)

    def approve(self, plan_id: str, plan_hash: str, client: str = "anonymous") -> PlanStanding:
        """Approve the latest, verified plan whose hash the client echoes."""
        with self._lock:
            found = self._store.find(plan_id)
            arm = found.plan.arm if found else None
            with self._command("approve", client, arm, plan_id, plan_hash):
                rec = self._store.get(plan_id)
                # The state comes first: after an e-stop or fault reset (IDLE) or while a
                # motion runs, the refusal must name the state, not claim a later plan exists.
                self._require(Event.APPROVE)
                if self._store.latest.get(rec.plan.arm) != plan_id:
                    raise err.PlanSuperseded(
                        f"plan {plan_id} is not the latest plan for the {rec.plan.arm} arm "
                        f"(latest: {self._store.latest.get(rec.plan.arm)})")
                if self._store.current != plan_id:
                    raise err.PlanSuperseded(
                        f"plan {plan_id} was superseded by a later plan ({self._store.current}); "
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
                self._store.approval = Approval(plan_id, self.control.stop_epoch())
                return PlanStanding(plan=rec.plan, latest_for_arm=True, approved=True)

    def execute(self, plan_id: str, caller: Caller | str = "anonymous") -> StartedExecution:
        """Start the approved plan after re-checking limits and the robot state; its lease is
        renewable by ``caller``'s identity only."""
        if isinstance(caller, str):
            caller = Caller(caller, caller)
        client = caller.name
        with self._lock:
            found = self._store.find(plan_id)
            arm = found.plan.arm if found else None
            with self._command("execute", client, arm, plan_id,
                               found.plan.hash if found else None):
                rec = self._store.get(plan_id)
                self._require_control()
                self._require(Event.EXECUTE)
                approval = self._store.approval
                if approval is None or approval.plan_id != plan_id:
                    raise err.NotApproved(
                        f"plan {plan_id} is not the approved plan (approved: "
                        f"{self._store.approved})")
                self._check_limits(rec)
                self._check_unchanged(rec)
                duration = rec.plan.trajectory.duration_s
                recording = (self.recorder.name_for(plan_id) if self.recorder is not None
                             else None)
                detail: dict[str, Any] = {"duration_s": duration}
                if recording is not None:
                    detail["recording"] = recording
                self.audit.append("execute_start", client=client, arm=arm, plan_id=plan_id,
                                  plan_hash=rec.plan.hash, detail=detail)
                timeout = self.options.lease_timeout_s
                try:
                    exec_id = self.control.execute(
                        rec.traj.times, rec.traj.positions, rec.traj.joint_names,
                        lease_timeout=timeout, expected_epoch=approval.stop_epoch,
                        tag={"plan_id": plan_id, "arm": arm, "plan_hash": rec.plan.hash})
                except (BridgeError, ValueError) as exc:
                    self._store.withdraw()
                    outcome = "not_started"
                    error: err.ServiceError = err.BridgeRefused(
                        f"the robot refused the trajectory: {exc}")
                    if isinstance(exc, StopRequested):
                        error = err.StopRequested(
                            f"plan {plan_id} was not started: {exc}; approve it again")
                    elif isinstance(exc, ControlLost):
                        error = err.ControlUnavailable(str(exc))
                    self.audit.append("execute_end", client="system", arm=arm, plan_id=plan_id,
                                      plan_hash=rec.plan.hash,
                                      detail={"outcome": outcome, "reason": error.message})
                    raise error from None
                if recording is not None:
                    self._begin_recording(recording, exec_id, rec, client)
                lease = self._leases.issue(exec_id, plan_id, rec.plan.arm, rec.plan.hash,
                                           client, caller.identity, timeout)
                self._exec = (exec_id, plan_id)
                self._store.withdraw()
                self._transition(Event.EXECUTE, f"executing plan {plan_id}")
                return StartedExecution(plan_id=plan_id, execution_id=exec_id,
                                        state=self._sm.state.value, duration_s=duration,
                                        lease_id=lease.id, lease_timeout_s=timeout,
                                        lease_renew_interval_s=min(0.2, timeout / 3))

    def _begin_recording(self, name: str, exec_id: int, rec: PlanRecord, client: str) -> None:
        """Start the MCAP recording of this execution (never raises: a recording that
        cannot be written is logged, and the motion goes on)."""
        assert self.recorder is not None
        try:
            now = dict(self.control.read_state().positions)
            scene = {"joints": now, "passive": dict(self._passive),
                     "zones": [z.model_dump(mode="json") for z in self._zones.values()],
                     "moving_arm": rec.plan.arm, "client": client}
            self.recorder.begin(name, RecordingStart(
                execution_id=exec_id, plan_id=rec.plan.id, plan_hash=rec.plan.hash,
                arm=rec.plan.arm, joint_names=tuple(rec.traj.joint_names),
                plan=jsonable(rec.plan), scene=scene, planned_times=rec.traj.times,
                planned_positions=rec.traj.positions, planned_velocities=rec.traj.velocities))
        except Exception:
            log.exception("execution %s: the recording %s was not started", exec_id, name)

    # -- operator-presence lease ---------------------------------------------------------------
    def renew(self, lease_id: str, caller: Caller | str = "anonymous") -> LeaseRenewal:
        """Renew the running execution's lease (accepted renewals are not audit-logged).

        Raises:
            LeaseNotFound: no such lease was issued (or it was forgotten long ago).
            LeaseForbidden: the lease belongs to another identity.
            LeaseEnded: the lease expired (the motion is stopping) or its execution ended.
        """
        if isinstance(caller, str):
            caller = Caller(caller, caller)
        lease, why = self._leases.find(lease_id)
        try:
            if lease is None:
                if why is not None:
                    raise err.LeaseEnded(f"lease {lease_id} has ended: {why}; the state is "
                                         f"{self._sm.state.value}")
                raise err.LeaseNotFound(f"no lease with id {lease_id!r}")
            if lease.owner != caller.identity:
                raise err.LeaseForbidden(
                    f"lease {lease_id} belongs to the client that started the execution "
                    f"({lease.client}); only its token can renew it")
            try:
                deadline = self.control.renew(lease.execution_id)
            except LeaseUnknown:
                raise err.LeaseEnded(f"lease {lease_id} expired; the motion is stopping") \
                    from None
            except BridgeError as exc:
                raise err.ControlUnavailable(str(exc)) from None
        except err.ServiceError as exc:
            log_refused_renewal(self._refusals, self.audit, caller.name, exc.code, exc.message,
                                lease.arm if lease else None, lease.plan_id if lease else None)
            raise
        renewals = self._leases.renewed(lease)
        return LeaseRenewal(lease_id=lease.id, plan_id=lease.plan_id,
                            execution_id=lease.execution_id, timeout_s=lease.timeout,
                            expires_in_s=max(0.0, deadline - time.monotonic()),
                            renewals=renewals)

    def start_lease_clock(self, lease_id: str) -> None:
        """Restart the lease's clock now that the execute answer carrying it has been sent.

        The control process arms the lease when the motion starts, but the client learns the
        lease id only from the answer, which a loaded service may take a few hundred ms to
        send: that time came off the client's first renewal interval (a 561 ms gap was
        measured against the 0.6 s lease). Called after the answer is written, so a service
        that cannot answer never extends a lease. Never raises: a lease that has ended stays
        ended.
        """
        lease, _ = self._leases.find(lease_id)
        if lease is None:
            return
        try:
            self.control.renew(lease.execution_id)
        except (LeaseUnknown, BridgeError) as exc:
            log.info("lease %s: clock not restarted after the answer (%s)", lease_id, exc)

    def progress(self) -> dict[str, Any] | None:
        """The running execution: plan id, execution id, t and duration [s]; None when idle
        (no service lock: the telemetry sampler calls it)."""
        current = self._exec
        if current is None:
            return None
        exec_id, plan_id = current
        rec = self._store.find(plan_id)
        duration = rec.plan.trajectory.duration_s if rec else 0.0
        bp = self.control.progress()
        if bp is not None and bp.execution_id == exec_id:
            t, duration, stopping = bp.t, bp.duration, bp.stopping
        else:
            lease = self._leases.current()
            issued = lease.issued if lease else time.monotonic()
            t, stopping = min(time.monotonic() - issued, duration), False
        return {"plan_id": plan_id, "execution_id": exec_id, "t": t, "duration": duration,
                "stopping": stopping}

    # -- stop / e-stop -------------------------------------------------------------------------
    def act_stop(self) -> tuple[bool, int]:
        """The controlled stop itself (no lock, no log): (a motion was running, its id)."""
        try:
            return self.control.stop_reporting()
        except BridgeError as exc:
            raise err.ControlUnavailable(f"the stop could not reach the robot: {exc}") \
                from None

    def record_stop(self, client: str, acted: tuple[bool, int]) -> CommandOutcome:
        """Log the stop ``act_stop`` made and update the state; the answer. The record is
        written before the service lock is taken: nothing the lock's holders do delays it."""
        executing = self._exec is not None or acted[0]
        self.audit.append("stop", client=client,
                          detail={"during_execution": executing,
                                  "state": self._sm.state.value})
        state = self.settle_stop(client)
        return CommandOutcome(state=state.value,
                              detail="decelerating to rest" if executing else "nothing moving")

    def settle_stop(self, client: str) -> State:
        """The state machine's side of a stop already made and logged (here, or by the front
        door, app.gateway): with nothing moving, STOP and the approval withdrawn; the state."""
        if self.recorder is not None:
            self.recorder.event("stop", f"stop by {client}", {"client": client})
        with self._lock:
            if self._exec is None:
                self._transition(Event.STOP, f"stop by {client}")
                self._store.withdraw()
            return self._sm.state

    def stop(self, client: str = "anonymous") -> CommandOutcome:
        """Controlled stop (always accepted); withdraws an approval when nothing moves."""
        return self.record_stop(client, self.act_stop())

    def act_estop(self) -> tuple[bool, int]:
        """The e-stop itself (no lock, no log): (a motion was running, its id)."""
        try:
            return self.control.estop_reporting()
        except BridgeError as exc:
            raise err.ControlUnavailable(f"the e-stop could not reach the robot: {exc}") \
                from None

    def record_estop(self, client: str, acted: tuple[bool, int]) -> CommandOutcome:
        """Log the e-stop ``act_estop`` made and latch the state; the answer (the record is
        written before the service lock is taken)."""
        self.audit.append("estop", client=client, detail={"state": self._sm.state.value})
        state = self.settle_estop(client)
        return CommandOutcome(state=state.value, detail="all arms halted, latched")

    def settle_estop(self, client: str) -> State:
        """The state machine's side of an e-stop already made and logged (here, or by the
        front door): ESTOP, every plan and approval withdrawn; the state."""
        if self.recorder is not None:
            self.recorder.event("estop", f"e-stop by {client}", {"client": client})
        with self._lock:
            self._transition(Event.ESTOP, f"e-stop by {client}")
            self._store.withdraw(forget_current=True)
            return self._sm.state

    def add_lease_observer(self, observer: Callable[[str, Lease], None]) -> None:
        """Call ``observer("open" | "close", lease)`` when a lease is issued or retired
        (LeaseBook.add_observer)."""
        self._leases.add_observer(observer)

    def current_lease(self) -> Lease | None:
        """The running execution's lease, or None."""
        return self._leases.current()

    def note_renewal(self, lease_id: str) -> None:
        """Count a renewal the front door accepted (it renewed the control process's lease
        itself) in the lease's total."""
        lease, _ = self._leases.find(lease_id)
        if lease is not None:
            self._leases.renewed(lease)

    def add_state_observer(self, observer: Callable[[str], None]) -> None:
        """Call ``observer(state)`` after every transition of the state machine (on the
        transitioning thread; keep it short and non-blocking)."""
        self._sm.add_observer(lambda _old, new: observer(new.state.value))

    def estop(self, client: str = "anonymous") -> CommandOutcome:
        """Immediate halt of every arm, latched until reset_estop() (always accepted)."""
        return self.record_estop(client, self.act_estop())

    def reset_estop(self, client: str = "anonymous") -> CommandOutcome:
        """Release the e-stop latch (the robot stays where it halted); plans must be redone."""
        with self._lock, self._command("reset_estop", client):
            self._require(Event.RESET_ESTOP)
            self.audit.append("reset", client=client, detail={"what": "estop"})
            try:
                self.control.reset_estop()
            except BridgeError as exc:
                raise err.ControlUnavailable(str(exc)) from None
            self._transition(Event.RESET_ESTOP, f"e-stop reset by {client}")
            # A fault latched before or during the e-stop outlives it (the e-stop latch only
            # masked it): the service must not report IDLE and accept plans while the bridge
            # still holds the fault.
            try:
                faults = self.control.faults()
            except BridgeError as exc:
                raise err.ControlUnavailable(str(exc)) from None
            if faults:
                self._transition(Event.FAULT, faults[-1].reason)
                return CommandOutcome(state=self._sm.state.value,
                                      detail="e-stop released; a fault is still latched: "
                                      "reset the fault")
            self._resume_recovery()
            return CommandOutcome(state=self._sm.state.value, detail="e-stop released; re-plan")

    def acknowledge(self, client: str = "anonymous") -> CommandOutcome:
        """The operator checked the robot after an unclean end: leave RECOVERY."""
        with self._lock, self._command("acknowledge", client):
            self._require(Event.ACKNOWLEDGE)
            self.audit.append("acknowledge", client=client,
                              detail={"recovery": self._recovery})
            self._recovery = None
            self._transition(Event.ACKNOWLEDGE, f"recovery acknowledged by {client}")
            return CommandOutcome(state=self._sm.state.value,
                                  detail="recovery acknowledged; plan from the robot's state")

    def _resume_recovery(self) -> None:
        """After a reset to IDLE: back to RECOVERY while an unclean end waits (lock held)."""
        if self._recovery is not None and self._sm.state is State.IDLE:
            self._transition(Event.RESUME_RECOVERY, self._recovery)

    def reset_fault(self, client: str = "anonymous") -> CommandOutcome:
        """Clear a latched fault (refused while its cause is present)."""
        with self._lock, self._command("reset_fault", client):
            self._require(Event.RESET_FAULT)
            try:
                self.control.reset_fault()
            except BridgeError as exc:
                raise err.BridgeRefused(str(exc)) from None
            self.audit.append("reset", client=client, detail={"what": "fault"})
            self._transition(Event.RESET_FAULT, f"fault reset by {client}")
            self._resume_recovery()
            return CommandOutcome(state=self._sm.state.value, detail="fault cleared; re-plan")

    # -- state ---------------------------------------------------------------------------------
    def state(self) -> RobotSnapshot:
        """The service state and all joints."""
        with self._lock:
            js = self.control.read_state()
            if js.estop_latched and self._sm.state is not State.ESTOP:
                # Latched in the control process by a stop this service has not heard of yet
                # (the front door's notice is on its way): report what the robot is in.
                self._sm.transition(Event.ESTOP, "e-stop latched in the control process")
                self._store.withdraw(forget_current=True)
            snap = self._sm.snapshot()
            return RobotSnapshot(
                state=snap.state.value, reason=snap.reason,
                last_event=snap.event.value if snap.event else None,
                positions=dict(js.positions), velocities=dict(js.velocities),
                moving=js.moving, estop_latched=js.estop_latched,
                fault=js.fault.reason if js.fault else None,
                latest_plans=dict(self._store.latest), approved_plan=self._store.approved,
                executing_plan=self._exec[1] if self._exec else None,
                passive=dict(self._passive), recovery=self._recovery,
                envelopes=self._envelopes())

    def _envelopes(self) -> dict[str, Envelope]:
        """Each arm's tracking envelope [m] at the current joints (at the reporting speed);
        cached until a held joint (lift, wrist) moves."""
        js = self.control.read_state()
        # r2 and r3 depend on the lift and wrist only, not on J2 and J3: a (J2, J3) motion
        # does not invalidate the figures; one that moves the lift or wrist recomputes them.
        key = tuple(round(v, 6) for k, v in js.positions.items()
                    if not k.endswith(("_j2_shoulder", "_j3_elbow")))
        cached = self._envelope_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        state = {**{k: float(v) for k, v in js.positions.items()}, **self._passive}
        tracking = self.control.tracking_limits()
        with self._envelope_lock:
            out = {arm: self._envelope_computer.envelope(
                       arm, state, tracking, self.options.envelope_velocity_scale,
                       self.options.calibration_margin_m)
                   for arm in self.params.arms}
        self._envelope_cache = (key, out)
        return out

    def current_state(self) -> str:
        """The state machine's state (no service lock; for telemetry)."""
        return self._sm.state.value

    def wait_until(self, predicate: Callable[[RobotSnapshot], bool],
                   timeout: float) -> RobotSnapshot:
        """Poll state() until predicate holds or timeout [s] passes (for tools and tests)."""
        deadline = time.monotonic() + timeout
        while True:
            st = self.state()
            if predicate(st) or time.monotonic() > deadline:
                return st
            time.sleep(0.01)

    # -- events from the control process -------------------------------------------------------
    def _on_control_event(self, kind: str, detail: dict[str, Any]) -> None:
        try:
            if kind == "lease_expired":
                self._on_lease_expired(detail)
            elif kind == "service_silent":
                self.audit.append("stop", client="control", detail={
                    "cause": "service_heartbeat_lost", "reason": SERVICE_SILENT, **detail})
        except Exception:
            log.exception("handling control event %s failed", kind)

    def _on_lease_expired(self, detail: dict[str, Any]) -> None:
        lease = self._leases.expire(int(detail["execution_id"]))
        if lease is None:
            return
        since = float(detail["since_last_renewal_s"])
        if self.recorder is not None:
            self.recorder.event("lease_expired", LEASE_EXPIRED,
                                {"lease_id": lease.id, "since_last_renewal_s": since})
        log.warning("execution %s: %s (%.3f s without renewal)", lease.execution_id,
                    LEASE_EXPIRED, since)
        try:
            self.audit.append("stop", client="system", arm=lease.arm, plan_id=lease.plan_id,
                              plan_hash=lease.plan_hash, detail={
                                  "cause": "lease_expired", "reason": LEASE_EXPIRED,
                                  "lease_id": lease.id, "lease_client": lease.client,
                                  "timeout_s": lease.timeout,
                                  "since_last_renewal_s": round(since, 4),
                                  "renewals": lease.renewals, "during_execution": True,
                                  "state": self._sm.state.value})
        finally:
            self._publish({"kind": "lease_expired", "lease_id": lease.id,
                           "plan_id": lease.plan_id, "execution_id": lease.execution_id,
                           "reason": LEASE_EXPIRED, "since_last_renewal_s": round(since, 4)})

    def _on_bridge_event(self, event: BridgeEvent) -> None:
        try:
            if event.kind is EventKind.EXECUTION_ENDED and event.result is not None:
                self._on_execution_ended(event)
            elif event.kind is EventKind.FAULT and event.execution_id is None:
                if self.recorder is not None:
                    self.recorder.event("fault", event.reason, {})
                with self._lock:
                    self.audit.append("fault", client="system",
                                      detail={"reason": event.reason})
                    self._sm.transition(Event.FAULT, event.reason)
        except Exception:  # never let bookkeeping break event delivery
            log.exception("handling bridge event %s failed", event.kind)

    def _on_execution_ended(self, event: BridgeEvent) -> None:
        result = event.result
        assert result is not None
        with self._lock:
            if self._exec is None or self._exec[0] != result.execution_id:
                return
            _, plan_id = self._exec
            rec = self._store.find(plan_id)
            self._exec = None
            lease = self._leases.end(result.execution_id, f"execution ended ({result.outcome})")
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
            if self.recorder is not None:
                if result.outcome is Outcome.FAULT:
                    self.recorder.event("fault", result.reason, {})
                self.recorder.end(result.execution_id, result.outcome.value, reason or "")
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
