"""Time parameterisation of a planned joint-space polyline into a jerk-limited joint trajectory.

A path is either (N, 6) waypoints of the arm's six active joints (J1 lift [m], J2-J6 [rad]; all
of them may change along a segment) or (N, 2) waypoints of (J2, J3) with J1 and J4-J6 held.

The planner returns waypoints whose *straight* segments are certified collision-free, so the
timed motion must stay exactly on each segment: no blending and no corner cutting. Each
segment therefore becomes one rest-to-rest move computed by ruckig (community version, offline)
with ``Synchronization.Phase`` over every joint that moves on the segment (up to all six): each
follows the same normalised time profile scaled by its displacement, so
``q(t) = q_a + f(t) (q_b - q_a)`` with ``f`` rising from 0 to 1, which is a point of the segment
(in all six joints) at every instant, and every joint stays within its own limits (ruckig
slows the others down to the slowest joint's profile). The robot stops at every waypoint.

Why ruckig rather than toppra: toppra finds the time-optimal speed along a *given smooth*
geometric path under velocity/acceleration limits, but it has no jerk limit and its output is
a spline fitted to the path (through the waypoints, not along the polyline), so keeping the
motion on a polyline would need our own piecewise-linear path handling plus a stop at every
corner anyway. With a stop at every corner, each segment is a one-dimensional rest-to-rest
problem, which ruckig solves analytically (time-optimal, jerk-limited, limits respected by
construction, no solver tolerances) in microseconds; phase synchronisation gives the
"straight in joint space" property directly.

Limits (per joint, SI units: rad or m, s):

* velocity = ``limits.velocity * velocity_scale``;
* acceleration = ``limits.acceleration * velocity_scale`` (scaled too, so a slow plan is
  also gentle; for long velocity-limited moves the duration grows like ``1 / velocity_scale``);
* jerk = ``limits.jerk * velocity_scale`` if the robot parameters ever carry a ``jerk``
  field, otherwise :data:`DEFAULT_JERK_PER_ACCELERATION` times the scaled acceleration
  (full acceleration reached in 0.1 s).

For an (N, 2) path the joints not in it (J1, J4, J5, J6) are held at the given values for the
whole motion; a joint whose column is constant over a segment is held over that segment.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import ruckig

from app.errors import AppError
from robot_description.errors import UnknownName
from robot_description.parameters import ArmParams, JointLimits, RobotParams

VELOCITY_SCALE_RANGE: tuple[float, float] = (0.01, 1.0)
"""Allowed velocity_scale values (1 % to 100 % of the joint limits), inclusive."""

DEFAULT_JERK_PER_ACCELERATION = 10.0
"""Jerk limit [1/s] as a multiple of the acceleration limit when the parameters have none."""

PATH_JOINT_SUFFIXES: tuple[str, str] = ("j2_shoulder", "j3_elbow")
"""The joints the planner's (theta1, theta2) path columns drive, in column order."""

HELD_MATCH_TOL = 1e-6
"""Max difference [rad] between a held value given for J2/J3 and the path's first waypoint."""

ON_SEGMENT_TOL = 1e-9
"""Max perpendicular deviation [rad] from the segment accepted by the built-in self-check."""

LIMIT_TOL = 1e-9
"""Slack [rad/s, rad/s^2] on the velocity/acceleration self-check (floating-point rounding)."""

MAX_SAMPLES = 1_000_000
"""Upper bound on the number of samples (duration / dt), against runaway memory use."""

_TIME_MERGE_TOL = 1e-9  # grid instants this close [s] to a waypoint time are replaced by it


class TrajectoryError(AppError, ValueError):
    """Root of every error raised by the time parameterisation."""


class TrajectoryInputError(TrajectoryError):
    """Invalid input: unknown arm, bad velocity_scale or dt, malformed or out-of-limit path,
    missing/unknown/out-of-limit held joints. The message names the valid values."""


