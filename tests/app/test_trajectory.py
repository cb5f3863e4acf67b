"""Tests for app/motion/trajectory.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.motion.trajectory import (
    DEFAULT_JERK_PER_ACCELERATION,
    JointTrajectory,
    ParameterisationError,
    TrajectoryError,
    TrajectoryInputError,
    parameterise,
    sample,
)
from robot_description.parameters import load_parameters

PARAMS = load_parameters()
HELD = {"j1_lift": 0.12, "j4_wrist_yaw": 0.3, "j5_wrist_pitch": -0.2, "j6_wrist_roll": 1.0}
LIM = math.radians(169.0)  # inside the +-170 deg J2/J3 limits


def _deviation(traj: JointTrajectory) -> tuple[float, float]:
    """Max perpendicular distance of the (J2, J3) samples from their own segment, and the max
    overshoot beyond the segment's ends (both rad)."""
    q = traj.positions[:, list(traj.path_joints)]
    wt, wp = traj.waypoint_times, traj.waypoints
    seg = np.clip(np.searchsorted(wt, traj.times, side="left") - 1, 0, len(wp) - 2)
    a, b = wp[seg], wp[seg + 1]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    rel = q - a
    perp = np.zeros(len(q))
    along_out = np.zeros(len(q))
    m = length > 0
    u = d[m] / length[m, None]
    perp[m] = np.abs(rel[m, 0] * u[:, 1] - rel[m, 1] * u[:, 0])
    along = rel[m, 0] * u[:, 0] + rel[m, 1] * u[:, 1]
    along_out[m] = np.maximum(-along, along - length[m])
    perp[~m] = np.hypot(rel[~m, 0], rel[~m, 1])
    return float(perp.max()), float(along_out.max())


def _limits_ok(traj: JointTrajectory) -> None:
    arm = PARAMS.arm(traj.arm)
    scale = traj.velocity_scale
    for i, name in enumerate(traj.joint_names):
        j = arm.joint(name)
        assert np.all(np.abs(traj.velocities[:, i]) <= j.velocity * scale + 1e-9), name
        assert np.all(np.abs(traj.accelerations[:, i]) <= j.acceleration * scale + 1e-9), name


polylines = st.lists(
    st.tuples(st.floats(-LIM, LIM), st.floats(-LIM, LIM)), min_size=2, max_size=6
).map(np.array)


class TestGeometry:
    @settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(path=polylines, scale=st.floats(0.2, 1.0), arm=st.sampled_from(["middle", "left"]))
    def test_random_polylines_stay_on_segments_within_limits(self, path, scale, arm):
        traj = parameterise(PARAMS, arm, path, HELD, velocity_scale=scale, dt=0.02)
        perp, out = _deviation(traj)
        assert perp < 1e-9
        assert out < 1e-9
        _limits_ok(traj)
        np.testing.assert_array_equal(traj.positions[0, [1, 2]], path[0])
        if traj.duration > 0:
            np.testing.assert_array_equal(traj.positions[-1, [1, 2]], path[-1])
        else:  # a displacement too small for ruckig to time (e.g. 1e-192 rad) takes 0 s
            np.testing.assert_allclose(traj.positions[-1, [1, 2]], path[-1], atol=1e-12)
        assert np.all(np.diff(traj.times) > 0)
        # At rest at every waypoint.
        at_wp = np.isin(traj.times, traj.waypoint_times)
        assert np.all(traj.velocities[at_wp] == 0.0)

    def test_start_and_end_exact_at_rest(self):
        path = np.array([[0.1, -0.2], [0.7, 0.4], [-0.3, 1.1]])
        traj = parameterise(PARAMS, "right", path, HELD)
        assert traj.times[0] == 0.0
        assert traj.times[-1] == traj.duration
        np.testing.assert_array_equal(traj.positions[0, 1:3], path[0])
        np.testing.assert_array_equal(traj.positions[-1, 1:3], path[-1])
        np.testing.assert_array_equal(traj.velocities[[0, -1]], 0.0)
        np.testing.assert_array_equal(traj.accelerations[[0, -1]], 0.0)
        assert traj.waypoint_times[0] == 0.0
        assert traj.waypoint_times[-1] == traj.duration
        np.testing.assert_array_equal(
            traj.positions[np.searchsorted(traj.times, traj.waypoint_times), 1:3], path
        )

    def test_held_joints_constant_and_names_in_chain_order(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [1, 1]], HELD)
        assert traj.joint_names == tuple(
            f"middle_{s}"
            for s in (
                "j1_lift",
                "j2_shoulder",
                "j3_elbow",
                "j4_wrist_yaw",
                "j5_wrist_pitch",
                "j6_wrist_roll",
            )
        )
        assert traj.path_joints == (1, 2)
        for i, key in (
            (0, "j1_lift"),
            (3, "j4_wrist_yaw"),
            (4, "j5_wrist_pitch"),
            (5, "j6_wrist_roll"),
        ):
            assert np.all(traj.positions[:, i] == HELD[key])
            assert np.all(traj.velocities[:, i] == 0.0)
            assert traj.peak_velocity[i] == 0.0

    def test_duplicate_waypoints_take_no_time(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [0.5, 0], [0.5, 0], [0.5, 0.5]], HELD)
        assert traj.waypoint_times[1] == traj.waypoint_times[2]
        assert _deviation(traj)[0] < 1e-9

    def test_zero_length_path(self):
        traj = parameterise(PARAMS, "middle", [[0.2, 0.3], [0.2, 0.3]], HELD)
        assert traj.duration == 0.0
        assert traj.times.shape == (1,)
        np.testing.assert_array_equal(sample(traj, 5.0)[1:3], [0.2, 0.3])


