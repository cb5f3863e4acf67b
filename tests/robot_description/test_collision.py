"""Tests for collision.py: allowed pairs, default/zero poses, hand-made collisions, trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_description.collision import (
    RobotCollisionChecker,
    TrajectoryReport,
    samples_for_segment,
)
from robot_description.errors import InvalidPose, UnknownName
from robot_description.generate import URDF_DIR
from robot_description.kinematics import forward_kinematics
from robot_description.parameters import load_parameters

pytest.importorskip("fcl")

PARAMS = load_parameters()
DEG = math.radians


def _default_pose() -> dict[str, float]:
    """The pose drawn by examples/render_robot.py (lift 0.10 m, J2-J5 per arm)."""
    from examples.render_robot import DEFAULT_POSE_DEG

    values: dict[str, float] = {}
    for arm, (j2, j3, j4, j5) in DEFAULT_POSE_DEG.items():
        values |= {f"{arm}_j1_lift": 0.10, f"{arm}_j2_shoulder": DEG(j2),
                   f"{arm}_j3_elbow": DEG(j3), f"{arm}_j4_wrist_yaw": DEG(j4),
                   f"{arm}_j5_wrist_pitch": DEG(j5)}
    return values


def _middle_j2(deg: float) -> dict[str, float]:
    """The default pose with only the middle arm's J2 (shoulder) changed to ``deg``."""
    return _default_pose() | {"middle_j2_shoulder": DEG(deg)}


@pytest.fixture(scope="module")
def checker() -> RobotCollisionChecker:
    return RobotCollisionChecker(PARAMS)


