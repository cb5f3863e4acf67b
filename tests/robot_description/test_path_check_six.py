"""Tests for path_check.py on paths of all six active joints (J1 lift, J2-J6 together).

Oracles, independent of path_check's managers, radii and kinematics shortcut: (1) full forward
kinematics of the link meshes' vertices along densely sampled straight segments, against the
displacement bound ``sum_k R_k |dq_k|``; (2) the collision checker's sampled
``check_trajectory`` at dense samples (0.002 rad, 0.5 mm per joint) of a path, against the
certified verdict.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_description.collision import RobotCollisionChecker, samples_for_segment
from robot_description.errors import InvalidPose
from robot_description.kinematics import forward_kinematics
from robot_description.meshes import robot_link_meshes
from robot_description.parameters import load_parameters
from robot_description.path_check import path_checker
from robot_description.presets import preset_state

PARAMS = load_parameters()
ARM = "middle"
NAMES = tuple(j.name for j in PARAMS.arm(ARM).joints if not j.passive)
"""J1..J6 of the moving arm, the columns of a six-joint path."""
SCENE = preset_state(PARAMS, "paper_v_a")
DEG = math.radians
_CARRIED_BY = {  # links each active joint carries (by name: the chain is fixed)
    1: ("carriage", "upper_arm", "forearm", "wrist_yaw_link", "wrist_pitch_link",
        "wrist_roll_link", "end_effector", "tool", "implant"),
    2: ("upper_arm", "forearm", "wrist_yaw_link", "wrist_pitch_link", "wrist_roll_link",
        "end_effector", "tool", "implant"),
    3: ("forearm", "wrist_yaw_link", "wrist_pitch_link", "wrist_roll_link", "end_effector",
        "tool", "implant"),
    4: ("wrist_yaw_link", "wrist_pitch_link", "wrist_roll_link", "end_effector", "tool",
        "implant"),
    5: ("wrist_pitch_link", "wrist_roll_link", "end_effector", "tool", "implant"),
    6: ("wrist_roll_link", "end_effector", "tool", "implant"),
}


@pytest.fixture(scope="module")
def checker() -> RobotCollisionChecker:
    c = RobotCollisionChecker(PARAMS)
    c.set_environment({})
    return c


def _state(q: np.ndarray) -> dict[str, float]:
    return {**SCENE, **{n: float(v) for n, v in zip(NAMES, q, strict=True)}}


def _vertices(state: dict[str, float], links: list[str]) -> np.ndarray:
    """(N, 3) robot-frame vertices of ``links``' meshes at ``state`` [m]."""
    frames = forward_kinematics(PARAMS, state)
    meshes = robot_link_meshes(PARAMS)
    return np.vstack([np.asarray(meshes[lk].vertices) @ frames[lk][:3, :3].T + frames[lk][:3, 3]
                      for lk in links if lk in meshes])


_q = st.tuples(st.floats(0.0, 0.3), st.floats(-2.9, 2.9), st.floats(-2.9, 2.9),
               st.floats(-2.9, 2.9), st.floats(-1.5, 1.5), st.floats(-2.9, 2.9))
_dq = st.tuples(*(st.one_of(st.just(0.0), st.floats(-0.06, 0.06)) for _ in range(6)))


@pytest.mark.slow  # heavy: the fast loop skips it
@settings(max_examples=60, deadline=None, derandomize=True)
@given(_q, _dq)
def test_displacement_bound_holds_for_every_vertex_of_every_moving_link(
        checker: RobotCollisionChecker, q: tuple[float, ...], dq: tuple[float, ...]) -> None:
    q0, d = np.array(q), np.array(dq)
    moving = [NAMES[k] for k in range(6) if d[k] != 0.0 and k not in (1, 2)]
    bound = path_checker(checker, ARM).motion_bound(_state(q0), moving=tuple(moving))
    first = min([k + 1 for k in range(6) if d[k] != 0.0] + [2, 3])
    links = [f"{ARM}_{s}" for s in _CARRIED_BY[first]]
    v0 = _vertices(_state(q0), links)
    worst = 0.0
    for t in np.linspace(0.0, 1.0, 21)[1:]:
        vt = _vertices(_state(q0 + t * d), links)
        moved = float(np.max(np.linalg.norm(vt - v0, axis=1)))
        assert moved <= bound.displacement_joints(t * d) + 1e-12, (t, moved)
        worst = max(worst, moved)
    # Not vacuous: the bound is the sum of per-joint radii, none absurdly large.
    assert bound.radii[0] == 1.0 or d[0] == 0.0
    assert all(0.0 <= r <= 1.5 for r in bound.radii)