class TestTiming:
    def test_single_joint_long_move_by_hand(self):
        # J2 only, 90 deg at 25 %: v = 7.5 deg/s, a = 15 deg/s^2, j = 150 deg/s^3.
        # Jerk-limited trapezoid: T = d/v + v/a + a/j = 12 + 0.5 + 0.1 = 12.6 s.
        d = math.radians(90.0)
        traj = parameterise(PARAMS, "middle", [[0, 0], [d, 0]], HELD, velocity_scale=0.25)
        assert traj.duration == pytest.approx(12.6, abs=1e-6)
        assert traj.peak_velocity[1] == pytest.approx(math.radians(7.5), rel=1e-9)
        assert traj.max_jerk[1] == pytest.approx(
            DEFAULT_JERK_PER_ACCELERATION * math.radians(60.0) * 0.25
        )

    def test_phase_sync_both_joints_proportional(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [1.0, -0.5]], HELD, velocity_scale=0.5)
        v2, v3 = traj.velocities[:, 1], traj.velocities[:, 2]
        np.testing.assert_allclose(v3, -0.5 * v2, atol=1e-12)
        assert traj.peak_velocity[1] == pytest.approx(math.radians(30.0) * 0.5, rel=1e-9)

    @pytest.mark.parametrize("scale", [0.01, 0.05, 0.1, 0.5, 1.0])
    def test_duration_scales_inversely_for_long_moves(self, scale):
        # J2 and J3 both move 286 deg (velocity-limited). With v, a and j all scaled by s:
        # T(s) = d / (v s) + v / a + a / j, so T(s) * s -> d / v as s -> 0.
        path = [[-2.5, 2.5], [2.5, -2.5]]
        v, a = math.radians(30.0), math.radians(60.0)
        expected = 5.0 / (v * scale) + v / a + 1.0 / DEFAULT_JERK_PER_ACCELERATION
        traj = parameterise(PARAMS, "left", path, HELD, velocity_scale=scale, dt=0.05)
        assert traj.duration == pytest.approx(expected, rel=1e-9)
        assert traj.duration * scale == pytest.approx(5.0 / v, rel=0.07)

    def test_velocity_scale_recorded_and_limits_scaled(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [2, 1]], HELD, velocity_scale=0.3)
        assert traj.velocity_scale == 0.3
        arm = PARAMS.arm("middle")
        np.testing.assert_allclose(traj.max_velocity, [j.velocity * 0.3 for j in arm.joints[:6]])
        _limits_ok(traj)

    def test_sampling_grid(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [0.3, 0.1], [0.6, 0.6]], HELD, dt=0.01)
        steps = np.diff(traj.times)
        assert steps.max() <= 0.01 + 1e-12
        assert np.all(np.isin(traj.waypoint_times, traj.times))


