"""Proposed targets and the fiducial registration (app.service.targets): list them (open),
propose one and register fiducials (commands). Nothing here moves the robot."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, Body, Depends, Request
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import ClientDep
from app.service.models import Angle, Coord, PoseGoal
from app.service.targets import ProposedTarget, TargetBoard, pose_matrix
from robot_description.registration import Registration

router = APIRouter(tags=["targets"])

_CONFIG = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
Point = tuple[Coord, Coord, Coord]  # the pose goal's own bounds: a target is a goal


async def get_targets(request: Request) -> TargetBoard:
    """The TargetBoard created by the lifespan."""
    return request.app.state.targets


TargetsDep = Annotated[TargetBoard, Depends(get_targets)]


class TargetRequest(BaseModel):
    """A proposed tool pose for one arm (and procedure step)."""

    model_config = _CONFIG
    arm: Literal["left", "middle", "right"]
    step: Annotated[str, Field(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_.-]+$")] | None \
        = None
    frame: Literal["robot", "image"] = Field(
        "robot", description="'image': mapped through the current registration")
    position_m: Point
    rpy_deg: tuple[Angle, Angle, Angle]
    source: Annotated[str, Field(min_length=1, max_length=64)] = "api"


class TargetResponse(BaseModel):
    """A proposed target, in the robot frame, with the pose goal that plans to it."""

    id: str
    arm: str
    step: str | None
    frame: str
    source: str
    registration: str
    received_at: datetime
    goal: PoseGoal


class TargetList(BaseModel):
    """Every proposed target, oldest first."""

    targets: list[TargetResponse]


class RegistrationRequest(BaseModel):
    """Paired fiducials: the same points in the image frame and in the robot frame [m]."""

    model_config = _CONFIG
    image_m: list[Point] = Field(..., min_length=3, max_length=64)
    robot_m: list[Point] = Field(..., min_length=3, max_length=64)
    names: list[Annotated[str, Field(min_length=1, max_length=32)]] | None = None


class RegistrationResponse(BaseModel):
    """The registration in use: its fiducial registration error [mm]."""

    fiducials: int
    fre_rms_mm: float
    fre_max_mm: float
    worst: str
    summary: str


def _target(t: ProposedTarget) -> TargetResponse:
    return TargetResponse(id=t.id, arm=t.arm, step=t.step, frame=t.frame, source=t.source,
                          registration=t.registration, received_at=t.received_at,
                          goal=PoseGoal(position_m=t.position_m, rpy_deg=t.rpy_deg))


@router.get("/targets", response_model=TargetList)
def list_targets(targets: TargetsDep) -> TargetList:
    """The proposed targets (newest per arm and step), robot frame."""
    return TargetList(targets=[_target(t) for t in targets.targets()])


@router.post("/targets", response_model=TargetResponse, status_code=201)
def propose_target(body: Annotated[TargetRequest, Body()], targets: TargetsDep,
                   client: ClientDep) -> TargetResponse:
    """Propose a target pose; the surgeon still plans, previews, approves and executes."""
    pose = pose_matrix(body.position_m, body.rpy_deg)
    return _target(targets.propose(body.arm, body.step, pose, body.frame, body.source, client))


@router.get("/registration", response_model=RegistrationResponse | None)
def get_registration(targets: TargetsDep) -> RegistrationResponse | None:
    """The registration image-frame targets go through, or null."""
    reg = targets.registration
    return None if reg is None else _registration(reg)


@router.post("/registration", response_model=RegistrationResponse)
def register(body: Annotated[RegistrationRequest, Body()], targets: TargetsDep,
             client: ClientDep) -> RegistrationResponse:
    """Fit image -> robot from paired fiducials; refused (422) above the error limits, and
    the previous registration stays."""
    names = tuple(body.names) if body.names is not None else None
    reg = targets.register(np.array(body.image_m), np.array(body.robot_m), names, client)
    return _registration(reg)


def _registration(reg: Registration) -> RegistrationResponse:
    return RegistrationResponse(fiducials=len(reg.names), fre_rms_mm=reg.fre_rms_mm,
                                fre_max_mm=reg.fre_max_mm, worst=reg.worst,
                                summary=reg.summary())
