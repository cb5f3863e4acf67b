"""Robot bridges: the RobotBridge interface and the simulated robot behind it."""

from app.bridge.base import (
    BridgeEvent,
    EventKind,
    ExecutionProgress,
    ExecutionResult,
    Fault,
    JointStates,
    Listener,
    Outcome,
    RobotBridge,
)
from app.bridge.errors import (
    BridgeError,
    EStopLatched,
    FaultLatched,
    MotionBusy,
    NotConnected,
    TrajectoryRejected,
)
from app.bridge.sim import SimOptions, SimulatedBridge
from app.bridge.streaming import LoopStats

__all__ = [
    "BridgeError",
    "BridgeEvent",
    "EStopLatched",
    "EventKind",
    "ExecutionProgress",
    "ExecutionResult",
    "Fault",
    "FaultLatched",
    "JointStates",
    "Listener",
    "LoopStats",
    "MotionBusy",
    "NotConnected",
    "Outcome",
    "RobotBridge",
    "SimOptions",
    "SimulatedBridge",
    "TrajectoryRejected",
]
