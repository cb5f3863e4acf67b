"""Proposed targets and the fiducial registration: what the navigation system (OpenIGTLink,
app.igtl) or a planning tool proposes, held for the surgeon.

A proposed target never moves the robot: it is a pose goal (robot frame) the console shows
and the surgeon may plan to, then preview, approve and execute as any other. A target in the
image frame is mapped through the current registration (robot_description.registration:
Kabsch fit of paired fiducials, refused above its error limits); without one it is refused.
One target is kept per (arm, step), the newest. Every accepted target and registration is in
the audit log before it is acknowledged (kinds ``target`` and ``registration``).
"""

from __future__ import annotations

import math
import threading
import uuid
import warnings
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from app.audit import AuditLog
from app.service import errors as err
from robot_description.errors import RegistrationError
from robot_description.kinematics import rpy_matrix
from robot_description.registration import Registration, register_fiducials

Frame = Literal["robot", "image"]
MAX_TARGETS = 64
"""At most this many (arm, step) entries are kept (the oldest goes)."""


@dataclass(frozen=True)
class ProposedTarget:
    """A target pose for one arm (and procedure step), in the robot frame.

    Attributes:
        id: Hex id.
        arm: The arm.
        step: The procedure step it is for, or None.
        pose: (4, 4) robot frame <- tool [m].
        frame: The frame it came in (``"image"``: mapped through ``registration``).
        source: Who proposed it (e.g. ``"igtl:Target_Middle"``).
        registration: The registration's summary line, for an image-frame target ("").
        received_at: When it was accepted (UTC).
    """

    id: str
    arm: str
    step: str | None
    pose: np.ndarray
    frame: Frame
    source: str
    registration: str
    received_at: datetime

    @property
    def position_m(self) -> tuple[float, float, float]:
        """Tool position in the robot frame [m]."""
        x, y, z = (float(v) for v in self.pose[:3, 3])
        return (x, y, z)

    @property
    def rpy_deg(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw [deg] (as pose goals take them: R = Rz(yaw) Ry(pitch) Rx(roll))."""
        with warnings.catch_warnings():  # at pitch +-90 deg any split of roll/yaw is exact
            warnings.simplefilter("ignore", UserWarning)
            r, p, y = Rotation.from_matrix(self.pose[:3, :3]).as_euler("xyz", degrees=True)
        return (float(r), float(p), float(y))


def pose_matrix(position_m: tuple[float, float, float],
                rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """(4, 4) pose from a position [m] and roll/pitch/yaw [deg] (robot_description's
    convention)."""
    T = np.eye(4)
    roll, pitch, yaw = rpy_deg
    T[:3, :3] = rpy_matrix((math.radians(roll), math.radians(pitch), math.radians(yaw)))
    T[:3, 3] = position_m
    return T


class TargetBoard:
    """The proposed targets and the current registration (thread-safe)."""

    def __init__(self, audit: AuditLog, arms: tuple[str, ...]) -> None:
        self._audit = audit
        self._arms = arms
        self._lock = threading.Lock()
        self._targets: dict[tuple[str, str | None], ProposedTarget] = {}
        self._registration: Registration | None = None

    @property
    def registration(self) -> Registration | None:
        """The registration image-frame targets go through, or None."""
        return self._registration

    def register(self, image_m: np.ndarray, robot_m: np.ndarray,
                 names: tuple[str, ...] | None, client: str) -> Registration:
        """Fit and keep a registration (replacing the previous one).

        Raises:
            RegistrationRefused: the set is refused (the message says why); nothing changes.
        """
        try:
            reg = register_fiducials(image_m, robot_m, names)
        except RegistrationError as exc:
            raise err.RegistrationRefused(str(exc)) from None
        with self._lock:
            self._audit.append("registration", client=client, detail={
                "fiducials": len(reg.names), "fre_rms_mm": round(reg.fre_rms_mm, 4),
                "fre_max_mm": round(reg.fre_max_mm, 4), "worst": reg.worst,
                "transform": [[round(float(v), 9) for v in row] for row in reg.transform]})
            self._registration = reg
        return reg

    def propose(self, arm: str, step: str | None, pose: np.ndarray, frame: Frame,
                source: str, client: str) -> ProposedTarget:
        """Keep ``pose`` as the target of (arm, step).

        Raises:
            InvalidGoal: unknown arm, or a pose that is not a finite rigid transform.
            NoRegistration: an image-frame pose without a registration.
        """
        if arm not in self._arms:
            raise err.InvalidGoal(f"unknown arm {arm!r}; the arms are {', '.join(self._arms)}")
        T = np.asarray(pose, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise err.InvalidGoal("a target pose must be a finite 4x4 transform")
        R = T[:3, :3]
        if (not np.allclose(R.T @ R, np.eye(3), atol=1e-4) or np.linalg.det(R) <= 0
                or not np.allclose(T[3], [0, 0, 0, 1])):
            raise err.InvalidGoal("a target pose's rotation must be a proper rotation "
                                  "(orthonormal, det +1) and its last row 0 0 0 1")
        with self._lock:
            summary = ""
            if frame == "image":
                reg = self._registration
                if reg is None:
                    raise err.NoRegistration(
                        "an image-frame target needs a registration first: send the paired "
                        "fiducials (image and robot)")
                T = reg.pose_to_robot(T)
                summary = reg.summary()
            T.setflags(write=False)
            target = ProposedTarget(uuid.uuid4().hex, arm, step, T, frame, source, summary,
                                    datetime.now(UTC))
            self._audit.append("target", client=client, arm=arm, detail={
                "id": target.id, "step": step, "frame": frame, "source": source,
                "position_m": list(target.position_m), "rpy_deg": list(target.rpy_deg),
                "registration": summary})
            self._targets.pop((arm, step), None)
            self._targets[(arm, step)] = target
            while len(self._targets) > MAX_TARGETS:
                self._targets.pop(next(iter(self._targets)))
        return target

    def targets(self) -> list[ProposedTarget]:
        """Every kept target, oldest first."""
        with self._lock:
            return list(self._targets.values())
