"""The channels of an execution recording and their JSON schemas.

Every message is JSON with a JSON Schema (MCAP ``jsonschema`` / ``json`` encodings), which
Foxglove opens without plugins. ``/tool_pose`` uses Foxglove's own ``foxglove.PoseInFrame``
layout (shown in the 3D and Plot panels), ``/events`` ``foxglove.Log`` (the Log panel); the
joint channels carry ``sensor_msgs/JointState``'s fields (name, position, velocity) in SI units.
"""

from __future__ import annotations

from typing import Any, Final

_TIME: Final[dict[str, Any]] = {
    "type": "object", "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0},
                   "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}

JOINT_STATE: Final[dict[str, Any]] = {
    "title": "mandible.JointState",
    "description": "Joint positions [m for the lift, rad otherwise] and velocities [m/s, "
                   "rad/s] of the moving arm (sensor_msgs/JointState's fields, SI units).",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "t_s": {"type": "number", "description": "time since the execution started [s]"},
        "tick": {"type": "integer", "description": "control tick (gaps: ticks not sampled)"},
        "name": {"type": "array", "items": {"type": "string"}},
        "position": {"type": "array", "items": {"type": "number"}},
        "velocity": {"type": "array", "items": {"type": "number"}},
    },
}

POSE_IN_FRAME: Final[dict[str, Any]] = {
    "title": "foxglove.PoseInFrame",
    "description": "The moving arm's tool pose in the robot frame [m] (URDF FK of the "
                   "executed joints).",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
    },
}

LOG: Final[dict[str, Any]] = {
    "title": "foxglove.Log",
    "description": "An event of the execution (start, stop, e-stop, fault, lease expiry, end).",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, "
                                                    "5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string", "description": "the event's kind"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
        "detail": {"type": "object"},
    },
}

DOCUMENT: Final[dict[str, Any]] = {
    "title": "mandible.Document",
    "description": "A JSON document in SI units: the plan (with its hash) or the scene (the "
                   "other arms' joints and the keep-out zones) at the start.",
    "type": "object",
    "properties": {"timestamp": _TIME, "kind": {"type": "string"}, "body": {"type": "object"}},
}

CHANNELS: Final[dict[str, dict[str, Any]]] = {
    "/plan": DOCUMENT,
    "/scene": DOCUMENT,
    "/joints/planned": JOINT_STATE,
    "/joints/executed": JOINT_STATE,
    "/tool_pose": POSE_IN_FRAME,
    "/events": LOG,
}
"""Topic -> schema of every channel a recording has."""

LEVELS: Final[dict[str, int]] = {"start": 2, "end": 2, "stop": 3, "estop": 4,
                                 "lease_expired": 4, "fault": 4}
"""foxglove.Log level per event kind (others: 2, info)."""
