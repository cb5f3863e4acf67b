"""Tests for app/motion/blending.py: against an independent check of where the motion goes.

The oracle knows nothing of overlaps: every sample, and the point halfway to the next one (the
bridge interpolates linearly), must lie on a segment of the polyline, or within the allowed
displacement bound ``sum_j R_j |q_j - W_c,j|`` of one of its corners; velocities and
accelerations within the limits at every sample, jerk (a difference quotient of the
accelerations: an average of the jerk) within its limit, and every joint within its limits.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.motion.blending import blend
from app.motion.trajectory import JointTrajectory, ParameterisationError, parameterise
from robot_description.parameters import load_parameters

PARAMS = load_parameters()
_J = [j for j in PARAMS.arm("middle").joints if not j.passive]
RADII = np.array([1.0, 0.62, 0.33, 0.12, 0.1, 0.08])  # [m/m, m/rad], as MotionBound.radii


def _on_polyline(q: np.ndarray, wp: np.ndarray) -> float:
    """Smallest distance [joint units] of q from the polyline's straight segments."""
    best = np.inf
    for a, b in itertools.pairwise(wp):
        d = b - a
        L2 = float(d @ d)
        f = 0.0 if L2 == 0 else float(np.clip((q - a) @ d / L2, 0.0, 1.0))
        best = min(best, float(np.linalg.norm(q - (a + f * d))))
    return best


def _allowed_at(q: np.ndarray, wp: np.ndarray, brake: np.ndarray) -> float:
    """Smallest displacement bound [m] from an interior corner of q, grown per joint by the
    travel ``brake`` of a quick stop begun at q."""
    return min(float(RADII @ (np.abs(q - c) + brake)) for c in wp[1:-1])


def _oracle(traj: JointTrajectory, allowed: float) -> None:
    """Off the polyline, a sample (with its quick stop at the unscaled acceleration limits)
    and the midpoint to the next sample (the bridge's interpolation) stay within ``allowed``
    of a corner."""
    wp = traj.joint_waypoints
    full_accel = traj.max_acceleration / traj.velocity_scale
    stops = traj.velocities**2 / (2 * full_accel)
    pts = list(zip(traj.positions, stops, strict=True)) + list(zip(
        0.5 * (traj.positions[:-1] + traj.positions[1:]), np.maximum(stops[:-1], stops[1:]),
        strict=True))
    for q, brake in pts:
        if _on_polyline(q, wp) > 1e-9:
            assert _allowed_at(q, wp, brake) <= allowed * (1 + 1e-9) + 1e-12
    tol = 1e-6
    assert np.all(np.abs(traj.velocities) <= traj.max_velocity * (1 + tol) + 1e-12)
    assert np.all(np.abs(traj.accelerations) <= traj.max_acceleration * (1 + tol) + 1e-12)
    jerk = np.diff(traj.accelerations, axis=0) / np.diff(traj.times)[:, None]
    assert np.all(np.abs(jerk) <= traj.max_jerk * (1 + 1e-4) + 1e-9)
    lo = np.array([j.lower for j in _J]) - 1e-9
    hi = np.array([j.upper for j in _J]) + 1e-9
    assert np.all(traj.positions >= lo) and np.all(traj.positions <= hi)
    assert traj.positions[0] == pytest.approx(wp[0], abs=1e-12)
    assert traj.positions[-1] == pytest.approx(wp[-1], abs=1e-12)
    assert np.all(traj.velocities[[0, -1]] == 0.0)


@st.composite
def _paths(draw: st.DrawFn) -> np.ndarray:
    """(N, 6) polylines inside the middle arm's limits, N = 3..5; some joints held."""
    n = draw(st.integers(3, 5))
    rows: list[list[float]] = []
    for _ in range(n):
        row = [draw(st.floats(j.lower, j.upper)) for j in _J]
        if rows and draw(st.booleans()):
            for k in draw(st.lists(st.integers(0, 5), max_size=4)):
                row[k] = rows[-1][k]
        rows.append(row)
    return np.array(rows)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(_paths(), st.sampled_from([0.1, 0.25, 1.0]), st.sampled_from([0.002, 0.02, 0.2]))
