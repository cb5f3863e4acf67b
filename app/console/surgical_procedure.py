"""The paper's separation-time procedure (section V.B, steps 1-5), built from a surgical plan.

The plan file (robot_description.plan_file) gives the targets: the tool poses of the side arms
on their bone segments and of the middle arm with the implant, in image coordinates, with the
fiducials that register them into the robot frame. This module turns a registered plan into
the guided sequence the console's Procedure tab runs: each step is a list of *actions*, a
motion of one arm or a confirmation by the surgical team, done strictly in order.

A motion's target is either a registered plan target (a tool pose [m] in the robot frame,
sent to the service as a six-joint pose goal: the IK gives J1 to J6) or one of the robot's
non-interference positions (:data:`CLEAR_DEG`: J2, J3 of the set-up, the lift and the wrist
held). Neither is hard-coded surgery: the plan says where the bones and the implant go; the
set-up says where an arm waits out of the way.

The plan's steps the procedure takes its targets from (:data:`PLAN_STEPS`):

========================  =================  =============================================
plan step                 arms               used in
========================  =================  =============================================
``grasp_segments``        left, right        step 2: the arms to their free bone segments
``reduce_segments``       left, right        step 2: carrying the segments to the planned
                                             positions; step 5: the left arm reconnects
                                             there (where it let the segment go)
``place_implant``         middle             step 3: carrying the implant to its target
``fix_left``              left               step 5: carrying the left segment to the
                                             implant
========================  =================  =============================================

A plan that lacks one of them, or has a step or an arm target the procedure would not use, is
refused (:class:`ProcedureError`, naming what is missing or extra): a surgical target must
never be silently ignored.
"""

from __future__ import annotations

import math
import threading
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from app.console.errors import ConsoleError
from app.console.pose_target import failure_text
from robot_description.errors import RobotDescriptionError
from robot_description.kinematics import (
    IKFailure,
    IKSolution,
    forward_kinematics,
    rpy_matrix,
    solve_ik,
    tool_link,
)
from robot_description.parameters import RobotParams
from robot_description.plan_file import SurgicalPlan, load_plan, parse_plan, read_plan_json
from robot_description.registration import Registration, RegistrationLimits


class ProcedureError(ConsoleError, ValueError):
    """A plan the separation-time procedure cannot run, or an action out of order."""


CLEAR_DEG: Mapping[str, tuple[float, float]] = {
    "middle": (-32.13, 130.18),
    "left": (90.0, -120.0),
    "right": (-90.0, 120.0),
}
"""Each arm's non-interference position, (J2, J3) [deg]. The middle arm folds in to the
paper's section V.A target (upper arm to the right, forearm back over the column); the side
arms turn out, away from the middle arm's workspace."""

PLAN_STEPS: Mapping[str, tuple[str, ...]] = {
    "grasp_segments": ("left", "right"),
    "reduce_segments": ("left", "right"),
    "place_implant": ("middle",),
    "fix_left": ("left",),
}
"""The plan steps the procedure uses and the arms each must have a target for."""

REACHED_MM = 1.0
"""A pose target counts as reached when the tool is within this distance [mm] ..."""
REACHED_DEG = 0.5
"""... and this rotation [deg] of it (the URDF FK of the final joint state)."""
REACHED_JOINT_DEG = 0.1
"""A joint target counts as reached when J2 and J3 are within this [deg]."""


@dataclass(frozen=True, eq=False)
class ToolPose:
    """A registered plan target: the arm's tool pose in the robot frame.

    Attributes:
        pose: (4, 4) robot frame <- ``<arm>_tool`` [m] (read-only).
        plan_step: The plan step it comes from.
    """

    pose: np.ndarray
    plan_step: str

    def goal(self) -> dict[str, Any]:
        """The service's pose goal: ``position_m`` [m], ``rpy_deg`` (URDF: Rz Ry Rx) [deg]."""
        R = self.pose[:3, :3]
        with warnings.catch_warnings():  # at pitch +-90 deg scipy warns and sets yaw to 0
            warnings.simplefilter("ignore", UserWarning)
            try:
                rpy = Rotation.from_matrix(R).as_euler("xyz")
            except ValueError:  # a reflection or a degenerate matrix
                rpy = np.full(3, np.nan)
        if not np.all(np.isfinite(rpy)) or not np.allclose(rpy_matrix(tuple(rpy)), R, atol=1e-9):
            raise ProcedureError(f"the target of plan step {self.plan_step!r} has no "
                                 "roll/pitch/yaw representation (its rotation is not proper)")
        return {"kind": "pose", "position_m": [float(v) for v in self.pose[:3, 3]],
                "rpy_deg": [math.degrees(float(a)) for a in rpy]}

    def describe(self) -> str:
        """``"(470.0, 145.0, 895.0) mm"``: the tool position."""
        return "(" + ", ".join(f"{v * 1e3:.1f}" for v in self.pose[:3, 3]) + ") mm"


