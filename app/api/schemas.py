"""Request bodies of the HTTP API (the goals are app.service.models; the responses are
app.api.responses)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from app.service.models import ArmName, ElbowChoice, Goal

_CONFIG = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class PlanRequest(BaseModel):
    """Plan a motion of one arm; the other two arms are obstacles."""

    model_config = _CONFIG
    arm: ArmName
    goal: Goal
    velocity_scale: Annotated[float, Field(ge=0.01, le=1.0)] = Field(
        0.25, description="fraction of the joint velocity/acceleration limits (1-100 %)")
    clearance_mm: Annotated[float, Field(ge=0.0, le=100.0)] | None = Field(
        None, description="margin to the other arms [mm]; default: the largest of 20, 10, 5, "
        "2, 0 mm at which a path exists")
    elbow: ElbowChoice = Field(
        "auto", description="elbow branch of a pose or position goal: auto (both branches are "
        "tried, the shortest verified plan wins), elbow_up (J3 >= 0) or elbow_down (J3 <= 0); "
        "a joint goal takes only auto")


class ApproveRequest(BaseModel):
    """Approve a plan by echoing its hash."""

    model_config = _CONFIG
    hash: Annotated[str, Field(min_length=64, max_length=64, pattern="^[0-9a-f]{64}$")]