class TestSample:
    def test_sample_matches_samples_and_clamps(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [1, 0.5], [0.2, 0.9]], HELD)
        for k in (0, 7, len(traj.times) // 2, len(traj.times) - 1):
            np.testing.assert_allclose(sample(traj, traj.times[k]), traj.positions[k], atol=1e-15)
        np.testing.assert_array_equal(sample(traj, -1.0), traj.positions[0])
        np.testing.assert_array_equal(sample(traj, traj.duration + 10), traj.positions[-1])
        assert sample(traj, 0.5).shape == (6,)

    def test_sample_between_samples_stays_on_polyline(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [1, 0.5], [0.2, 0.9]], HELD)
        t = np.linspace(0, traj.duration, 997)
        q = np.array([sample(traj, x)[1:3] for x in t])
        wp, wt = traj.waypoints, traj.waypoint_times
        seg = np.clip(np.searchsorted(wt, t, side="left") - 1, 0, len(wp) - 2)
        d = wp[seg + 1] - wp[seg]
        rel = q - wp[seg]
        cross = np.abs(rel[:, 0] * d[:, 1] - rel[:, 1] * d[:, 0]) / np.hypot(d[:, 0], d[:, 1])
        assert cross.max() < 1e-9

    def test_sample_rejects_nan(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [1, 0]], HELD)
        with pytest.raises(TrajectoryInputError, match="t must be finite"):
            sample(traj, float("nan"))

    def test_arrays_read_only(self):
        traj = parameterise(PARAMS, "middle", [[0, 0], [1, 0]], HELD)
        with pytest.raises(ValueError):
            traj.positions[0, 0] = 1.0


