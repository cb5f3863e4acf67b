"""CANopen CiA 402 hardware bridge: config, protocol helpers, the bridge, simulated drives.

Modules: ``bridge`` (CanopenBridge: start-up, control loop, supervision, stops, recovery),
``options`` (CanopenOptions), ``execution`` (the running trajectory's CSP stream state),
``receive`` (the frames the CAN notifier leaves for the loop), ``drive_status``
(DriveStatus), ``commissioning`` (the SDO start-up of one drive), ``cia402`` (the drive
profile), ``config`` (drives.toml), ``positions`` (the start-position store),
``simulated_drives``, ``errors``. The event dispatch and the controlled stop are the ones
every streaming bridge shares (app.bridge.dispatch, app.bridge.stop_policy).
"""

from app.bridge.canopen.bridge import CanopenBridge
from app.bridge.canopen.commissioning import DriveIdentity
from app.bridge.canopen.config import (
    BusSettings,
    CanopenConfig,
    JointDrive,
    default_config_path,
    load_config,
    parse_config,
)
from app.bridge.canopen.drive_status import DriveStatus
from app.bridge.canopen.errors import CanopenConfigError, CanopenStartupError
from app.bridge.canopen.options import CanopenOptions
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