@dataclass(frozen=True)
class ClearPosition:
    """One of the robot's non-interference positions: J2, J3 [rad]; J1 and the wrist held."""

    j2: float
    j3: float

    def goal(self) -> dict[str, Any]:
        """The service's joint goal (J2, J3 [deg])."""
        return {"kind": "joints", "j2_deg": math.degrees(self.j2),
                "j3_deg": math.degrees(self.j3)}

    def describe(self) -> str:
        """``"J2 90.0 deg, J3 -120.0 deg"``."""
        return f"J2 {math.degrees(self.j2):.1f} deg, J3 {math.degrees(self.j3):.1f} deg"


Target = ToolPose | ClearPosition


@dataclass(frozen=True)
class Motion:
    """One arm to a target, planned with the other arms as obstacles.

    Attributes:
        arm: ``"left"``, ``"middle"`` or ``"right"``.
        target: Where it goes.
        label: What the motion is, for the operator (e.g. "Left arm to the left bone segment").
        carrying: What the arm carries during the motion ("" when nothing).
    """

    arm: str
    target: Target
    label: str
    carrying: str = ""


@dataclass(frozen=True)
class Confirmation:
    """Something the surgical team does and confirms (e.g. fixing an end effector to a bone).

    Attributes:
        text: What is confirmed, e.g. "Left end effector fixed to the left bone segment".
    """

    text: str


Action = Motion | Confirmation

LEFT_FIXED = "Left end effector fixed to the left bone segment"
RIGHT_FIXED = "Right end effector fixed to the right bone segment"
LEFT_RELEASED = "Left end effector released from the left bone segment"
IMPLANT_HELD = "Implant fixed in the middle arm's holder"
IMPLANT_NAILED = "Implant nailed to the right bone segment"
MIDDLE_RELEASED = "Middle arm released from the implant (passive joint adjusted)"
LEFT_FIXED_AGAIN = "Left end effector fixed to the left bone segment again"
LEFT_NAILED = "Left bone segment nailed to the implant"
CONFIRMATIONS: tuple[str, ...] = (LEFT_FIXED, RIGHT_FIXED, LEFT_RELEASED, IMPLANT_HELD,
                                  IMPLANT_NAILED, MIDDLE_RELEASED, LEFT_FIXED_AGAIN, LEFT_NAILED)
"""What the team confirms during the procedure, in order (each text once)."""


@dataclass(frozen=True)
class ProcedureStep:
    """One step of the procedure: its instruction and its actions, in order."""

    title: str
    instruction: str
    actions: tuple[Action, ...]


@dataclass(frozen=True, eq=False)
class Procedure:
    """The separation-time procedure for one registered plan.

    Attributes:
        plan_name: The plan's name.
        source: Where the plan came from (a file path or an upload's name).
        registration: The fiducial registration it was accepted with.
        steps: The five steps.
    """

    plan_name: str
    source: str
    registration: Registration
    steps: tuple[ProcedureStep, ...]

    @property
    def actions(self) -> tuple[tuple[int, Action], ...]:
        """Every action in order, with the index of its step."""
        return tuple((k, a) for k, s in enumerate(self.steps) for a in s.actions)

    @property
    def motions(self) -> tuple[Motion, ...]:
        """The motions in order."""
        return tuple(a for _, a in self.actions if isinstance(a, Motion))


def _check_plan(plan: SurgicalPlan) -> None:
    def named(step: str, arms: Iterable[str]) -> str:
        return f"{step} ({', '.join(arms)})"

    have = {s.name: s.arms for s in plan.steps}
    missing = [named(name, [a for a in arms if a not in have.get(name, ())])
               for name, arms in PLAN_STEPS.items() if not set(arms) <= set(have.get(name, ()))]
    if missing:
        raise ProcedureError(
            f"plan {plan.name!r} lacks targets the separation-time procedure needs: "
            f"{'; '.join(missing)}; it has {', '.join(named(n, a) for n, a in have.items())}")
    extra = [named(name, [a for a in arms if a not in PLAN_STEPS.get(name, ())])
             for name, arms in have.items() if not set(arms) <= set(PLAN_STEPS.get(name, ()))]
    if extra:
        raise ProcedureError(
            f"plan {plan.name!r} has targets the separation-time procedure does not use: "
            f"{'; '.join(extra)}; it uses {', '.join(PLAN_STEPS)} (README, 'The Procedure')")


