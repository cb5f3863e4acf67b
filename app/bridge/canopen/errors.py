"""Exceptions of the CANopen bridge (all are BridgeErrors, so the service handles them)."""

from __future__ import annotations

from app.bridge.errors import BridgeError


class CanopenConfigError(BridgeError, ValueError):
    """The drive configuration file is missing, malformed or inconsistent; the message names the
    file and the entry."""


class CanopenStartupError(BridgeError):
    """A drive could not be brought up (no heartbeat, wrong device type, SDO failure, or it did
    not reach Operation Enabled); the message names the node and the joint."""
