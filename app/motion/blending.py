"""Blend the corners of a certified polyline: a motion that flows through its waypoints.

:func:`app.motion.trajectory.parameterise` stops at every waypoint: each straight segment is
one rest-to-rest, phase-synchronised ruckig move ``q = W_k + f_k(t) D_k`` (``D_k`` the segment's
joint displacement, ``f_k`` rising monotonically from 0 to 1 in ``T_k``). :func:`blend` starts
segment ``k`` while segment ``k - 1`` is still finishing, by an overlap ``o_k`` (superposition
blending)::

    q(t) = W_0 + sum_k f_k(t - S_k) D_k,    S_k = S_{k-1} + T_{k-1} - o_k

with ``f_k`` = 0 before its start and 1 after its end. Every ``o_k`` is at most half of each
neighbouring segment's duration, so at most two segments move at once, and outside the
overlaps the motion is exactly on its segment.

Where the blend can go (derived here; the paper has no blending). In the overlap at corner
``W_c`` only segments ``c - 1`` and ``c`` move::

    q - W_c = -(1 - f_{c-1}) D_{c-1} + f_c D_c

and, ``f`` being monotone, ``1 - f_{c-1} <= alpha_c = 1 - f_{c-1}(T_{c-1} - o_c)`` and
``f_c <= beta_c = f_c(o_c)`` there. So every joint stays inside the box
``|q_j - W_c,j| <= alpha_c |D_{c-1},j| + beta_c |D_c,j|`` about the corner, and so does the
bridge's linear interpolation between samples: the overlap's end instants are samples, and a
box is convex. By the displacement bound of the certified check (``MotionBound``:
every point of the arm, relative to the static world and to its other links, moves by at most
``sum_j R_j |dq_j|`` from ``W_c``), every clearance in the box is at least the corner's minus
``E_c = sum_j R_j (alpha_c |D_{c-1},j| + beta_c |D_c,j|)``. The corner is a point of the
certified polyline, so its clearance is at least the certified lower bound of the path's. The
caller gives the slack ``allowed_m`` (certified lower bound minus what the motion must keep:
its tracking envelope), and :func:`blend` keeps every ``E_c <= allowed_m``: the blended motion
keeps the certificate, with the same envelope.

A stop inside an overlap. The envelope (app.service.envelope) counts a quick stop's
deviation from the path's line, and relies on its travel *along* the line staying on the
planned segment: true on a segment, whose own deceleration to the corner is gentler than the
quick stop's, but not on a curve, where the arm brakes along its tangent. So ``E_c`` also
counts, per joint, the longest quick-stop travel from any speed the overlap reaches,
``v_j^2 / (2 A_j)`` (``A_j`` the quick stop's deceleration, ``brake_accel``), on top of the
box: a stop begun in the overlap ends within the box grown by it. Outside the overlaps a
stop behaves as on an unblended segment.

Limits. In an overlap velocity, acceleration and jerk are the sums of the two segments'. Each
segment's jerk is piecewise constant (ruckig's seven phases), so the sum's jerk is constant
between the union of both segments' phase boundaries, its acceleration linear and its velocity
quadratic there: the check evaluates the sum at every boundary and at each interval's
acceleration root, which finds the exact maxima (up to float rounding, :data:`LIMIT_TOL`).
An overlap that would exceed a limit is shortened (x :data:`SHRINK`) until it does not, or
dropped (the corner is then a stop, as before).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
import ruckig

from app.motion.trajectory import (
    JointTrajectory,
    ParameterisationError,
    ProfileSampler,
    segment_profile,
)

LIMIT_TOL = 1e-9
"""Relative slack on the limits in the overlap check (float rounding)."""
SHRINK = 0.7
"""Factor an overlap is shortened by while it exceeds a limit or the allowance; then it is
lengthened again by bisection (:data:`_REFINE` steps) towards the last one that did not fit."""
_REFINE = 8
MIN_OVERLAP_S = 1e-3
"""Shorter overlaps are not worth a blend [s] (the corner stays a stop)."""


@dataclass(frozen=True)
class Corner:
    """One blended corner.

    Attributes:
        index: The waypoint (1..N-2).
        overlap_s: How long its two segments move together [s] (0: not blended, a stop).
        window_s: (start, end) of the overlap on the motion's clock [s].
        deviation_m: The bound ``E_c`` [m] on how much nearer anything gets than at the corner
            (quick stops begun in the overlap included).
    """

    index: int
    overlap_s: float
    window_s: tuple[float, float]
    deviation_m: float


@dataclass(frozen=True)
class Blended:
    """A blended trajectory and its corners.

    Attributes:
        trajectory: The motion (waypoint_times: when the motion passes nearest each waypoint,
            the middle of its overlap; the ends as before).
        corners: Per interior waypoint, in order.
        rest_to_rest_s: The duration of the motion it replaces [s].
    """

    trajectory: JointTrajectory
    corners: tuple[Corner, ...]
    rest_to_rest_s: float


class _Segment:
    """Segment k: its ruckig move over the joints it moves, in all n joints."""

    def __init__(self, a: np.ndarray, b: np.ndarray, traj: JointTrajectory) -> None:
        self.a, self.d = a, b - a
        self.mv = np.flatnonzero(a != b)
        self.ruckig: ruckig.Trajectory | None = None
        self.T = 0.0
        self.knots = np.zeros(1)
        if self.mv.size:
            self.ruckig = segment_profile(a[self.mv], b[self.mv], traj.max_velocity[self.mv],
                                          traj.max_acceleration[self.mv],
                                          traj.max_jerk[self.mv])
            self.T = float(self.ruckig.duration)
            # Every joint's phase boundaries (phase synchronisation shares them; the union
            # costs nothing if it does).
            profiles = self.ruckig.profiles[0]
            cuts = [np.cumsum(prof.t) for prof in profiles]
            self.knots = np.unique(np.clip(np.concatenate([[0.0, self.T], *cuts]), 0, self.T))
            self._phases = ProfileSampler(profiles)
        # The joint that moves most gives f (phase synchronisation: all joints share it).
        self._lead = int(np.argmax(np.abs(self.d))) if self.mv.size else -1

    def at(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(displacement from a, velocity, acceleration), each (n,), at local time tau [s]
        (one time: ruckig's own at_time; many: :meth:`sample`)."""
        n = self.d.size
        if self.ruckig is None or tau <= 0.0:
            return np.zeros(n), np.zeros(n), np.zeros(n)
        if tau >= self.T:
            return self.d.copy(), np.zeros(n), np.zeros(n)
        p, v, acc = self.ruckig.at_time(tau)
        out = np.zeros((3, n))
        out[0, self.mv] = np.asarray(p) - self.a[self.mv]
        out[1, self.mv] = v
        out[2, self.mv] = acc
        return out[0], out[1], out[2]

    def sample(self, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(displacement from a, velocity, acceleration), each (m, n), at local times
        ``taus`` (m,) [s]: zero before the start, the whole displacement at rest after the
        end (ruckig's ``at_time`` per time gives the same, one call each)."""
        taus = np.asarray(taus, dtype=float)
        out = np.zeros((3, taus.size, self.d.size))
        if self.ruckig is None:
            return out[0], out[1], out[2]
        out[0][taus >= self.T] = self.d
        inside = (taus > 0.0) & (taus < self.T)
        if inside.any():
            p, v, acc = self._phases.at(taus[inside])
            rows = np.flatnonzero(inside)[:, None]
            out[0][rows, self.mv] = p - self.a[self.mv]
            out[1][rows, self.mv] = v
            out[2][rows, self.mv] = acc
        return out[0], out[1], out[2]

    def fraction(self, tau: float) -> float:
        """f(tau) in [0, 1]."""
        if self.ruckig is None:
            return 1.0
        return float(np.clip(self.at(tau)[0][self._lead] / self.d[self._lead], 0.0, 1.0))


def _deviation(bound_radii: np.ndarray, s0: _Segment, s1: _Segment, o: float,
               brake: np.ndarray) -> float:
    """E_c [m] of an overlap ``o`` [s] at the corner between ``s0`` and ``s1``: the box and
    ``brake`` (n,), the longest quick-stop travel per joint in the overlap [m, rad]."""
    alpha = 1.0 - s0.fraction(s0.T - o)
    beta = s1.fraction(o)
    return float(bound_radii @ (alpha * np.abs(s0.d) + beta * np.abs(s1.d) + brake))


def _within_limits(s0: _Segment, s1: _Segment, o: float, traj: JointTrajectory
                   ) -> np.ndarray | None:
    """The overlap's peak speed per joint (n,) [m/s, rad/s] if the sum of the two segments
    over their overlap ``o`` keeps every joint's velocity, acceleration and jerk limit, else
    None (module docstring: exact maxima)."""
    start = s0.T - o  # s1 starts at s0's local time `start`
    knots = np.unique(np.concatenate([s0.knots[(s0.knots > start) & (s0.knots < s0.T)],
                                      s1.knots[(s1.knots > 0) & (s1.knots < o)] + start,
                                      [start, s0.T]]))

    def state(t: float) -> tuple[np.ndarray, np.ndarray]:
        _, v0, a0 = s0.at(t)
        _, v1, a1 = s1.at(t - start)
        return v0 + v1, a0 + a1

    vmax = traj.max_velocity * (1 + LIMIT_TOL) + 1e-12
    amax = traj.max_acceleration * (1 + LIMIT_TOL) + 1e-12
    jmax = traj.max_jerk * (1 + 1e-6) + 1e-9  # jerk from a difference quotient: looser
    v0, prev_a = state(float(knots[0]))
    peak = np.abs(v0)
    for t0, t1 in itertools.pairwise(knots):
        v1, a1 = state(float(t1))
        h = float(t1 - t0)
        peak = np.maximum(peak, np.abs(v1))
        if np.any(np.abs(v1) > vmax) or np.any(np.abs(a1) > amax):
            return None
        if h > 1e-9 and np.any(np.abs(a1 - prev_a) / h > jmax):
            return None
        # Velocity extremum inside the interval, where the (linear) acceleration crosses 0.
        cross = (prev_a * a1 < 0.0)
        if np.any(cross):
            for j in np.flatnonzero(cross).tolist():
                tz = float(t0 + h * prev_a[j] / (prev_a[j] - a1[j]))
                vz, _ = state(tz)
                peak[j] = max(peak[j], abs(vz[j]))
                if abs(vz[j]) > vmax[j]:
                    return None
        prev_a = a1
    return peak


def _overlap(bound_radii: np.ndarray, s0: _Segment, s1: _Segment, allowed_m: float,
             traj: JointTrajectory, brake_accel: np.ndarray) -> tuple[float, float]:
    """A long overlap [s] at one corner within the limits and ``allowed_m``, and its
    deviation bound [m] (0, 0: not blended). Every overlap returned was checked; neither the
    bound nor the limits need be monotone in the overlap (then it may not be the longest)."""
    if s0.ruckig is None or s1.ruckig is None or allowed_m <= 0.0:
        return 0.0, 0.0
    def deviation_if_fits(o: float) -> float | None:
        # alpha, beta <= 1/2 keep every joint between the corner's neighbours (so inside
        # the joint limits the waypoints are in): q_j >= W_c - (|D_{c-1}| + |D_c|) / 2.
        if 1.0 - s0.fraction(s0.T - o) > 0.5 or s1.fraction(o) > 0.5:
            return None
        peak = _within_limits(s0, s1, o, traj)
        if peak is None:
            return None
        e = _deviation(bound_radii, s0, s1, o, peak**2 / (2.0 * brake_accel))
        return e if e <= allowed_m else None

    # Down from the longest possible by SHRINK to the first that fits, then up again by
    # bisection towards the last that did not (a few checks, not a scan).
    hi = 0.5 * min(s0.T, s1.T)
    o = hi
    while o >= MIN_OVERLAP_S:
        e = deviation_if_fits(o)
        if e is not None:
            break
        hi, o = o, o * SHRINK
    else:
        return 0.0, 0.0
    best = (o, e)
    lo = o
    for _ in range(_REFINE):
        if hi - lo < 1e-3 * hi:
            break
        mid = 0.5 * (lo + hi)
        e_mid = deviation_if_fits(mid)
        if e_mid is not None:
            lo, best = mid, (mid, e_mid)
        else:
            hi = mid
    return best


def blend(traj: JointTrajectory, radii: np.ndarray | tuple[float, ...],
          allowed_m: float, brake_accel: np.ndarray | None = None) -> Blended:
    """Blend the corners of a rest-to-rest trajectory, each within ``allowed_m``.

    Args:
        traj: From :func:`app.motion.trajectory.parameterise` (its limits are kept).
        radii: (n,) the displacement bound's R_j of the arm's active joints (``MotionBound
            .radii`` of the certified check; 1 for the prismatic lift) [m/rad, m/m].
        allowed_m: How much nearer than the certified lower bound the motion may come [m]
            (that bound minus the clearance the motion must keep); <= 0: no blend.
        brake_accel: (n,) the quick stop's deceleration per joint [m/s^2, rad/s^2] (module
            docstring); default: the unscaled acceleration limits
            (``max_acceleration / velocity_scale``), at which the drives quick-stop.

    Returns:
        The blended motion; with no interior waypoint, or nothing to gain, ``traj`` itself.

    Raises:
        ParameterisationError: ruckig failed on a segment, or ``radii`` has the wrong shape.
    """
    r = np.asarray(radii, dtype=float)
    n = len(traj.joint_names)
    if r.shape != (n,) or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ParameterisationError(f"radii must be ({n},) finite and >= 0, got {r}")
    brake = (traj.max_acceleration / traj.velocity_scale if brake_accel is None
             else np.asarray(brake_accel, dtype=float))
    if brake.shape != (n,) or not np.all(np.isfinite(brake)) or np.any(brake <= 0):
        raise ParameterisationError(f"brake_accel must be ({n},) finite and > 0, got {brake}")
    full = traj.joint_waypoints
    if full.shape[0] < 3 or not math.isfinite(allowed_m) or allowed_m <= 0.0:
        return Blended(traj, (), traj.duration)
    segs = [_Segment(a, b, traj) for a, b in itertools.pairwise(full)]
    # A joint that moves must have a radius: a zero radius would make its motion free.
    for s in segs:
        if np.any(r[s.mv] == 0.0):
            raise ParameterisationError("radii are 0 for a joint the path moves")
    overlaps, devs = [], []
    for s0, s1 in itertools.pairwise(segs):
        o, e = _overlap(r, s0, s1, allowed_m, traj, brake)
        overlaps.append(o)
        devs.append(e)
    starts = [0.0]
    for k in range(1, len(segs)):
        starts.append(starts[-1] + segs[k - 1].T - overlaps[k - 1])
    duration = starts[-1] + segs[-1].T
    corners = tuple(
        Corner(index=c + 1, overlap_s=overlaps[c],
               window_s=(starts[c + 1], starts[c + 1] + overlaps[c]), deviation_m=devs[c])
        for c in range(len(overlaps)))
    if not any(overlaps):
        return Blended(traj, corners, traj.duration)

    # Samples: the grid, each segment's start and end (the overlaps' ends) and the ends.
    edges = np.array(sorted({0.0, duration, *starts, *(s + g.T for s, g in zip(starts, segs,
                                                                              strict=True))}))
    edges = edges[(edges >= 0.0) & (edges <= duration)]
    grid = np.arange(0.0, duration, traj.dt)
    near = np.min(np.abs(grid[:, None] - edges[None, :]), axis=1) < 1e-9
    times = np.unique(np.concatenate([grid[~near], edges]))
    pos = np.tile(full[0], (times.size, 1)).astype(float)
    vel = np.zeros_like(pos)
    acc = np.zeros_like(pos)
    for t_start, g in zip(starts, segs, strict=True):
        if g.ruckig is None:
            continue
        # Done where the motion's own clock says so (t_start + T, as the edges were made),
        # not where times - t_start rounds to just below T.
        p, v, a = g.sample(np.where(times >= t_start + g.T, g.T, times - t_start))
        pos += p
        vel += v
        acc += a
    pos[-1] = full[-1]  # exactly the goal (the sum of the displacements, up to rounding)
    _check(traj, times, vel, acc)
    passes = [0.0] + [c.window_s[0] + 0.5 * c.overlap_s if c.overlap_s else c.window_s[0]
                      for c in corners] + [duration]
    arrays = {"times": times, "positions": pos, "velocities": vel, "accelerations": acc,
              "waypoint_times": np.array(passes),
              "peak_velocity": np.max(np.abs(vel), axis=0)}
    for arr in arrays.values():
        arr.setflags(write=False)
    out = replace(traj, duration=float(duration), **arrays)
    return Blended(out, corners, traj.duration)


def _check(traj: JointTrajectory, times: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
    """Refuse a sampled result beyond a limit (defence in depth; the overlaps were checked)."""
    if np.any(np.diff(times) <= 0):
        raise ParameterisationError("blended samples are not strictly increasing in time")
    if np.any(np.abs(vel) > traj.max_velocity * (1 + 1e-6) + 1e-9) or \
            np.any(np.abs(acc) > traj.max_acceleration * (1 + 1e-6) + 1e-9):
        raise ParameterisationError("the blended trajectory exceeds a velocity or "
                                    "acceleration limit")
