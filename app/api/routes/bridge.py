"""GET /bridge: which robot bridge runs, and the hardware bridge's commissioning report (open,
read-only, like GET /control).

For the CANopen bridge the report lists every node with the identity it reported (0x1000,
0x1018) and every object start-up wrote (heartbeat, quick stop, following-error window and
time-out, software limits, abort connection and fault reaction, interpolation and cycle period,
RPDO deadline, mode) or only checked (identity, polarity, factor group), each with the value
read back, and every drive's start-up position against the last known one. It is sent by
the control process right after its bridge connected; ``null`` for the simulator (and in the
moment before it arrives).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict

router = APIRouter(tags=["bridge"])

_CONFIG = ConfigDict(frozen=True, extra="forbid")


class ObjectEntry(BaseModel):
    """One object of a drive: written (or only checked) and read back."""

    model_config = _CONFIG
    index: str  # e.g. "0x6065"
    subindex: int
    name: str
    value: int  # written, or expected when only checked
    read_back: int
    written: bool


class IdentityEntry(BaseModel):
    """0x1000 and 0x1018 as the drive reported them."""

    model_config = _CONFIG
    device_type: int
    vendor_id: int
    product_code: int
    revision: int
    serial: int


class DriveEntry(BaseModel):
    """One drive's commissioning."""

    model_config = _CONFIG
    node_id: int
    joint: str
    identity: IdentityEntry
    objects: list[ObjectEntry]
    error_history: list[int]  # 0x1003, newest first


class StartupError(BaseModel):
    """A fault or an EMCY a drive reported during start-up."""

    model_config = _CONFIG
    node_id: int
    error_code: int
    description: str
    error_register: int | None = None


class PositionCheckEntry(BaseModel):
    """One drive's start-up position against the last known one (app.bridge.canopen.positions)."""

    model_config = _CONFIG
    joint: str
    node_id: int
    reported: int  # 0x6064 at start-up [counts]
    stored: int | None  # the last known position [counts]
    moved: float | None  # [m or rad] as a joint motion
    tolerance: float  # [m or rad]
    problem: str | None  # why the start-up would be refused; None: plausible
    accepted_by: str | None  # the operator whose acknowledgement accepted the problem


class Commissioning(BaseModel):
    """The start-up report of the CANopen bridge."""

    model_config = _CONFIG
    started_at: str
    interface: str
    channel: str
    rate_hz: float
    heartbeat_period_s: float
    bitrate: int  # [bit/s]
    bus_load_nominal: float  # fraction of the bit rate
    bus_load_worst: float  # with worst-case bit stuffing
    drives: list[DriveEntry]
    startup_faults: list[StartupError]
    startup_emcy: list[StartupError]
    positions_file: str | None = None  # None: the start position was not checked
    position_check: list[PositionCheckEntry] = []


class BridgeStatus(BaseModel):
    """The bridge kind and, for hardware, its commissioning report."""

    model_config = _CONFIG
    kind: str
    commissioning: Commissioning | None


@router.get("/bridge", response_model=BridgeStatus)
def bridge_status(request: Request) -> BridgeStatus:
    """The bridge kind (``sim`` or ``canopen``) and the commissioning report."""
    control = request.app.state.control
    report: dict[str, Any] | None = control.commissioning_report()
    return BridgeStatus(kind=control.spec.kind,
                        commissioning=Commissioning.model_validate(report) if report else None)
