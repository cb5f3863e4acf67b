"""Device names on the OpenIGTLink link (what 3D Slicer's OpenIGTLinkIF shows as nodes).

Received:

- ``TRANSFORM Target_<Arm>`` or ``Target_<Arm>_<step>``: a target pose of the arm's tool in the
  image frame (mapped through the registration); ``RobotTarget_<Arm>[_<step>]``: already in the
  robot frame. ``<Arm>`` is ``Left``, ``Middle`` or ``Right``; the step is letters, digits,
  ``-``, ``_`` or ``.``.
- ``POINT ImageFiducials`` and ``POINT RobotFiducials``: the same fiducials in the image and the
  robot frame, paired by name (or by order when unnamed); a registration is fitted when both
  have arrived with the same fiducials.

Sent:

- ``TRANSFORM LeftTool``, ``MiddleTool``, ``RightTool``: each tool's pose in the robot frame;
  none while the bridge has no current telemetry (app.igtl.bridge.STALE_AFTER_S).
- ``STRING RobotState``: the service's state as JSON (state, moving, fault); without
  telemetry state ``UNKNOWN``, moving null and the reason in fault.

Lengths on the wire are millimetres (Slicer's unit); metres inside.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

ARMS = ("left", "middle", "right")
TOOL_DEVICES = {arm: f"{arm.capitalize()}Tool" for arm in ARMS}
"""Arm -> the device name of its tool pose."""
STATE_DEVICE = "RobotState"
IMAGE_FIDUCIALS = "ImageFiducials"
ROBOT_FIDUCIALS = "RobotFiducials"
_TARGET = re.compile(r"(Robot)?Target_(Left|Middle|Right)(?:_([A-Za-z0-9.-][A-Za-z0-9_.-]*))?")


@dataclass(frozen=True)
class TargetDevice:
    """What a target device name says."""

    arm: str
    step: str | None
    frame: Literal["image", "robot"]


def target_device(name: str) -> TargetDevice | None:
    """The target a TRANSFORM device name stands for, or None when it is not one."""
    m = _TARGET.fullmatch(name)
    if m is None or (m.group(3) is not None and len(m.group(3)) > 32):
        return None
    return TargetDevice(m.group(2).lower(), m.group(3), "robot" if m.group(1) else "image")