class ParameterisationError(TrajectoryError):
    """ruckig failed, or the result failed the self-check (off the segment, over a limit)."""


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A sampled joint trajectory for all active joints of one arm (arrays are read-only).

    Attributes:
        arm: Arm name, e.g. ``"middle"``.
        joint_names: The n active joints in chain order (``"<arm>_j1_lift"`` ... ``_j6_...``).
        path_joints: Indices into ``joint_names`` of the two planar joints (J2, J3).
        times: (K,) sample instants [s], strictly increasing, from 0 to ``duration``; a grid
            of step ``dt`` plus every waypoint time (so no sample interval spans a corner).
        positions: (K, n) joint positions [m for J1, rad otherwise].
        velocities: (K, n) joint velocities [m/s, rad/s].
        accelerations: (K, n) joint accelerations [m/s^2, rad/s^2].
        duration: Total time [s].
        peak_velocity: (n,) max |velocity| per joint over the samples [m/s, rad/s].
        velocity_scale: The scale applied to the joint limits, in [0.01, 1].
        waypoint_times: (N,) time [s] at which each path waypoint is reached (at rest).
        waypoints: (N, 2) the (J2, J3) columns [rad] of the path that was parameterised.
        max_velocity, max_acceleration, max_jerk: (n,) the scaled limits used
            [m/s, rad/s; m/s^2, rad/s^2; m/s^3, rad/s^3].
        dt: Sampling step [s] of the grid.
        joint_waypoints: (N, n) the full path of all active joints [m for J1, rad otherwise]
            (for an (N, 2) input: the held joints filled in).
    """

    arm: str
    joint_names: tuple[str, ...]
    path_joints: tuple[int, int]
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    duration: float
    peak_velocity: np.ndarray
    velocity_scale: float
    waypoint_times: np.ndarray
    waypoints: np.ndarray
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray
    dt: float
    joint_waypoints: np.ndarray


def _jerk_limit(limits: JointLimits, velocity_scale: float) -> float:
    jerk = getattr(limits, "jerk", None)  # robot.toml has no jerk today; use it if added
    if jerk is not None:
        return float(jerk) * velocity_scale
    return DEFAULT_JERK_PER_ACCELERATION * limits.acceleration * velocity_scale


def _check_scalar(
    name: str, value: object, lo: float | None = None, hi: float | None = None
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TrajectoryInputError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise TrajectoryInputError(f"{name} must be finite, got {value}")
    if lo is not None and hi is not None and not lo <= value <= hi:
        raise TrajectoryInputError(f"{name} must be in [{lo}, {hi}], got {value}")
    return value


def _arm(params: RobotParams, arm_name: str) -> ArmParams:
    try:
        return params.arm(arm_name)
    except (UnknownName, TypeError) as exc:
        raise TrajectoryInputError(str(exc) or f"unknown arm {arm_name!r}") from None


def _limit_text(lim: JointLimits, v: float) -> str:
    if lim.kind == "prismatic":
        return f"{lim.name} = {v:.6g} m, outside [{lim.lower:.6g}, {lim.upper:.6g}] m"
    return (f"{lim.name} = {math.degrees(v):.4f} deg, outside [{math.degrees(lim.lower):.4f}, "
            f"{math.degrees(lim.upper):.4f}] deg")


def _path(path: object, active: Sequence[JointLimits], path_idx: tuple[int, int]) -> np.ndarray:
    """The validated (N, 2) (J2, J3) or (N, n) all-active-joint path, read-only."""
    n = len(active)
    try:
        arr = np.array(path, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryInputError(
            f"path must be an (N, 2) or (N, {n}) array [m, rad]: {exc}") from None
    if arr.ndim != 2 or arr.shape[1] not in (2, n):
        raise TrajectoryInputError(f"path must have shape (N, 2), got {arr.shape}; or (N, {n}) "
                                   "of all active joints")
    if arr.shape[0] < 2:
        raise TrajectoryInputError(f"path needs at least 2 waypoints, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise TrajectoryInputError("path must be finite (no NaN or inf)")
    limits = [active[i] for i in path_idx] if arr.shape[1] == 2 else list(active)
    for col, lim in enumerate(limits):
        bad = np.flatnonzero((arr[:, col] < lim.lower - 1e-9) | (arr[:, col] > lim.upper + 1e-9))
        if bad.size:
            k = int(bad[0])
            raise TrajectoryInputError(f"path waypoint {k} has {_limit_text(lim, arr[k, col])}")
    arr.setflags(write=False)
    return arr


def _held(
    held: Mapping[str, float],
    arm: ArmParams,
    active: Sequence[JointLimits],
    path_idx: Sequence[int],
    start: np.ndarray,
) -> np.ndarray:
    """(n,) start values of the active joints: ``held``, with the path's joints ``path_idx``
    taken from its first waypoint ``start`` (a held value given for one must match it)."""
    if not isinstance(held, Mapping):
        raise TrajectoryInputError(f"held must be a mapping of joint name to value, got {held!r}")
    names = [j.name for j in active]
    by_key = {}
    for i, j in enumerate(active):
        by_key[j.name] = i
        by_key[j.name.removeprefix(f"{arm.name}_")] = i
    values = np.full(len(active), np.nan)
    for key, raw in held.items():
        if key not in by_key:
            raise TrajectoryInputError(
                f"held has unknown joint {key!r}; valid (active joints of arm {arm.name!r}): "
                f"{tuple(names)}"
            )
        i = by_key[key]
        values[i] = _check_scalar(f"held[{key!r}]", raw)
    for k, i in enumerate(path_idx):
        if not math.isnan(values[i]) and abs(values[i] - start[k]) > HELD_MATCH_TOL:
            raise TrajectoryInputError(
                f"held[{names[i]!r}] = {float(values[i])!r} disagrees with the path's first "
                f"waypoint {float(start[k])!r} [m or rad] (tolerance {HELD_MATCH_TOL})"
            )
        values[i] = start[k]
    missing = [names[i] for i in range(len(active)) if math.isnan(values[i])]
    if missing:
        raise TrajectoryInputError(f"held lacks the joint(s) {tuple(missing)}")
    for i, j in enumerate(active):
        if not j.contains(values[i]):
            raise TrajectoryInputError(
                f"held[{j.name!r}] = {float(values[i])!r} is outside [{j.lower!r}, {j.upper!r}]"
            )
    return values


def segment_profile(
    a: np.ndarray, b: np.ndarray, vmax: np.ndarray, amax: np.ndarray, jmax: np.ndarray
) -> ruckig.Trajectory:
    """One rest-to-rest, phase-synchronised ruckig trajectory from a to b (len(a) DoF; the
    limits (len(a),) [m/s, rad/s; /s^2; /s^3]). Also app.motion.blending's segments.

    Raises:
        ParameterisationError: ruckig refused or failed.
    """
    dof = len(a)
    inp = ruckig.InputParameter(dof)
    inp.current_position = a.tolist()
    inp.target_position = b.tolist()
    inp.current_velocity = inp.target_velocity = [0.0] * dof
    inp.current_acceleration = inp.target_acceleration = [0.0] * dof
    inp.max_velocity = vmax.tolist()
    inp.max_acceleration = amax.tolist()
    inp.max_jerk = jmax.tolist()
    inp.synchronization = ruckig.Synchronization.Phase
    traj = ruckig.Trajectory(dof)
    try:
        result = ruckig.Ruckig(dof).calculate(inp, traj)
    except RuntimeError as exc:  # ruckig raises on invalid input in the Python bindings
        raise ParameterisationError(f"ruckig refused the segment {a} -> {b}: {exc}") from None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise ParameterisationError(f"ruckig failed on the segment {a} -> {b}: {result}")
    return traj


def _sample_times(waypoint_times: np.ndarray, dt: float) -> np.ndarray:
    duration = float(waypoint_times[-1])
    if duration / dt > MAX_SAMPLES:
        raise TrajectoryInputError(
            f"dt = {dt} s gives more than {MAX_SAMPLES} samples over {duration:.3f} s; "
            f"use dt >= {duration / MAX_SAMPLES:.3e} s"
        )
    grid = np.arange(0.0, duration, dt) if duration > 0 else np.zeros(1)
    near = np.min(np.abs(grid[:, None] - waypoint_times[None, :]), axis=1) < _TIME_MERGE_TOL
    return np.unique(np.concatenate([grid[~near], waypoint_times]))


class ProfileSampler:
    """ruckig's profiles of one move evaluated at many times at once.

    Each joint's profile is seven phases of constant jerk ``j_k`` lasting ``t_k``, with the
    position, velocity and acceleration ``p_k, v_k, a_k`` at each phase's start, so in phase
    ``k`` at ``dt`` after its start: ``p = p_k + v_k dt + a_k dt^2 / 2 + j_k dt^3 / 6`` (and
    its derivatives), as ruckig's own ``at_time`` computes it. A rest-to-rest move has no
    brake or pre-acceleration phase; one that has them is refused here.
    """

    def __init__(self, profiles: list[ruckig.Profile]) -> None:
        if any(pr.brake.duration > 0.0 or pr.accel.duration > 0.0 for pr in profiles):
            raise ParameterisationError("a sampled move must start at rest (no brake phase)")
        self.ends = np.array([np.cumsum(pr.t) for pr in profiles])  # (J, 7)
        self.starts = self.ends - np.array([pr.t for pr in profiles])
        self.j = np.array([pr.j for pr in profiles])  # (J, 7)
        self.a = np.array([pr.a for pr in profiles])[:, :7]
        self.v = np.array([pr.v for pr in profiles])[:, :7]
        self.p = np.array([pr.p for pr in profiles])[:, :7]

    def at(self, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration), each (m, J), at ``taus`` (m,) [s] within the
        move."""
        J = self.j.shape[0]
        k = np.empty((taus.size, J), dtype=np.intp)
        for i in range(J):  # a joint's phase of each time (J is at most six)
            k[:, i] = np.minimum(np.searchsorted(self.ends[i], taus, side="right"), 6)
        cols = np.arange(J)[None, :]
        dt = taus[:, None] - self.starts[cols, k]
        j, a, v = self.j[cols, k], self.a[cols, k], self.v[cols, k]
        pos = self.p[cols, k] + dt * (v + dt * (a / 2.0 + dt * j / 6.0))
        vel = v + dt * (a + dt * j / 2.0)
        acc = a + dt * j
        return pos, vel, acc