def _clear(arm: str) -> ClearPosition:
    j2, j3 = CLEAR_DEG[arm]
    return ClearPosition(math.radians(j2), math.radians(j3))


def check_reachable(params: RobotParams, plan: SurgicalPlan,
                    passive: Mapping[str, float] | None = None) -> None:
    """Refuse a plan with a target no IK branch reaches within the joint limits (the IK the
    service's pose goals use: kinematics.solve_ik, both elbow branches).

    Args:
        passive: Passive joint values by full name [m or rad] (missing ones are 0).

    Raises:
        ProcedureError: naming each unreachable target and why.
    """
    bad = []
    for step in plan.steps:
        for t in step.targets:
            own = {k: v for k, v in (passive or {}).items() if k.startswith(f"{t.arm}_")}
            try:
                ik = solve_ik(params, t.arm, t.pose, passive=own)
            except RobotDescriptionError as exc:
                bad.append(f"{step.name} ({t.arm}): {exc}")
                continue
            sols = [b for b in (ik.elbow_up, ik.elbow_down) if isinstance(b, IKSolution)]
            if not sols:
                # mm and deg, as the rest of the console (the IK's own message is in m)
                why = "; ".join(f"{b.branch}: {failure_text(params.arm(t.arm), b)}"
                                for b in (ik.elbow_up, ik.elbow_down)
                                if isinstance(b, IKFailure))
                bad.append(f"{step.name} ({t.arm}): {why}")
    if bad:
        raise ProcedureError(f"plan {plan.name!r} has targets the robot cannot reach: "
                             + " | ".join(bad))


def build_procedure(plan: SurgicalPlan, source: str = "", params: RobotParams | None = None,
                    passive: Mapping[str, float] | None = None) -> Procedure:
    """The separation-time procedure with ``plan``'s registered targets.

    Args:
        params: When given, every target must be reachable (:func:`check_reachable`, with
            ``passive``).

    Raises:
        ProcedureError: the plan lacks a target the procedure needs, has one it would not
            use, or (with ``params``) has an unreachable one (all named).
    """
    _check_plan(plan)
    if params is not None:
        check_reachable(params, plan, passive)

    def pose(step: str, arm: str) -> ToolPose:
        return ToolPose(plan.step(step).target(arm).pose, step)

    steps = (
        ProcedureStep(
            "1. Initialise",
            "Every arm to its non-interference position before the team approaches. The middle "
            "arm folds in first: where it starts, the left arm may stand in its way, and its "
            "path goes round it.",
            (Motion("middle", _clear("middle"), "Middle arm to its non-interference position"),
             Motion("left", _clear("left"), "Left arm to its non-interference position"),
             Motion("right", _clear("right"), "Right arm to its non-interference position"))),
        ProcedureStep(
            "2. Side arms to the bone segments",
            "Left, then right arm to its free bone segment; the surgeon fixes each end effector "
            "to its segment; each arm then carries its segment to the planned position.",
            (Motion("left", pose("grasp_segments", "left"), "Left arm to the left bone segment"),
             Confirmation(LEFT_FIXED),
             Motion("right", pose("grasp_segments", "right"),
                    "Right arm to the right bone segment"),
             Confirmation(RIGHT_FIXED),
             Motion("left", pose("reduce_segments", "left"),
                    "Left arm carries the left segment to its planned position",
                    "the left bone segment"),
             Motion("right", pose("reduce_segments", "right"),
                    "Right arm carries the right segment to its planned position",
                    "the right bone segment"))),
        ProcedureStep(
            "3. Implant in",
            "Loosen the left arm and move it away; the right arm keeps its segment in place; "
            "the middle arm carries the implant to its planned position.",
            (Confirmation(LEFT_RELEASED),
             Motion("left", _clear("left"), "Left arm away to its non-interference position"),
             Confirmation(IMPLANT_HELD),
             Motion("middle", pose("place_implant", "middle"),
                    "Middle arm carries the implant to its planned position", "the implant"))),
        ProcedureStep(
            "4. Fix the right side, middle arm out",
            "The middle and right arms hold; the implant is nailed to the right segment; the "
            "passive joint is adjusted and the middle arm let go; it moves clear.",
            (Confirmation(IMPLANT_NAILED),
             Confirmation(MIDDLE_RELEASED),
             Motion("middle", _clear("middle"), "Middle arm clear, to its non-interference "
                    "position"))),
        ProcedureStep(
            "5. Left side",
            "The left arm reconnects to its free bone segment, carries it to its planned "
            "position against the implant, where it is nailed to it.",
            (Motion("left", pose("reduce_segments", "left"),
                    "Left arm back to the left bone segment"),
             Confirmation(LEFT_FIXED_AGAIN),
             Motion("left", pose("fix_left", "left"),
                    "Left arm carries the left segment to the implant", "the left bone segment"),
             Confirmation(LEFT_NAILED))),
    )
    return Procedure(plan.name, source, plan.registration, steps)