class TestBadInput:
    @pytest.mark.parametrize(
        ("kwargs", "message"),
        [
            ({"velocity_scale": 0.0}, r"velocity_scale must be in \[0.01, 1.0\], got 0.0"),
            ({"velocity_scale": 1.5}, r"velocity_scale must be in \[0.01, 1.0\], got 1.5"),
            ({"velocity_scale": float("nan")}, "velocity_scale must be finite"),
            ({"velocity_scale": True}, "velocity_scale must be a number"),
            ({"dt": 0.0}, "dt must be > 0 s, got 0.0"),
            ({"dt": -0.01}, "dt must be > 0 s"),
            ({"dt": float("inf")}, "dt must be finite"),
            ({"dt": 1e-9}, "samples"),
        ],
    )
    def test_bad_scalars(self, kwargs, message):
        with pytest.raises(TrajectoryInputError, match=message):
            parameterise(PARAMS, "middle", [[0, 0], [1, 0]], HELD, **kwargs)

    @pytest.mark.parametrize(
        ("path", "message"),
        [
            ([[0, 0]], "at least 2 waypoints, got 1"),
            ([], r"shape \(N, 2\)"),
            ([[0, 0, 0], [1, 1, 1]], r"shape \(N, 2\), got \(2, 3\)"),
            ([[0, 0], [float("nan"), 0]], "finite"),
            ([[0, 0], [0, float("inf")]], "finite"),
            ([[0, 0], [3.1, 0]], r"waypoint 1 has middle_j2_shoulder = 177.6169 deg, outside"),
            ([[0, -3.0], [0, 0]], "waypoint 0 has middle_j3_elbow"),
            ("abc", "path must be"),
        ],
    )
    def test_bad_paths(self, path, message):
        with pytest.raises(TrajectoryInputError, match=message):
            parameterise(PARAMS, "middle", path, HELD)

    def test_unknown_arm(self):
        with pytest.raises(TrajectoryInputError, match=r"unknown arm 'top'; valid: \('middle'"):
            parameterise(PARAMS, "top", [[0, 0], [1, 0]], HELD)

    def test_held_missing(self):
        held = {k: v for k, v in HELD.items() if k != "j5_wrist_pitch"}
        with pytest.raises(TrajectoryInputError, match=r"lacks the joint\(s\) \('middle_j5_wr"):
            parameterise(PARAMS, "middle", [[0, 0], [1, 0]], held)

    def test_held_unknown_joint(self):
        with pytest.raises(TrajectoryInputError, match="unknown joint 'left_j1_lift'; valid"):
            parameterise(PARAMS, "middle", [[0, 0], [1, 0]], {**HELD, "left_j1_lift": 0.1})

    def test_held_passive_joint_refused(self):
        with pytest.raises(TrajectoryInputError, match="unknown joint 'passive_slide'"):
            parameterise(PARAMS, "middle", [[0, 0], [1, 0]], {**HELD, "passive_slide": 0.0})

    def test_held_out_of_limits_and_nan(self):
        with pytest.raises(TrajectoryInputError, match=r"held\['middle_j1_lift'\] = 0.5 is out"):
            parameterise(PARAMS, "middle", [[0, 0], [1, 0]], {**HELD, "j1_lift": 0.5})
        with pytest.raises(TrajectoryInputError, match="must be finite"):
            parameterise(PARAMS, "middle", [[0, 0], [1, 0]], {**HELD, "j4_wrist_yaw": math.nan})

    def test_held_full_names_and_matching_path_joints_accepted(self):
        held = {f"middle_{k}": v for k, v in HELD.items()}
        held |= {"middle_j2_shoulder": 0.0, "j3_elbow": 0.0}
        traj = parameterise(PARAMS, "middle", [[0, 0], [1, 0]], held)
        assert traj.positions[0, 0] == HELD["j1_lift"]

    def test_held_path_joint_disagreeing_with_start(self):
        with pytest.raises(TrajectoryInputError, match="disagrees with the path's first waypoint"):
            parameterise(PARAMS, "middle", [[0, 0], [1, 0]], {**HELD, "j2_shoulder": 0.1})

    def test_error_tree(self):
        assert issubclass(TrajectoryInputError, TrajectoryError)
        assert issubclass(ParameterisationError, TrajectoryError)
        assert issubclass(TrajectoryError, ValueError)


# -- paths of all six active joints ------------------------------------------------------------
_J = [j for j in PARAMS.arm("middle").joints if not j.passive]


@st.composite
def _six_paths(draw: st.DrawFn) -> np.ndarray:
    """(N, 6) polylines inside the middle arm's limits; some columns constant on a segment."""
    n = draw(st.integers(2, 4))
    rows = []
    for _ in range(n):
        row = [draw(st.floats(j.lower, j.upper)) for j in _J]
        if rows and draw(st.booleans()):  # hold a random subset of the joints on this segment
            keep = draw(st.lists(st.integers(0, 5), max_size=5))
            for k in keep:
                row[k] = rows[-1][k]
        rows.append(row)
    return np.array(rows)


def _deviation_nd(traj: JointTrajectory) -> float:
    """Largest distance of a sample from the point of its segment at the same joint progress,
    per joint relative to the segment's own displacement (independent of the module's check):
    on the segment, (q - a) = f (b - a) with one f in [0, 1] for every joint."""
    wt, wp = traj.waypoint_times, traj.joint_waypoints
    seg = np.clip(np.searchsorted(wt, traj.times, side="left") - 1, 0, len(wp) - 2)
    worst = 0.0
    for k, s in enumerate(seg):
        a, b, q = wp[s], wp[s + 1], traj.positions[k]
        d = b - a
        if not np.any(d):
            worst = max(worst, float(np.max(np.abs(q - a))))
            continue
        i = int(np.argmax(np.abs(d)))
        f = (q[i] - a[i]) / d[i]
        worst = max(worst, float(np.max(np.abs(q - (a + f * d)))), max(-f, f - 1.0, 0.0))
    return worst


