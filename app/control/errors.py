"""Errors of the control process and its client; they cross the process boundary by name."""

from __future__ import annotations

from app.bridge.errors import BridgeError


class ControlError(BridgeError):
    """Root of the control-process errors (a BridgeError: the service treats the control
    process as its robot bridge)."""


class StopRequested(ControlError):
    """An execute that a stop, accepted after the plan's approval, cancelled before it began."""


class LeaseUnknown(ControlError):
    """A renewal for an execution that has no armed lease, or whose lease has expired."""


class ControlLost(ControlError):
    """The control process died or stopped answering; the robot is commanded by nothing."""