def load_procedure(path: str | Path, limits: RegistrationLimits | None = None,
                   params: RobotParams | None = None,
                   passive: Mapping[str, float] | None = None) -> Procedure:
    """Read, validate and register the plan file at ``path`` and build its procedure
    (``params``, ``passive``: as :func:`build_procedure`).

    Raises:
        robot_description.errors.PlanError: unreadable or invalid plan (fields named).
        robot_description.errors.RegistrationError: the fiducials are refused (FRE named).
        ProcedureError: the plan does not fit the procedure.
    """
    return build_procedure(load_plan(path, limits), str(path), params, passive)


def procedure_from_text(text: str, source: str, limits: RegistrationLimits | None = None,
                        params: RobotParams | None = None,
                        passive: Mapping[str, float] | None = None) -> Procedure:
    """:func:`load_procedure` of a plan document's text (e.g. an upload named ``source``)."""
    return build_procedure(parse_plan(read_plan_json(text), limits), source, params, passive)


def reached(params: RobotParams, motion: Motion, state: Mapping[str, float]) -> tuple[bool, str]:
    """Whether the arm is at ``motion``'s target at ``state`` (all joints [m or rad]), and how
    far off it is (``"0.02 mm, 0.01 deg"``). A pose target is judged by the tool's pose from
    the forward kinematics; a non-interference position by J2 and J3."""
    arm = motion.arm
    t = motion.target
    if isinstance(t, ClearPosition):
        d2 = math.degrees(abs(state[f"{arm}_j2_shoulder"] - t.j2))
        d3 = math.degrees(abs(state[f"{arm}_j3_elbow"] - t.j3))
        off = max(d2, d3)
        return off <= REACHED_JOINT_DEG, f"J2/J3 {off:.3f} deg off"
    try:
        T = forward_kinematics(params, state)[tool_link(arm)]
    except RobotDescriptionError as exc:
        return False, f"no tool pose: {exc}"
    dist_mm = float(np.linalg.norm(T[:3, 3] - t.pose[:3, 3])) * 1e3
    ang_deg = math.degrees(Rotation.from_matrix(T[:3, :3].T @ t.pose[:3, :3]).magnitude())
    return (dist_mm <= REACHED_MM and ang_deg <= REACHED_DEG,
            f"{dist_mm:.2f} mm, {ang_deg:.2f} deg off")


@dataclass
class ProcedureRun:
    """Where the team is in a procedure: the current action and the done marks.

    Actions are done strictly in order: :meth:`done` accepts only the current one. Thread-safe
    (the console's callbacks and its motion watcher both call it).
    """

    procedure: Procedure
    position: int = 0
    notes: dict[int, str] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def complete(self) -> bool:
        """Every action is done."""
        with self._lock:
            return self.position >= len(self.procedure.actions)

    def current(self) -> tuple[int, int, Action] | None:
        """(index, step index, action) of the action to do next; None when complete."""
        with self._lock:
            acts = self.procedure.actions
            if self.position >= len(acts):
                return None
            step, action = acts[self.position]
            return self.position, step, action

    def is_done(self, index: int) -> bool:
        """The action ``index`` is done."""
        with self._lock:
            return index < self.position

    def done(self, index: int, note: str = "") -> None:
        """Mark action ``index`` done (with a note, e.g. how close the arm got).

        Raises:
            ProcedureError: ``index`` is not the current action (done already, or not yet due).
        """
        with self._lock:
            if index != self.position or index >= len(self.procedure.actions):
                raise ProcedureError(f"action {index + 1} is not the current one (the current "
                                     f"one is {self.position + 1})")
            self.notes[index] = note
            self.position += 1