def test_a_blended_motion_stays_where_its_bound_says_within_every_limit(
        path: np.ndarray, scale: float, allowed: float) -> None:
    traj = parameterise(PARAMS, "middle", path, {}, velocity_scale=scale, dt=0.02)
    out = blend(traj, RADII, allowed)
    _oracle(out.trajectory, allowed)
    assert out.trajectory.duration <= traj.duration + 1e-9
    assert out.rest_to_rest_s == traj.duration
    for c in out.corners:
        assert c.deviation_m <= allowed * (1 + 1e-9)
        assert c.overlap_s <= 0.5 * traj.duration


def test_the_oracle_catches_a_blend_beyond_its_bound() -> None:
    """A blend made with a larger allowance fails the oracle at the smaller one: the oracle
    can fail."""
    path = np.radians([[0, 0, 0, 0, 0, 0], [0, -20, 30, 0, 0, 0], [0, -25, 90, 0, 0, 0],
                       [0, -32.13, 130.18, 0, 0, 0]])
    path[:, 0] = 0.05
    traj = parameterise(PARAMS, "middle", path, {}, velocity_scale=0.25, dt=0.01)
    wide = blend(traj, RADII, 0.05)
    assert max(c.deviation_m for c in wide.corners) > 0.01
    with pytest.raises(AssertionError):
        _oracle(wide.trajectory, 0.002)
    _oracle(wide.trajectory, 0.05)


def test_the_paper_path_flows_through_its_corners() -> None:
    """A multi-waypoint motion is shorter blended, with the same limits; a two-waypoint one,
    or no allowance, is the rest-to-rest motion itself."""
    path = np.radians([[0, 0, 0, 0, 0, 0], [0, -20, 30, 0, 0, 0], [0, -25, 60, 0, 0, 0],
                       [0, -40, 90, 0, 0, 0], [0, -32.13, 130.18, 0, 0, 0]])
    path[:, 0] = 0.05
    traj = parameterise(PARAMS, "middle", path, {}, velocity_scale=0.25, dt=0.01)
    out = blend(traj, RADII, 0.03)
    assert out.trajectory.duration < traj.duration - 1.0
    assert all(c.overlap_s > 0 for c in out.corners)
    _oracle(out.trajectory, 0.03)
    assert blend(traj, RADII, 0.0).trajectory is traj
    two = parameterise(PARAMS, "middle", path[[0, -1]], {}, velocity_scale=0.25, dt=0.01)
    assert blend(two, RADII, 0.03).trajectory is two


def test_a_moving_joint_without_a_radius_is_refused() -> None:
    path = np.radians([[0, 0, 0, 0, 0, 0], [0, -20, 30, 0, 0, 0], [0, -25, 60, 0, 0, 10]])
    traj = parameterise(PARAMS, "middle", path, {}, velocity_scale=0.25, dt=0.01)
    with pytest.raises(ParameterisationError, match="radii are 0"):
        blend(traj, np.array([1.0, 0.6, 0.3, 0.1, 0.1, 0.0]), 0.02)
    with pytest.raises(ParameterisationError, match="radii must be"):
        blend(traj, np.array([1.0, 0.6]), 0.02)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(_paths(), st.sampled_from([0.1, 0.25, 1.0]))
def test_the_segments_sampled_at_once_agree_with_ruckig_time_by_time(
        path: np.ndarray, scale: float) -> None:
    # The blend samples each segment's profile for all times at once (its own evaluation of
    # ruckig's phases); ruckig's at_time, one call per time, is the oracle.
    from app.motion.blending import _Segment

    traj = parameterise(PARAMS, "middle", path, {}, scale, 0.01)
    for a, b in itertools.pairwise(traj.joint_waypoints):
        seg = _Segment(a, b, traj)
        if seg.ruckig is None:
            continue
        taus = np.concatenate([np.linspace(-0.1, seg.T + 0.1, 97), seg.knots,
                               seg.knots + 1e-7, seg.knots - 1e-7])
        p, v, acc = seg.sample(taus)
        for k, tau in enumerate(taus.tolist()):
            want = np.zeros((3, a.size))
            if tau >= seg.T:
                want[0] = b - a
            elif tau > 0.0:
                rp, rv, ra = seg.ruckig.at_time(tau)
                want[0, seg.mv] = np.asarray(rp) - a[seg.mv]
                want[1, seg.mv], want[2, seg.mv] = rv, ra
            got = np.stack([p[k], v[k], acc[k]])
            assert np.allclose(got, want, rtol=0, atol=1e-9), (tau, got, want)
