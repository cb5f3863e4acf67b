"""Named joint states of the whole robot (degrees and metres here, radians out)."""

from __future__ import annotations

import math

from robot_description.errors import UnknownName
from robot_description.parameters import ACTIVE_JOINTS, PASSIVE_JOINTS, RobotParams

# (J1 lift [m], J2, J3, J4, J5, J6 [deg]) per arm; passive joints at 0.
_PRESETS_DEG: dict[str, dict[str, tuple[float, float, float, float, float, float]]] = {
    # The paper's section V.A (Fig. 13): the left arm stands in the middle arm's way, the right
    # arm is turned away; all three at the same lift, so both side arms are in the middle arm's
    # height band. The middle arm starts stretched out along +X. J5 = 90 deg points every tool
    # straight down, so the ends stay inside their forearms' footprints.
    "paper_v_a": {
        "middle": (0.10, 0.0, 0.0, 0.0, 90.0, 0.0),
        "left": (0.10, 36.3, -92.8, 0.0, 90.0, 0.0),
        "right": (0.10, -101.9, -3.7, 0.0, 90.0, 0.0),
    },
}

#: The middle arm's target in the paper's experiment: its (J2, J3) IK solution [deg].
PAPER_TARGET_DEG = (-32.13, 130.18)


def preset_names() -> tuple[str, ...]:
    """Names of the stored joint states."""
    return tuple(_PRESETS_DEG)


def preset_state(params: RobotParams, name: str) -> dict[str, float]:
    """Full joint state (every active and passive joint) [m or rad] of a named preset."""
    if name not in _PRESETS_DEG:
        raise UnknownName(f"unknown preset {name!r}; known: {', '.join(_PRESETS_DEG)}")
    state: dict[str, float] = {}
    for arm, values in _PRESETS_DEG[name].items():
        lift, *angles = values
        state[f"{arm}_{ACTIVE_JOINTS[0]}"] = lift
        for joint, deg in zip(ACTIVE_JOINTS[1:], angles, strict=True):
            state[f"{arm}_{joint}"] = math.radians(deg)
        for passive in PASSIVE_JOINTS[params.arms[arm].passive_kind]:
            state[f"{arm}_{passive}"] = 0.0
    return state
