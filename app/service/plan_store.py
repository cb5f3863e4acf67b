"""PlanStore: the plans the service has made, which one is current, and which is approved.

Not thread-safe on its own: the motion service changes it under its lock.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from app.motion.trajectory import JointTrajectory
from app.service import errors as err
from app.service.results import MotionPlan
from planner.footprint import SearchFootprint


@dataclass(frozen=True)
class PlanRecord:
    """A plan with what the service needs to approve and execute it.

    Attributes:
        plan: The plan (SI; the API converts it for its answers).
        traj: Its sampled trajectory.
        state: The 18 active joints at planning time [m or rad].
        zones: Digest of the keep-out zones at planning time.
        tracking: The bridge's tracking limits at planning time (TrackingLimits.digest()).
    """

    plan: MotionPlan
    traj: JointTrajectory
    state: Mapping[str, float]
    zones: str = ""
    tracking: tuple[Any, ...] = ()


@dataclass(frozen=True)
class Approval:
    """The approved plan and the control process's stop count when it was approved (a stop
    accepted after it cancels the execute; app.control.core)."""

    plan_id: str
    stop_epoch: int


class PlanStore:
    """Plans by id (the oldest dropped beyond ``max_plans``), the latest per arm, the current
    plan (the one the state machine's PLANNED refers to) and the approval."""

    def __init__(self, max_plans: int = 200, max_footprints: int = 20) -> None:
        self._plans: OrderedDict[str, PlanRecord] = OrderedDict()
        self._max = max_plans
        self._footprints: OrderedDict[str, SearchFootprint] = OrderedDict()
        self._max_footprints = max_footprints
        self.latest: dict[str, str] = {}
        self.current: str | None = None
        self.approval: Approval | None = None

    def add(self, rec: PlanRecord, footprint: SearchFootprint | None = None) -> None:
        """Store a new plan: it becomes the latest for its arm and the current one; any
        approval is withdrawn. Its search ``footprint`` is kept for the latest
        ``max_footprints`` plans only."""
        self._plans[rec.plan.id] = rec
        while len(self._plans) > self._max:
            self._footprints.pop(self._plans.popitem(last=False)[0], None)
        if footprint is not None and self._max_footprints > 0:
            self._footprints[rec.plan.id] = footprint
            while len(self._footprints) > self._max_footprints:
                self._footprints.popitem(last=False)
        self.latest[rec.plan.arm] = rec.plan.id
        self.current = rec.plan.id
        self.approval = None

    def get(self, plan_id: str) -> PlanRecord:
        """The plan ``plan_id``.

        Raises:
            PlanNotFound: no such plan (or it was dropped long ago).
        """
        rec = self._plans.get(plan_id)
        if rec is None:
            raise err.PlanNotFound(f"no plan with id {plan_id!r}")
        return rec

    def footprint(self, plan_id: str) -> SearchFootprint | None:
        """The search footprint of plan ``plan_id``, or None when it is not kept."""
        return self._footprints.get(plan_id)

    def find(self, plan_id: str) -> PlanRecord | None:
        """The plan ``plan_id`` or None."""
        return self._plans.get(plan_id)

    @property
    def approved(self) -> str | None:
        """The approved plan's id, or None."""
        return self.approval.plan_id if self.approval else None

    def withdraw(self, forget_current: bool = False) -> None:
        """Withdraw the approval (and, with ``forget_current``, the current plan)."""
        self.approval = None
        if forget_current:
            self.current = None
