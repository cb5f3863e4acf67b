"""The robot bridges' exception tree: every error a bridge raises derives from BridgeError.

The control process's errors (app.control.errors) and the CANopen bridge's
(app.bridge.canopen.errors) are BridgeErrors too: the service treats both as its robot bridge.
"""

from __future__ import annotations

from app.errors import AppError


class BridgeError(AppError):
    """Root of every error raised by a robot bridge."""


class NotConnected(BridgeError):
    """The bridge is used before connect() or after close()."""


class EStopLatched(BridgeError):
    """A motion command while the e-stop is latched; call reset_estop() first."""


class FaultLatched(BridgeError):
    """A motion command while a fault is latched; clear its cause, then call reset_fault()."""


class MotionBusy(BridgeError):
    """A motion command while another trajectory is still running or decelerating."""


class TrajectoryRejected(BridgeError, ValueError):
    """A trajectory that is malformed, outside the joint limits, too fast, or does not start at
    the current joint positions. The message names the joint, the sample and the bound."""