@settings(max_examples=25, deadline=None, derandomize=True)
@given(_six_paths(), st.sampled_from([0.1, 0.5, 1.0]))
def test_six_joint_paths_stay_on_their_segments_within_every_limit(
        path: np.ndarray, scale: float) -> None:
    traj = parameterise(PARAMS, "middle", path, {}, velocity_scale=scale, dt=0.05)
    assert traj.joint_waypoints.shape == path.shape
    assert _deviation_nd(traj) <= 1e-8
    _limits_ok(traj)
    # At rest on every waypoint, in all six joints.
    for t, wp in zip(traj.waypoint_times, path, strict=True):
        k = int(np.flatnonzero(traj.times == t)[-1])
        assert traj.positions[k] == pytest.approx(wp, abs=1e-12)
        assert np.all(traj.velocities[k] == 0.0)
    assert traj.positions[-1] == pytest.approx(path[-1], abs=1e-12)


def test_six_joint_segment_moves_every_joint_and_the_slowest_joint_sets_the_pace() -> None:
    a = np.array([0.10, 0.0, 0.0, 0.0, 0.5, 0.0])
    b = a + np.array([0.04, 0.02, -0.02, math.radians(15), math.radians(-10), math.radians(25)])
    traj = parameterise(PARAMS, "middle", [a, b], {}, velocity_scale=1.0)
    moved = np.ptp(traj.positions, axis=0)
    assert moved == pytest.approx(np.abs(b - a), abs=1e-12)
    # J1 needs at least 0.04 m / 0.05 m/s = 0.8 s alone; J6 25 deg / 45 deg/s = 0.56 s.
    assert traj.duration >= 0.8
    _limits_ok(traj)
    assert _deviation_nd(traj) <= 1e-8


def test_two_column_path_is_the_six_joint_path_with_the_rest_held() -> None:
    two = np.array([[0.0, 0.0], [0.5, -0.3], [0.9, 0.2]])
    held = np.array([0.12, 0.0, 0.0, 0.3, -0.2, 1.0])
    six = np.tile(held, (3, 1))
    six[:, 1:3] = two
    t2 = parameterise(PARAMS, "middle", two, HELD)
    t6 = parameterise(PARAMS, "middle", six, {})
    assert np.array_equal(t2.positions, t6.positions) and np.array_equal(t2.times, t6.times)
    assert np.array_equal(t2.joint_waypoints, six)
    with pytest.raises(TrajectoryInputError, match="disagrees"):
        parameterise(PARAMS, "middle", six, {"j1_lift": 0.2})
    bad = six.copy()
    bad[1, 0] = 0.5  # J1 beyond its 0.30 m limit
    with pytest.raises(TrajectoryInputError, match=r"j1_lift = 0\.5 m"):
        parameterise(PARAMS, "middle", bad, {})


@settings(max_examples=25, deadline=None, derandomize=True)
@given(_six_paths(), st.sampled_from([0.1, 0.25, 1.0]))
def test_the_samples_are_ruckigs_own_at_their_times(path: np.ndarray, scale: float) -> None:
    # parameterise evaluates each segment's phases for all its samples at once
    # (ProfileSampler); ruckig's at_time, one call per sample, is the oracle.
    import itertools

    from app.motion.trajectory import segment_profile

    traj = parameterise(PARAMS, "middle", path, {}, scale, 0.01)
    wp, wt = traj.joint_waypoints, traj.waypoint_times
    for s, (a, b) in enumerate(itertools.pairwise(wp)):
        mv = np.flatnonzero(a != b)
        if mv.size == 0:
            continue
        rk = segment_profile(a[mv], b[mv], traj.max_velocity[mv], traj.max_acceleration[mv],
                             traj.max_jerk[mv])
        for k in np.flatnonzero((traj.times > wt[s]) & (traj.times < wt[s + 1])).tolist():
            p, v, acc = rk.at_time(float(traj.times[k] - wt[s]))
            assert np.allclose(traj.positions[k, mv], p, rtol=0, atol=1e-9)
            assert np.allclose(traj.velocities[k, mv], v, rtol=0, atol=1e-9)
            assert np.allclose(traj.accelerations[k, mv], acc, rtol=0, atol=1e-9)
