"""CANopen CiA 402 hardware bridge: config, protocol helpers, the bridge, simulated drives."""

from app.bridge.canopen.bridge import CanopenBridge, CanopenOptions, DriveStatus
from app.bridge.canopen.commissioning import DriveIdentity
from app.bridge.canopen.config import (
    BusSettings,
    CanopenConfig,
    JointDrive,
    default_config_path,
    load_config,
    parse_config,
)
from app.bridge.canopen.errors import CanopenConfigError, CanopenStartupError
from app.bridge.canopen.positions import PositionStore
from app.bridge.canopen.simulated_drives import DriveSnapshot, SimulatedDrive, SimulatedDriveBus

__all__ = [
    "BusSettings",
    "CanopenBridge",
    "CanopenConfig",
    "CanopenConfigError",
    "CanopenOptions",
    "CanopenStartupError",
    "DriveIdentity",
    "DriveSnapshot",
    "DriveStatus",
    "JointDrive",
    "PositionStore",
    "SimulatedDrive",
    "SimulatedDriveBus",
    "default_config_path",
    "load_config",
    "parse_config",
]
