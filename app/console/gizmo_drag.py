"""Motion scaling of the target gizmo: a drag moves the target a quarter of the gizmo's
travel (issue 13 defect 7: a 50 px drag at the default camera moved the target ~350 mm).

The default camera frames all three arms, so one screen pixel at the target is some 3 mm of
the workspace, and a 1:1 drag cannot place a target to the millimetre. As a surgical robot's
master scales the surgeon's hand, the gizmo's translation is scaled by
:data:`TRANSLATION_SCALE` about where the drag started; its rotation is taken as it is (the
rings turn the tool 1:1). While the drag runs, the gizmo runs ahead of the target (the
target's blue/red sphere, ghost and inputs show the target); when it ends, the gizmo snaps
back onto the target. The typed inputs set the pose exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.console.pose_target import PoseTarget

TRANSLATION_SCALE = 0.25
"""Target travel per gizmo travel (1:4)."""
GIZMO_PX = 120.0
"""The gizmo's arrows' length on screen [CSS px] (viser's ``fixed`` transform controls)."""


@dataclass(frozen=True)
class ScaledDrag:
    """One drag: the target and the gizmo where it started (positions [m])."""

    target: PoseTarget
    gizmo_position: np.ndarray  # (3,) [m]

    def target_at(self, gizmo: PoseTarget, scale: float = TRANSLATION_SCALE) -> PoseTarget:
        """The target for the gizmo at ``gizmo``: the start plus ``scale`` times the gizmo's
        travel since the start, turned as the gizmo is."""
        travel = np.asarray(gizmo.position, dtype=float) - self.gizmo_position
        return PoseTarget(np.asarray(self.target.position, dtype=float) + scale * travel,
                          gizmo.rotation)
