"""The goals a plan request asks for: pydantic models, parsed from the request body (app.api.
schemas) and handed to the service as they are (degrees and metres, as the request gives them;
planning converts the angles to radians on entry, app.service.planning).

What the service returns is in app.service.results (SI); the HTTP responses are in
app.api.responses. Every model is frozen, forbids unknown fields and refuses NaN and
infinities.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

_CONFIG = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

ArmName = Literal["middle", "left", "right"]
Angle = Annotated[float, Field(ge=-360.0, le=360.0, description="deg")]
Coord = Annotated[float, Field(ge=-5.0, le=5.0, description="m, robot frame")]
ElbowChoice = Literal["auto", "elbow_up", "elbow_down"]
"""Which elbow branch a pose or position goal may use: ``"auto"`` tries both (the best plan
wins), ``"elbow_up"`` (J3 >= 0) or ``"elbow_down"`` (J3 <= 0) only that one."""


class JointGoal(BaseModel):
    """A goal as the moving arm's (J2, J3) [deg]; J1 and J4-J6 are held."""

    model_config = _CONFIG
    kind: Literal["joints"] = "joints"
    j2_deg: Angle
    j3_deg: Angle


class PoseGoal(BaseModel):
    """A goal as the tool pose in the robot frame: position [m] and roll/pitch/yaw [deg].

    Every IK solution the joint limits allow is tried (both elbow branches, unless the request
    names one, times both wrist solutions, robot_description.kinematics.solve_ik_all); the IK
    gives all six active joints, so the lift J1 and the wrist J4-J6 move too, together with the
    planned J2 and J3 (app.service.planning).
    """

    model_config = _CONFIG
    kind: Literal["pose"] = "pose"
    position_m: tuple[Coord, Coord, Coord]
    rpy_deg: tuple[Angle, Angle, Angle]


class PositionGoal(BaseModel):
    """A goal as the tool point's position in the robot frame [m], orientation free.

    J2 and J3 turn about vertical axes, so the tool keeps its height and its orientation follows
    from the held J1 and J4-J6 (robot_description.position_ik): the console's drag target. Both
    elbow branches are tried; the shorter collision-free path wins.
    """

    model_config = _CONFIG
    kind: Literal["position"] = "position"
    position_m: tuple[Coord, Coord, Coord]


Goal = Annotated[JointGoal | PoseGoal | PositionGoal, Field(discriminator="kind")]
