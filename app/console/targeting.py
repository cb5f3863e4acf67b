"""The drag target: tool position -> both IK branches, each judged reachable and collision-free.

This is the console's quick preview only; the service decides (its own IK, the planner and the
3D verification). The check here is exact for the planner's planar model: the signed clearance
of the moving arm's two links to every obstacle the other arms and the keep-out zones project
into its plane (planner.distance.clearance), so a red ghost means the planner would refuse that
goal too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from planner.arm import PlanarArm
from planner.distance import link_distances
from planner.obstacles import Obstacle, obstacle_arrays
from robot_description.kinematics import BRANCHES, IKSolution
from robot_description.parameters import RobotParams
from robot_description.position_ik import solve_tool_position


@dataclass(frozen=True)
class BranchTarget:
    """One elbow branch of a target.

    Attributes:
        branch: ``"elbow_up"`` or ``"elbow_down"``.
        q: (2,) (J2, J3) [rad], or None when IK has no solution.
        ok: Reachable and collision-free (planar model).
        reason: Why not, for the operator ("" when ok).
        clearance_m: Planar clearance to the nearest obstacle [m] (nan without a solution).
    """

    branch: str
    q: np.ndarray | None
    ok: bool
    reason: str
    clearance_m: float


@dataclass(frozen=True)
class TargetAssessment:
    """A target position and what both branches make of it.

    Attributes:
        arm: The moving arm.
        position: (3,) tool target in the robot frame [m].
        branches: Both branches, elbow_up first.
        preferred: The valid branch nearest the arm's current (J2, J3), or None.
    """

    arm: str
    position: np.ndarray
    branches: tuple[BranchTarget, BranchTarget]
    preferred: BranchTarget | None

    @property
    def ok(self) -> bool:
        """At least one branch is reachable and collision-free."""
        return self.preferred is not None

    @property
    def reason(self) -> str:
        """One line for the panel: both branches' verdicts."""
        return "; ".join(f"{b.branch}: {'free, ' + _mm(b.clearance_m) if b.ok else b.reason}"
                         for b in self.branches)

    def goals(self) -> dict[str, np.ndarray]:
        """Branch -> (2,) (J2, J3) [rad] of the branches IK solved (valid or not)."""
        return {b.branch: b.q for b in self.branches if b.q is not None}


def _mm(x: float) -> str:
    return f"{x * 1e3:.0f} mm clearance"


def assess_target(params: RobotParams, joint_state: Mapping[str, float], arm: str,
                  position: Sequence[float] | np.ndarray, planar: PlanarArm,
                  obstacles: Sequence[Obstacle]) -> TargetAssessment:
    """Judge a tool target for ``arm`` at the current ``joint_state``.

    Args:
        joint_state: All joints (active and passive) [m or rad]; J1, J4-J6 are held.
        position: (3,) robot-frame tool target [m].
        planar, obstacles: The moving arm's planar model and obstacles at ``joint_state``
            (what the heatmap is drawn from).

    Raises:
        robot_description.errors.InvalidPose: a NaN or malformed position.
    """
    pos = np.asarray(position, dtype=float).reshape(3)
    ik = solve_tool_position(params, arm, pos, joint_state)
    a, b, r = obstacle_arrays(obstacles)
    current = np.array([joint_state[f"{arm}_j2_shoulder"], joint_state[f"{arm}_j3_elbow"]])
    out: list[BranchTarget] = []
    for name in BRANCHES:
        sol = ik.branch(name)
        if not isinstance(sol, IKSolution):
            out.append(BranchTarget(name, None, False, sol.message, math.nan))
            continue
        q = np.array([sol["j2_shoulder"], sol["j3_elbow"]])
        if len(a) == 0:
            out.append(BranchTarget(name, q, True, "", math.inf))
            continue
        upper, fore = link_distances(planar, a, b, q[None, :])
        gaps = np.minimum(upper, fore)[0] - r
        k = int(np.argmin(gaps))
        gap = float(gaps[k])
        if gap <= 0.0:
            what = obstacles[k].tag or "an obstacle"
            link = "upper arm" if upper[0, k] - r[k] <= 0.0 else "forearm"
            out.append(BranchTarget(name, q, False, f"{link} collides with {what}", gap))
        else:
            out.append(BranchTarget(name, q, True, "", gap))
    valid = [bt for bt in out if bt.ok and bt.q is not None]
    preferred = min(valid, key=lambda bt: float(np.abs(bt.q - current).sum()), default=None)
    return TargetAssessment(arm, pos, (out[0], out[1]), preferred)
