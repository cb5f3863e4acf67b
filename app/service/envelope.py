"""The tracking envelope: the clearance a plan must keep so that the real robot, not only the
commanded motion, stays clear of the other arms and the keep-out zones.

The certified 3D check (robot_description.path_check) proves the *commanded* motion free. The
drives may lag or overshoot it by up to their following-error window before a fault trips, then
travel a little further while they halt; calibration and registration add their own error. The
envelope adds these up, with the displacement bound the certified check itself uses (a joint
error ``e`` moves any point a link carries by at most ``r * e``, ``r`` the point's largest
distance from the joint's axis; a lift error moves it by ``e``):

* ``tracking``: the moving arm at its windows, ``r2 e2 + r3 e3 + e1`` plus the wrist joints'
  share ``r3 (e4 + e5 + e6)`` (held, but a held drive may also be off by its window; ``r3``
  bounds their radii conservatively: the wrist links are carried by J3);
* ``holding``: the other arms, held at their windows the same way (the larger of the two);
* ``stopping``: how far the moving arm may get off its path between the error leaving its
  window and standstill, at the plan's speed limits ``V_j``: ``sum_j r_j V_j t_trip`` during
  the bridge's trip delay, plus the deviation of the per-joint halt from the path's line
  (:func:`halt_deviation`; zero for the simulator, which halts at once); a motion that also
  moves the lift or the wrist adds ``R_k V_k (t_trip + t_halt)`` for each of those joints
  (:func:`stopping_travel`);
* ``calibration``: the configured margin for robot and registration error.

Units: SI (m, rad, s); the API reports millimetres (app.api.convert.envelope_mm).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from app.bridge.base import TrackingLimits
from robot_description.parameters import ARM_NAMES, RobotParams
from robot_description.path_check import MotionBound

WRIST = ("j4_wrist_yaw", "j5_wrist_pitch", "j6_wrist_roll")


@dataclass(frozen=True)
class Envelope:
    """A plan's clearance floor and its parts [m].

    Attributes:
        tracking: The moving arm at its following-error windows.
        holding: The other arms held at theirs (the larger of the two).
        stopping: Travel between a trip and standstill at the plan's speed limits.
        calibration: The configured calibration and registration margin.
    """

    tracking: float
    holding: float
    stopping: float
    calibration: float

    @property
    def total(self) -> float:
        """The floor [m]: no approved plan comes closer than this to the other arms or zones."""
        return self.tracking + self.holding + self.stopping + self.calibration


def held_error(arm: str, bound: MotionBound, windows: Mapping[str, float]) -> float:
    """Largest displacement [m] of any point of ``arm`` whose joints are all off by up to
    their windows (J1 lift in m; J2-J6 through the radii of ``bound``)."""
    w = lambda s: float(windows.get(f"{arm}_{s}", 0.0))  # noqa: E731
    return (w("j1_lift") + bound.r2 * w("j2_shoulder") + bound.r3 * w("j3_elbow")
            + bound.r3 * sum(w(s) for s in WRIST))


def halt_deviation(radii: tuple[float, float], speeds: tuple[float, float],
                   decels: tuple[float, float], steps: int = 41) -> float:
    """Largest distance [m] by which an independent per-joint halt (each joint decelerating
    from its own speed at its own rate, as CiA 402 quick stops do) leaves the straight line in
    joint space that the two joints were moving along, over every direction within the speed
    limits.

    Derived here (not from the paper): joint j at speed ``v_j`` halting at ``a_j`` is at
    ``q_j(t) = v_j t - a_j t^2 / 2`` until ``v_j / a_j``; the line is ``s * (v_2, v_3)``. The
    deviation at time t is the weighted L1 distance ``min_s sum_j r_j |q_j(t) - s v_j|``
    (the displacement bound of the certified check), minimised at a breakpoint
    ``s = q_j(t) / v_j``. For equal rates it peaks at ``v_min (v_max - v_min) / (2 a)``, a
    quarter of the braking distance at most. The travel *along* the line stays on the
    planned segment: the halt decelerates at least as hard as the trajectory does (the joints'
    full acceleration limits against their scaled ones), so it ends before the segment's end.

    Args:
        radii: (r2, r3) [m].
        speeds: (V2, V3), the speed limits [rad/s].
        decels: (a2, a3), the halt decelerations [rad/s^2] (inf: halts at once).
        steps: Grid of speed pairs per joint.
    """
    if not all(math.isfinite(a) for a in decels):
        return 0.0
    r = np.asarray(radii, dtype=float)
    a = np.asarray(decels, dtype=float)
    v2, v3 = np.meshgrid(np.linspace(0.0, speeds[0], steps),
                         np.linspace(0.0, speeds[1], steps), indexing="ij")
    v = np.stack([v2.ravel(), v3.ravel()], axis=1)  # (P, 2) [rad/s]
    v = v[np.all(v > 0.0, axis=1)]  # one joint at rest: the halt stays on the line
    if v.size == 0:
        return 0.0
    t_stop = v / a  # (P, 2) [s]
    t = np.linspace(0.0, 1.0, 101)[None, :, None] * t_stop.max(axis=1)[:, None, None]
    tt = np.minimum(t, t_stop[:, None, :])  # (P, T, 2)
    q = v[:, None, :] * tt - 0.5 * a * tt ** 2  # (P, T, 2) [rad]
    s_cand = q / v[:, None, :]  # (P, T, 2): the breakpoints of the L1 distance
    best = np.full(q.shape[:2], np.inf)
    for k in range(2):
        dev = (r * np.abs(q - s_cand[:, :, k:k + 1] * v[:, None, :])).sum(axis=2)
        best = np.minimum(best, dev)
    # Between two of the 101 instants the deviation changes at most at its rate bound
    # sum_j r_j |q_j'| <= sum_j r_j v_j: half a grid step of that covers the unsampled ones.
    slack = (v @ r) * t_stop.max(axis=1) / 200.0  # (P,) [m]
    return float((best.max(axis=1) + slack).max())


_EXTRA_RADIUS = {"j1_lift": 0, "j4_wrist_yaw": 3, "j5_wrist_pitch": 4, "j6_wrist_roll": 5}
"""The joints besides J2/J3 a motion may move, and their index in ``MotionBound.radii``."""


def stopping_travel(arm: str, bound: MotionBound, params: RobotParams, limits: TrackingLimits,
                    velocity_scale: float) -> float:
    """Largest displacement [m] of the moving arm off its path between the error leaving its
    window and standstill, with every moving joint at its scaled speed limit: the travel during
    the trip delay, ``sum_j r_j V_j t_trip``, plus the halt's deviation (:func:`halt_deviation`
    for J2 and J3).

    The lift and the wrist joints a six-joint motion moves (``bound.radii`` nonzero for them:
    the certified check's bound of that motion) add ``R_k V_k (t_trip + t_halt)`` each, with
    ``t_halt`` the longest time any moving joint takes to stand still. Derived here: during
    the trip delay joint k moves by at most ``V_k t_trip``; during the halt the deviation is
    ``min_s sum_j r_j |q_j(t) - s v_j|`` over all moving joints, at most the J2/J3 minimum at
    its own best ``s*`` plus ``R_k |q_k(t) - s* v_k|`` per further joint, and both ``q_k(t)``
    and ``s* v_k`` lie in ``[0, V_k t_halt]`` (``s*`` is a breakpoint ``q_j(t) / v_j <= t``,
    and nothing moves after ``t_halt``), so each such term is at most ``R_k V_k t_halt``."""
    joint = params.arm(arm).joint
    j2, j3 = f"{arm}_j2_shoulder", f"{arm}_j3_elbow"
    speeds = (joint(j2).velocity * velocity_scale, joint(j3).velocity * velocity_scale)
    decels = (float(limits.stop_decel.get(j2, math.inf)),
              float(limits.stop_decel.get(j3, math.inf)))
    radii = (bound.r2, bound.r3)
    delay = sum(r * v for r, v in zip(radii, speeds, strict=True)) * limits.trip_delay_s
    travel = delay + halt_deviation(radii, speeds, decels)
    extra = [(f"{arm}_{s}", bound.radii[i]) for s, i in _EXTRA_RADIUS.items()
             if len(bound.radii) == 6 and bound.radii[i] > 0.0]
    if not extra:
        return travel
    def halt_time(name: str) -> float:  # [s] to stand still from the speed limit
        decel = float(limits.stop_decel.get(name, math.inf))
        return joint(name).velocity * velocity_scale / decel if math.isfinite(decel) else 0.0

    t_halt = max(halt_time(n) for n in (j2, j3, *(n for n, _ in extra)))
    return travel + sum(r * joint(n).velocity * velocity_scale * (limits.trip_delay_s + t_halt)
                        for n, r in extra)


def envelope(arm: str, bounds: Mapping[str, MotionBound], params: RobotParams,
             limits: TrackingLimits, velocity_scale: float, calibration_m: float) -> Envelope:
    """The envelope of a motion of ``arm`` (``bounds``: every arm's MotionBound at the
    planning state)."""
    others = [a for a in ARM_NAMES if a != arm and a in bounds]
    return Envelope(
        tracking=held_error(arm, bounds[arm], limits.windows),
        holding=max((held_error(a, bounds[a], limits.windows) for a in others), default=0.0),
        stopping=stopping_travel(arm, bounds[arm], params, limits, velocity_scale),
        calibration=float(calibration_m))