def parameterise(
    params: RobotParams,
    arm_name: str,
    path: np.ndarray | Sequence[Sequence[float]],
    held: Mapping[str, float],
    velocity_scale: float = 0.25,
    dt: float = 0.01,
) -> JointTrajectory:
    """Time-parameterise a joint-space polyline into a trajectory of all the arm's active joints.

    Args:
        params: The robot parameters (joint limits in SI units).
        arm_name: ``"middle"``, ``"left"`` or ``"right"``.
        path: (N, 6) waypoints of the active joints J1..J6 [m, rad] (the order of
            ``joint_names``), or (N, 2) waypoints of (J2, J3) [rad]; N >= 2, finite, inside the
            joint limits. Consecutive duplicate waypoints are allowed (a zero-length segment
            takes 0 s; so does a segment too short for ruckig to time, below ~1e-12).
        held: Values of the joints not in the path (for an (N, 2) path: J1 [m], J4, J5, J6
            [rad]), keyed by full name (``"middle_j1_lift"``) or suffix (``"j1_lift"``). Values
            for joints in the path may be given; they must match the first waypoint within
            :data:`HELD_MATCH_TOL`.
        velocity_scale: Fraction of the joint velocity (and acceleration, jerk) limits to use,
            in [0.01, 1.0].
        dt: Sampling step [s], > 0.

    Returns:
        The sampled trajectory; it stops (zero velocity and acceleration) at every waypoint.

    Raises:
        TrajectoryInputError: invalid input (the message names the valid values).
        ParameterisationError: ruckig failed or the result failed the self-check.
    """
    arm = _arm(params, arm_name)
    scale = _check_scalar("velocity_scale", velocity_scale, *VELOCITY_SCALE_RANGE)
    dt = _check_scalar("dt", dt)
    if dt <= 0:
        raise TrajectoryInputError(f"dt must be > 0 s, got {dt}")
    active = [j for j in arm.joints if not j.passive]
    names = tuple(j.name for j in active)
    path_idx = (
        names.index(f"{arm.name}_{PATH_JOINT_SUFFIXES[0]}"),
        names.index(f"{arm.name}_{PATH_JOINT_SUFFIXES[1]}"),
    )
    given = _path(path, active, path_idx)
    cols = path_idx if given.shape[1] == 2 else tuple(range(len(active)))
    rest = _held(held, arm, active, cols, given[0])
    full = np.tile(rest, (given.shape[0], 1))
    full[:, list(cols)] = given
    full.setflags(write=False)
    waypoints = full[:, list(path_idx)]
    waypoints.setflags(write=False)

    vmax = np.array([j.velocity * scale for j in active])
    amax = np.array([j.acceleration * scale for j in active])
    jmax = np.array([_jerk_limit(j, scale) for j in active])

    segments: list[tuple[ruckig.Trajectory, np.ndarray] | None] = []
    durations = []
    for a, b in itertools.pairwise(full):
        mv = np.flatnonzero(a != b)  # the joints this segment moves; the others stay exact
        if mv.size == 0:
            segments.append(None)
            durations.append(0.0)
            continue
        traj = segment_profile(a[mv], b[mv], vmax[mv], amax[mv], jmax[mv])
        segments.append((traj, mv))
        durations.append(float(traj.duration))
    waypoint_times = np.concatenate([[0.0], np.cumsum(durations)])
    times = _sample_times(waypoint_times, dt)

    K, n = times.size, len(active)
    pos = np.tile(rest, (K, 1))  # overwritten below from the segments and waypoints
    vel = np.zeros((K, n))
    acc = np.zeros((K, n))
    # Segment k owns (t_k, t_{k+1}]; waypoint instants get the exact waypoint at rest.
    seg_of = np.clip(np.searchsorted(waypoint_times, times, side="left") - 1, 0, len(segments) - 1)
    at_waypoint = np.isin(times, waypoint_times)
    for s, seg in enumerate(segments):
        if seg is None:
            continue
        traj, mv = seg
        ks = np.flatnonzero((seg_of == s) & ~at_waypoint)
        pos[ks] = full[s]  # the joints this segment holds
        if ks.size:  # all its samples at once (ProfileSampler: as ruckig's at_time each)
            p, v, a = ProfileSampler(traj.profiles[0]).at(times[ks] - waypoint_times[s])
            rows = ks[:, None]
            pos[rows, mv], vel[rows, mv], acc[rows, mv] = p, v, a
    # The last waypoint reached at that instant (several share one when segments take 0 s),
    # except at t = 0, which is always the first waypoint (where the robot is).
    wp_index = np.searchsorted(waypoint_times, times[at_waypoint], side="right") - 1
    wp_index[times[at_waypoint] == 0.0] = 0
    pos[np.flatnonzero(at_waypoint)] = full[wp_index]

    _self_check(times, pos, vel, acc, full, waypoint_times, vmax, amax)
    for arr in (times, pos, vel, acc, waypoint_times, vmax, amax, jmax):
        arr.setflags(write=False)
    peak = np.max(np.abs(vel), axis=0)
    peak.setflags(write=False)
    return JointTrajectory(
        arm=arm.name,
        joint_names=names,
        path_joints=path_idx,
        times=times,
        positions=pos,
        velocities=vel,
        accelerations=acc,
        duration=float(waypoint_times[-1]),
        peak_velocity=peak,
        velocity_scale=scale,
        waypoint_times=waypoint_times,
        waypoints=waypoints,
        max_velocity=vmax,
        max_acceleration=amax,
        max_jerk=jmax,
        dt=dt,
        joint_waypoints=full,
    )


