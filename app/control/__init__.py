"""The control process: bridge, e-stop latch, controlled stop and lease watchdog on their own.

``ControlClient`` (client.py) is the service's handle, a RobotBridge; ``ControlCore``
(core.py) runs in the control process; ``SharedState`` (shared_state.py) is the lock-free
state block between them.
"""

from app.control.bridge_factory import BridgeSpec
from app.control.client import ControlClient
from app.control.core import ControlOptions
from app.control.errors import ControlError, ControlLost, LeaseUnknown, StopRequested

__all__ = ["BridgeSpec", "ControlClient", "ControlError", "ControlLost", "ControlOptions",
           "LeaseUnknown", "StopRequested"]