def _seg_dist(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Distance [m] between two 2D segments (brute force on a fine parameter grid + ends)."""
    t = np.linspace(0.0, 1.0, 801)[:, None]
    a, b = p0 + t * (p1 - p0), q0 + t * (q1 - q0)
    return float(np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)))


def _forearm_axis(frames: dict[str, np.ndarray], arm: str, s1: float) -> tuple[np.ndarray, ...]:
    """Planar (x, y) points of the arm's forearm axis at s = 0 (elbow) and s = s1 [m]."""
    T = frames[f"{arm}_forearm"]
    return T[:2, 3], (T @ [s1, 0.0, 0.0, 1.0])[:2]


def test_allowed_pairs_are_adjacent_same_arm_links(checker: RobotCollisionChecker) -> None:
    for arm in PARAMS.arms:
        expected = {
            (f"{arm}_base", f"{arm}_carriage"), (f"{arm}_carriage", f"{arm}_upper_arm"),
            (f"{arm}_forearm", f"{arm}_upper_arm"), (f"{arm}_forearm", f"{arm}_wrist_yaw_link"),
            (f"{arm}_wrist_pitch_link", f"{arm}_wrist_yaw_link"),
            (f"{arm}_wrist_pitch_link", f"{arm}_wrist_roll_link"),
            (f"{arm}_end_effector", f"{arm}_wrist_roll_link"),
            # grandparent pair in contact at every pose: they meet at the wrist centre
            (f"{arm}_wrist_roll_link", f"{arm}_wrist_yaw_link"),
        }
        if arm == "middle":
            expected.add(("middle_end_effector", "middle_implant"))
        got = {p for p in checker.allowed if p[0].startswith(arm + "_")}
        assert got == expected
    # never a cross-arm pair, and the wrist housing vs its own upper arm is checked
    assert all(a.split("_")[0] == b.split("_")[0] for a, b in checker.allowed)
    assert ("middle_upper_arm", "middle_wrist_yaw_link") in checker.same_arm_checked


def test_every_urdf_mesh_is_checked_as_convex_parts(checker: RobotCollisionChecker) -> None:
    # every link with a mesh in the generated URDF is in the check, and posed by FK
    assert set(checker.links) == {p.stem for p in (URDF_DIR / "meshes").glob("*.stl")}
    assert set(checker.links) <= set(forward_kinematics(PARAMS))
    # solid (GJK) semantics need convex parts
    assert all(p.is_convex for ps in checker._parts.values() for _, p in ps)


def test_default_pose_is_free(checker: RobotCollisionChecker) -> None:
    r = checker.check(_default_pose())
    assert not r.in_collision and r.pairs == ()
    assert r.min_distance > 0.005


def test_zero_pose_side_arms_meet(checker: RobotCollisionChecker) -> None:
    # All joints 0: the side arms point inwards (yaw -+50 deg) and their forearms, both at the
    # same height, end at about (0.486, -+0.01): they overlap in front of the middle arm.
    r = checker.check({})
    assert r.in_collision and ("left_forearm", "right_forearm") in r.pairs
    assert r.min_distance < 0


def test_middle_forearm_into_left_arm(checker: RobotCollisionChecker) -> None:
    # Same lift (0.10) for both arms, so both forearms span the same height band. Middle J2
    # from -32 to +20 deg swings the middle forearm into the left forearm: FK says their axes
    # (up to the end of the semicircle-free part, L - w/2) come closer than the half widths.
    state = _middle_j2(20.0)
    frames = forward_kinematics(PARAMS, state)
    fm, fl = PARAMS.arm("middle").forearm, PARAMS.arm("left").forearm
    d2 = _seg_dist(*_forearm_axis(frames, "middle", fm.length - fm.width / 2),
                   *_forearm_axis(frames, "left", fl.length - fl.width / 2))
    assert d2 < (fm.width + fl.width) / 2 - 0.005  # 2D: overlap by > 5 mm
    r = checker.check(state)
    assert r.in_collision
    assert ("left_forearm", "middle_forearm") in r.pairs
    assert all({a.split("_")[0], b.split("_")[0]} == {"left", "middle"} for a, b in r.pairs)
    assert r.min_distance < 0


def test_free_pose_nearby(checker: RobotCollisionChecker) -> None:
    # Middle J2 = 0 deg: the forearm axes (whole D-shape inside the stadium of radius w/2 around
    # 0..L) are apart in 2D, and the 3D check agrees.
    state = _middle_j2(0.0)
    frames = forward_kinematics(PARAMS, state)
    fm, fl = PARAMS.arm("middle").forearm, PARAMS.arm("left").forearm
    d2 = _seg_dist(*_forearm_axis(frames, "middle", fm.length),
                   *_forearm_axis(frames, "left", fl.length)) - (fm.width + fl.width) / 2
    assert d2 > 0
    r = checker.check(state)
    assert not r.in_collision and r.min_distance > 0
    assert checker.distance_between(state, "middle_forearm", "left_forearm") >= d2 - 1e-3


def test_trajectory_first_collision_index(checker: RobotCollisionChecker) -> None:
    q0, q1 = _middle_j2(0.0), _middle_j2(20.0)
    states = samples_for_segment(q0, q1, DEG(1.0), params=PARAMS)
    assert len(states) == 21
    rep = checker.check_trajectory(states)
    assert isinstance(rep, TrajectoryReport) and rep.n_samples == 21
    i = rep.first_collision_index
    assert i is not None and 0 < i < 21
    assert ("left_forearm", "middle_forearm") in rep.first_collision_pairs
    flags = [checker.check(s).in_collision for s in states]
    assert flags == [False] * i + [True] * (21 - i)  # monotone: free, then colliding
    assert rep.min_distance < 0 and rep.min_distance_index >= i
    # same trajectory as an (N, n_joints) array
    names = sorted(states[0])
    arr = np.array([[s[n] for n in names] for s in states])
    rep2 = checker.check_trajectory(arr, names, stop_at_first=True)
    assert rep2.first_collision_index == i and rep2.min_distance_index == i


def test_free_trajectory(checker: RobotCollisionChecker) -> None:
    states = samples_for_segment(_middle_j2(75.0), _middle_j2(95.0), DEG(2.0), params=PARAMS)
    rep = checker.check_trajectory(states)
    assert not rep.in_collision and rep.first_collision_index is None
    assert rep.first_collision_pairs == () and rep.min_distance > 0


def test_column_distance_matches_cylinders(checker: RobotCollisionChecker) -> None:
    # Two vertical columns of radius r at axis distance D: gap D - 2 r (the meshes are inscribed
    # 64-gons, so the mesh gap is at most 2 r (1 - cos(pi/64)) = 0.2 mm larger).
    ml, mm = PARAMS.arm("left").mount, PARAMS.arm("middle").mount
    D = math.hypot(ml.x - mm.x, ml.y - mm.y)
    r = PARAMS.arm("left").column.radius
    d = checker.distance_between(_default_pose(), "left_base", "middle_base")
    assert D - 2 * r <= d <= D - 2 * r + 2 * r * (1 - math.cos(math.pi / 64)) + 1e-6


def test_clamp_ball_to_pitch_housing_distance(checker: RobotCollisionChecker) -> None:
    # Zero pose: the clamp's ball (radius 1.1 r_roll) centred roll_length along the tool axis
    # from the wrist centre, the J5 housing a cylinder of pitch_radius about y through it.
    w = PARAMS.arm("left").wrist
    expected = w.roll_length - 1.1 * w.roll_radius - w.pitch_radius
    d = checker.distance_between({}, "left_end_effector", "left_wrist_pitch_link")
    assert d == pytest.approx(expected, abs=1e-3)


def test_min_distance_is_min_over_checked_pairs(checker: RobotCollisionChecker) -> None:
    for state in (_default_pose(), _middle_j2(0.0)):
        r = checker.check(state)
        dists = checker.pair_distances(state)
        pair = min(dists, key=dists.__getitem__)
        assert r.min_distance == pytest.approx(dists[pair], abs=1e-6)
        assert not (set(checker.allowed) & set(dists))


def test_random_poses_consistent(checker: RobotCollisionChecker) -> None:
    rng = np.random.default_rng(3)
    joints = [j for a in PARAMS.arms.values() for j in a.joints]
    for _ in range(10):
        state = {j.name: float(rng.uniform(j.lower, j.upper)) for j in joints}
        r = checker.check(state)
        assert r.in_collision == bool(r.pairs)
        if r.in_collision:
            assert r.min_distance <= 1e-6
        if r.min_distance > 1e-6:
            assert not r.in_collision


def test_samples_for_segment_steps() -> None:
    q0 = {"middle_j1_lift": 0.0, "middle_j2_shoulder": 0.0}
    q1 = {"middle_j1_lift": 0.01, "middle_j2_shoulder": 0.1}
    s = samples_for_segment(q0, q1, max_step_rad=0.03, max_step_m=0.002)
    assert len(s) == 6  # the lift needs 5 steps of 2 mm, J2 needs 4 of 0.025 rad
    assert s[0] == q0 and s[-1] == pytest.approx(q1)
    with pytest.raises(InvalidPose):
        samples_for_segment(q0, q1, max_step_rad=0.0)


def test_bad_inputs(checker: RobotCollisionChecker) -> None:
    with pytest.raises(UnknownName, match="valid"):
        checker.check({"middle_j9": 0.0})
    with pytest.raises(InvalidPose):
        checker.check({"middle_j2_shoulder": math.nan})
    with pytest.raises(InvalidPose, match="joint_names"):
        checker.check_trajectory(np.zeros((2, 3)))
    with pytest.raises(InvalidPose, match="shape"):
        checker.check_trajectory(np.zeros((2, 3)), ["a", "b"])
    with pytest.raises(InvalidPose):
        checker.check_trajectory([])
    with pytest.raises(UnknownName):
        checker.distance_between({}, "middle_tool", "left_base")


def test_cross_arm_distance_is_the_gap_between_arms() -> None:
    """The cross-arm figure ignores same-arm design gaps and matches the per-pair minimum."""
    from robot_description.parameters import load_parameters
    from robot_description.presets import preset_state

    params = load_parameters()
    checker = RobotCollisionChecker(params)
    state = preset_state(params, "paper_v_a")
    report = checker.check(state)
    a, b = report.cross_arm_pair
    assert a.split("_")[0] != b.split("_")[0]
    assert report.cross_arm_distance >= report.min_distance
    cross = [p for p in checker.pair_distances(state) if p[0].split("_")[0] != p[1].split("_")[0]]
    want = min(checker.pair_distances(state, cross).values())
    assert report.cross_arm_distance == pytest.approx(want, abs=1e-6)
    traj = checker.check_trajectory([state, state])
    assert traj.min_cross_arm_distance == pytest.approx(report.cross_arm_distance)