def _self_check(
    times: np.ndarray,
    q: np.ndarray,
    vel: np.ndarray,
    acc: np.ndarray,
    waypoints: np.ndarray,
    waypoint_times: np.ndarray,
    vmax: np.ndarray,
    amax: np.ndarray,
) -> None:
    """Refuse a result that leaves its segment or exceeds a limit (defence in depth).

    q, vel, acc: (K, n); waypoints: (N, n) [m, rad]. The deviation from the segment is the
    Euclidean one in the joint coordinates (m for J1, rad otherwise).
    """
    seg = np.clip(np.searchsorted(waypoint_times, times, side="left") - 1, 0, len(waypoints) - 2)
    a, b = waypoints[seg], waypoints[seg + 1]
    d = b - a
    length = np.linalg.norm(d, axis=1)
    rel = q - a
    moving = length > 0
    u = np.zeros_like(d)
    u[moving] = d[moving] / length[moving, None]
    along = np.sum(rel * u, axis=1)
    perp = np.linalg.norm(rel - along[:, None] * u, axis=1)
    off = np.where(moving, perp, np.linalg.norm(rel, axis=1))
    if (
        np.any(off > ON_SEGMENT_TOL)
        or np.any(along < -ON_SEGMENT_TOL)
        or np.any(along > length + ON_SEGMENT_TOL)
    ):
        raise ParameterisationError(
            f"trajectory leaves its straight segment by {float(np.max(off)):.3e} "
            "(phase synchronisation failed)"
        )
    if np.any(np.abs(vel) > vmax + LIMIT_TOL) or np.any(np.abs(acc) > amax + LIMIT_TOL):
        raise ParameterisationError("trajectory exceeds a scaled velocity or acceleration limit")


def sample(traj: JointTrajectory, t: float) -> np.ndarray:
    """Positions (n,) [m, rad] at time t [s], by linear interpolation between samples.

    Samples include every waypoint time, so an interval never spans a corner and the result
    stays on the polyline; the interpolation error is at most ``max_acceleration * dt**2 / 8``
    per joint. t is clamped to [0, duration] (before the start: the start; after the end: the
    final pose), so a control loop may run a little past the end safely.

    Raises:
        TrajectoryInputError: t is not a finite number.
    """
    t = _check_scalar("t", t)
    times = traj.times
    if t <= times[0]:
        return traj.positions[0].copy()
    if t >= times[-1]:
        return traj.positions[-1].copy()
    k = int(np.searchsorted(times, t, side="right")) - 1
    w = (t - times[k]) / (times[k + 1] - times[k])
    return (1.0 - w) * traj.positions[k] + w * traj.positions[k + 1]