def test_wrist_motion_enlarges_the_radii_beyond_the_planar_ones(
        checker: RobotCollisionChecker) -> None:
    pc = path_checker(checker, ARM)
    planar = pc.motion_bound(SCENE)
    wrist = pc.motion_bound(SCENE, moving=(f"{ARM}_j4_wrist_yaw", f"{ARM}_j5_wrist_pitch",
                                           f"{ARM}_j6_wrist_roll"))
    assert wrist.r3 >= planar.r3 and wrist.r2 >= planar.r2
    assert all(r > 0.0 for r in wrist.radii[1:]) and wrist.radii[0] == 0.0
    # A pure J5 step: some vertex really moves by about R5 |dq5| (the tool swings), so the
    # radius is not vacuously large.
    d = np.zeros(6)
    d[4] = 0.01
    q0 = np.array([SCENE[n] for n in NAMES])
    links = [f"{ARM}_{s}" for s in _CARRIED_BY[5]]
    moved = np.max(np.linalg.norm(_vertices(_state(q0 + d), links)
                                  - _vertices(_state(q0), links), axis=1))
    assert moved >= 0.5 * wrist.displacement_joints(d)
    with pytest.raises(InvalidPose):
        planar.displacement_joints(d)  # J5 is held in the planar bound


def _dense_collides(checker: RobotCollisionChecker, path: np.ndarray) -> bool:
    """Sampled oracle: check_trajectory at 0.002 rad / 0.5 mm steps along the polyline."""
    states: list[dict[str, float]] = []
    for a, b in itertools.pairwise(path):
        seg = samples_for_segment(dict(zip(NAMES, a, strict=True)),
                                  dict(zip(NAMES, b, strict=True)), 0.002, 0.0005, PARAMS)
        states += [_state(np.array([s[n] for n in NAMES])) for s in (seg[1:] if states else seg)]
    return checker.check_trajectory(states).in_collision


_start = st.tuples(st.floats(0.06, 0.14), st.floats(-35.0, 0.0), st.floats(20.0, 120.0),
                   st.floats(-60.0, 60.0), st.floats(30.0, 90.0), st.floats(-90.0, 90.0))
_step = st.tuples(st.floats(-0.02, 0.02), *(st.floats(-4.0, 4.0) for _ in range(5)))


@st.composite
def _paths(draw: st.DrawFn) -> np.ndarray:
    s = draw(_start)
    q = [np.array([s[0], *np.radians(s[1:])])]
    for step in draw(st.lists(_step, min_size=1, max_size=2)):
        q.append(q[-1] + np.array([step[0], *np.radians(step[1:])]))
    return np.array(q)


@settings(max_examples=20, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_paths())
def test_certified_six_joint_path_is_free_at_dense_samples(
        checker: RobotCollisionChecker, path: np.ndarray) -> None:
    rep = path_checker(checker, ARM).check_path(SCENE, path)
    collides = _dense_collides(checker, path)
    if rep.certified:
        assert not collides, f"certified but a dense sample collides: {path}"
    if collides:
        assert not rep.certified


def test_six_joint_paths_certified_and_refused_as_the_oracle_says(
        checker: RobotCollisionChecker) -> None:
    pc = path_checker(checker, ARM)
    q0 = np.array([SCENE[n] for n in NAMES])
    # Lift, turn away from the left arm and move the wrist: free.
    step = np.array([0.04, DEG(-20.0), DEG(10.0), DEG(15.0), DEG(-10.0), DEG(25.0)])
    free = np.array([q0, q0 + step])
    rep = pc.check_path(SCENE, free)
    assert rep.certified, rep.reason
    assert not _dense_collides(checker, free)
    assert rep.samples[-1].joints == pytest.approx(tuple(free[-1]))
    assert rep.max_step_rad <= 0.05 + 1e-12
    # Into the left arm with the wrist turning on the way: the dense oracle hits, so must it.
    a = q0 + np.array([0.0, DEG(-30.0), DEG(80.0), 0.0, 0.0, 0.0])
    hit = np.array([a, a + np.array([0.0, 0.0, DEG(30.0), DEG(20.0), DEG(-15.0), DEG(30.0)])])
    assert _dense_collides(checker, hit)
    rep = pc.check_path(SCENE, hit)
    assert not rep.certified and rep.in_collision and rep.first_collision_pairs


def test_two_column_path_is_the_six_joint_path_with_the_rest_held(
        checker: RobotCollisionChecker) -> None:
    pc = path_checker(checker, ARM)
    two = np.radians([[0.0, 0.0], [-20.0, 30.0], [-30.0, 60.0]])
    six = np.tile([SCENE[n] for n in NAMES], (3, 1))
    six[:, 1:3] = two
    a, b = pc.check_path(SCENE, two), pc.check_path(SCENE, six)
    assert a.certified and b.certified and a.n_samples == b.n_samples
    assert a.min_distance == b.min_distance and a.bound == b.bound
    with pytest.raises(InvalidPose):
        pc.check_path(SCENE, np.zeros((2, 4)))
