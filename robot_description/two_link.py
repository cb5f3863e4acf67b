"""The planar two-link problem both IK solvers share, and the one rule that fits angles to limits.

Two-link arm in a plane (lengths [m], angles [rad]): link 1 of length ``l1`` turns by the
shoulder angle ``t1`` about the origin; link 2, a vector of length ``l2`` that makes the fixed
angle ``offset`` with the forearm's own axis, turns by the elbow angle ``t2`` about link 1's
far end. Its tip is

    p(t1, t2) = Rz(t1) [ (l1, 0) + l2 (cos(t2 + offset), sin(t2 + offset)) ].

For a target at distance ``r`` from the origin the law of cosines gives the angle
``beta = t2 + offset`` between link 2 and link 1, ``cos(beta) = (r^2 - l1^2 - l2^2) /
(2 l1 l2)``; ``elbow_up`` takes ``beta >= 0``, ``elbow_down`` ``beta <= 0``, and then
``t1 = atan2(y, x) - atan2(l2 sin(beta), l1 + l2 cos(beta))``. kinematics.solve_ik uses it with
``offset = 0`` (the J4 axis lies on the forearm's axis), position_ik.solve_tool_position with
the tool point's planar offset from the J3 axis.

Angle-fitting rule (``fit_angle``), used for every revolute joint by both solvers: of the
angles ``q + 2 pi k`` inside the joint's limits (widened by ``LIMIT_TOL``) take the one nearest
to 0 (so the principal value in (-pi, pi] whenever the limits allow it; at a tie, +pi over -pi).
When none fits, the joint fails; the failure reports the principal value of ``q``
(``principal_angle``) against the limits, in degrees (``limit_message``). The result depends on
the joint's angle only, never on how a solver happened to compute it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from robot_description.parameters import JointLimits

Branch = Literal["elbow_up", "elbow_down"]
BRANCHES: tuple[Branch, Branch] = ("elbow_up", "elbow_down")
"""IK branches: ``elbow_up`` has ``t2 + offset >= 0``, ``elbow_down`` ``t2 + offset <= 0``."""

LIMIT_TOL = 1e-9
"""How far [m or rad] a solved joint value may lie outside its limits and still count."""

REACH_TOL = 1e-12
"""How far [m] a target may lie beyond the reach annulus and still be solved (on its rim)."""

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class TwoLinkAngles:
    """One branch's solution: shoulder ``t1`` and elbow ``t2`` [rad], not yet fitted to limits.

    ``t1`` lies in (-2 pi, 2 pi), ``t2`` in [-pi - |offset|, pi + |offset|].
    """

    branch: Branch
    shoulder: float
    elbow: float


@dataclass(frozen=True)
class ReachFailure:
    """The target is outside the reach annulus ``|l1 - l2| <= r <= l1 + l2``.

    Attributes:
        kind: ``"out_of_reach"`` (r > l1 + l2) or ``"too_close"`` (r < |l1 - l2|).
        distance: The target's distance r from the shoulder axis [m].
        bound: The violated radius: l1 + l2 or |l1 - l2| [m].
    """

    kind: Literal["out_of_reach", "too_close"]
    distance: float
    bound: float


def solve_two_link(
    l1: float, l2: float, x: float, y: float, offset: float = 0.0
) -> tuple[TwoLinkAngles, TwoLinkAngles] | ReachFailure:
    """Both elbow branches (``elbow_up``, ``elbow_down``) that put the tip at planar (x, y) [m].

    Args:
        l1, l2: Link lengths [m], l1 > 0, l2 >= 0.
        x, y: Target in the shoulder's plane [m].
        offset: Angle of link 2 against the forearm's axis [rad] (``t2 = beta - offset``).

    Returns:
        The two branches, or a ReachFailure. At the annulus' rims (``r = l1 +- l2``) both
        branches are the same configuration. With ``l2 = 0`` the elbow angle is free and both
        branches return ``t2 = -offset``.
    """
    r = math.hypot(x, y)
    if r > l1 + l2 + REACH_TOL:
        return ReachFailure("out_of_reach", r, l1 + l2)
    if r < abs(l1 - l2) - REACH_TOL:
        return ReachFailure("too_close", r, abs(l1 - l2))
    den = 2.0 * l1 * l2
    c = 1.0 if den == 0.0 else min(1.0, max(-1.0, (r * r - l1 * l1 - l2 * l2) / den))
    beta = math.acos(c)
    out = []
    branches: tuple[tuple[Branch, float], ...] = (("elbow_up", beta), ("elbow_down", -beta))
    for branch, b in branches:
        t1 = math.atan2(y, x) - math.atan2(l2 * math.sin(b), l1 + l2 * math.cos(b))
        out.append(TwoLinkAngles(branch, t1, b - offset))
    return out[0], out[1]


def principal_angle(q: float) -> float:
    """``q`` [rad] wrapped into (-pi, pi]."""
    w = math.remainder(q, _TWO_PI)  # in [-pi, pi]
    return math.pi if w <= -math.pi else w


def fit_angle(q: float, lower: float, upper: float, tol: float = LIMIT_TOL) -> float | None:
    """The angle ``q + 2 pi k`` inside ``[lower - tol, upper + tol]`` nearest to 0, or None.

    Args:
        q: Any angle [rad].
        lower, upper: The joint's limits [rad].

    Returns:
        The fitted angle [rad] (ties between +-pi go to +pi), or None when no turn of ``q``
        lies inside the limits.
    """
    p = principal_angle(q)
    lo, hi = lower - tol, upper + tol
    k_lo, k_hi = math.ceil((lo - p) / _TWO_PI), math.floor((hi - p) / _TWO_PI)
    fits = [p + k * _TWO_PI for k in range(k_lo - 1, k_hi + 2)]
    fits = [v for v in fits if lo <= v <= hi]
    if not fits:
        return None
    return min(fits, key=lambda v: (abs(v), -v))


def limit_message(lim: JointLimits, value: float) -> str:
    """``"<joint> = <value> <unit> outside its limits [<lower>, <upper>] <unit>"``.

    Revolute joints in degrees, prismatic ones in metres; ``value`` [m or rad].
    """
    unit, k = ("m", 1.0) if lim.kind == "prismatic" else ("deg", 180.0 / math.pi)
    return (f"{lim.name} = {value * k:.6g} {unit} outside its limits "
            f"[{lim.lower * k:.6g}, {lim.upper * k:.6g}] {unit}")


def fit_joint(lim: JointLimits, q: float) -> tuple[float, str | None]:
    """Fit a solved joint value [m or rad] to the joint's limits.

    Returns:
        ``(value, None)`` with the fitted value (revolute joints by ``fit_angle``, prismatic
        ones unchanged), or ``(reported, message)`` when the joint cannot take it: the
        principal value (revolute) or ``q`` (prismatic) and ``limit_message``'s text.
    """
    if lim.kind == "revolute":
        fitted = fit_angle(q, lim.lower, lim.upper)
        if fitted is None:
            p = principal_angle(q)
            return p, limit_message(lim, p)
        return fitted, None
    if not lim.contains(q, LIMIT_TOL):
        return q, limit_message(lim, q)
    return q, None
