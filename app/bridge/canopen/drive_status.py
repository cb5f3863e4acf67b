"""DriveStatus: one drive as the CANopen bridge sees it (for the console and diagnostics)."""

from __future__ import annotations

from dataclasses import dataclass

from app.bridge.canopen.commissioning import DriveIdentity


@dataclass(frozen=True)
class DriveStatus:
    """One drive as the bridge sees it (for the console and diagnostics).

    Attributes:
        node_id, joint: Which drive.
        state: CiA 402 power state name, or ``"unknown"``.
        statusword: Last statusword received.
        error_code: Last 0x603F error code received (0: none).
        position: Actual position [m or rad].
        heartbeat_age: Time since the last heartbeat [s] (inf before the first).
        identity: What the drive reported at start-up.
    """

    node_id: int
    joint: str
    state: str
    statusword: int
    error_code: int
    position: float
    heartbeat_age: float
    identity: DriveIdentity | None
