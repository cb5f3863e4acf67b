"""Every solution of the spherical wrist J4 (yaw, +Z), J5 (pitch, +Y), J6 (roll, +X).

In the arm's planar C-space frame (kinematics.cspace_frame) the wrist roll link's rotation is
(structure.arm_joints: J2, J3 and J4 turn about +Z, J5 about the yaw link's +Y, J6 about the
pitch link's +X, with no rotation in any joint origin)

    R = Rz(psi) Ry(b) Rx(c),   psi = J2 + J3 + J4,  b = J5,  c = J6,

Z-Y-X Euler angles. Written out, ``R[2, 0] = -sin(b)``, ``(R[0, 0], R[1, 0]) = cos(b) (cos psi,
sin psi)`` and ``(R[2, 1], R[2, 2]) = cos(b) (sin c, cos c)``. Since ``Rz(pi) Ry(pi - b) Rx(pi) =
Ry(b)``, every R has two solutions:

- ``"no_flip"``: ``cos(J5) >= 0``: ``b = atan2(-R[2, 0], hypot(R[0, 0], R[1, 0]))`` in
  [-pi/2, pi/2], ``psi = atan2(R[1, 0], R[0, 0])``, and ``c`` from the rest
  ``Ry(b)^T Rz(psi)^T R = Rx(c)`` (so the three angles reproduce R to round-off even where
  psi is ill-conditioned, near the singularity);
- ``"flip"``: ``cos(J5) <= 0``: ``(psi + pi, pi - b, c + pi)``.

Singularity: at ``cos(J5) = 0`` (J5 = +-90 deg) the J6 axis lies along the J4 axis and
``R = Rz(psi - s c) Ry(s pi/2)`` with ``s = sign(sin J5)``: only ``psi - s J6`` is fixed
(``atan2(-R[0, 1], R[1, 1])``), a one-parameter family of solutions that contains the flip. It
is reported as one ``"no_flip"`` solution marked singular, with J6 as near 0 as the J4 limits
allow (``split_singular``); any ``(J4 + u, J6 + s u)`` inside the limits is the same pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from robot_description.parameters import JointLimits
from robot_description.two_link import LIMIT_TOL, fit_angle, principal_angle

WristVariant = Literal["no_flip", "flip"]
WRIST_VARIANTS: tuple[WristVariant, WristVariant] = ("no_flip", "flip")
"""Wrist solutions: ``no_flip`` has cos(J5) >= 0, ``flip`` has cos(J5) <= 0."""

SINGULAR_COS = 1e-12
"""|cos(J5)| at or below which the wrist counts as singular (J4 and J6 axes aligned)."""


@dataclass(frozen=True)
class WristAngles:
    """One wrist solution [rad]: total yaw ``psi = J2 + J3 + J4``, pitch J5, roll J6 (raw)."""

    variant: WristVariant
    yaw: float
    pitch: float
    roll: float


@dataclass(frozen=True)
class WristSolutions:
    """The wrist solutions of one rotation.

    Attributes:
        singular: |cos(J5)| <= SINGULAR_COS: one ``no_flip`` entry; only ``coupled`` is fixed.
        sign: ``s = sign(sin J5)`` (+1 at J5 = +90 deg, -1 at -90 deg); 1.0 when not singular.
        coupled: At the singularity, ``psi - s J6`` [rad]; else ``nan``.
        variants: ``(no_flip, flip)``, or ``(no_flip,)`` when singular (then its yaw is
            ``coupled`` and its roll 0).
    """

    singular: bool
    sign: float
    coupled: float
    variants: tuple[WristAngles, ...]


def wrist_solutions(R: np.ndarray) -> WristSolutions:
    """Decompose the (3, 3) wrist roll-link rotation in the C-space frame (see the module)."""
    R = np.asarray(R, dtype=float)
    cb = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], cb)
    if cb <= SINGULAR_COS:
        s = 1.0 if -R[2, 0] >= 0.0 else -1.0
        coupled = math.atan2(-R[0, 1], R[1, 1])
        return WristSolutions(True, s, coupled, (WristAngles("no_flip", coupled, pitch, 0.0),))
    psi = math.atan2(R[1, 0], R[0, 0])
    cp, sp, cq, sq = math.cos(psi), math.sin(psi), math.cos(pitch), math.sin(pitch)
    Rz = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cq, 0.0, sq], [0.0, 1.0, 0.0], [-sq, 0.0, cq]])
    rest = Ry.T @ Rz.T @ R  # = Rx(roll)
    roll = math.atan2(rest[2, 1] - rest[1, 2], rest[1, 1] + rest[2, 2])
    return WristSolutions(False, 1.0, math.nan, (
        WristAngles("no_flip", psi, pitch, roll),
        WristAngles("flip", psi + math.pi, math.pi - pitch, roll + math.pi),
    ))


def split_singular(
    coupled: float, sign: float, j4: JointLimits, j6: JointLimits
) -> tuple[float, float] | None:
    """(J4, J6) [rad] inside their limits with ``J4 - sign J6 = coupled`` (mod 2 pi).

    ``coupled`` here is ``psi - s J6`` minus J2 + J3. J6 as near 0 as J4's limits allow
    (J6 = 0 whenever ``coupled`` fits J4, J4 then by two_link.fit_angle), or None when no split
    fits both joints.
    """
    direct = fit_angle(coupled, j4.lower, j4.upper)
    if direct is not None:
        return direct, 0.0
    best: tuple[float, float] | None = None
    p = principal_angle(coupled)
    for k in range(-3, 4):
        target = p + 2.0 * math.pi * k
        a = min(max(target, j4.lower), j4.upper)
        c = sign * (a - target)
        if j6.lower - LIMIT_TOL <= c <= j6.upper + LIMIT_TOL and (
                best is None or (abs(c), abs(a)) < (abs(best[1]), abs(best[0]))):
            best = (a, c)
    return best


def wrist_variant_of(j5: float) -> tuple[WristVariant, bool]:
    """(variant, singular) of a configuration with wrist pitch ``j5`` [rad]."""
    c = math.cos(j5)
    return ("no_flip" if c >= 0.0 else "flip"), abs(c) <= SINGULAR_COS
