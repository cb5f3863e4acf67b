"""Tests for path_check.py: the certified adaptive check against a dense-sampling oracle, the
displacement bound against forward kinematics of the mesh vertices, and keep-out zones.

The oracle (_Oracle) is independent of path_check's managers and kinematics shortcut: full
forward kinematics, fcl managers of its own built from the link meshes, fcl's boolean collision
test, at joint steps of DENSE_STEP_RAD (10x finer than the old 0.005 rad verification).
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from trimesh.collision import CollisionManager

from robot_description.collision import RobotCollisionChecker, samples_for_segment
from robot_description.errors import InvalidPose
from robot_description.kinematics import forward_kinematics
from robot_description.meshes import robot_link_meshes
from robot_description.parameters import load_parameters
from robot_description.path_check import PathChecker, path_checker
from robot_description.presets import preset_state
from robot_description.zones import CylinderZone, zone_mesh

fcl = pytest.importorskip("fcl")

PARAMS = load_parameters()
ARM = "middle"
N2, N3 = f"{ARM}_j2_shoulder", f"{ARM}_j3_elbow"
SCENE = preset_state(PARAMS, "paper_v_a")
DENSE_STEP_RAD = 0.0005
"""Oracle sampling step per joint [rad]."""
TOL_M = 5e-4
"""The check's refinement tolerance of the reported minima [m] (its default)."""
DEG = math.radians


@pytest.fixture(scope="module")
def checker() -> RobotCollisionChecker:
    c = RobotCollisionChecker(PARAMS)
    c.set_environment({})
    return c


def _udist(m1: CollisionManager,
           m2: CollisionManager) -> float:
    """Unsigned fcl distance [m] between two managers' objects (-1 when two intersect)."""
    data = fcl.DistanceData(fcl.DistanceRequest(enable_signed_distance=False))
    m1._manager.distance(m2._manager, data, fcl.defaultDistanceCallback)
    return float(data.result.min_distance)


class _Oracle:
    """Dense-sampling reference: full forward kinematics and fcl managers of its own.

    Built from the link meshes (robot_link_meshes, split into their convex parts) independently
    of path_check; only ``checker.allowed`` (which same-arm pairs count) comes from the checker.
    Contact is fcl's boolean collision test and distances are unsigned: fcl's contact and signed
    distance queries run EPA, which can abort the process at exact-touch poses (see
    path_check._min_distance), and paths along the contact boundary meet those.
    """

    def __init__(self, checker: RobotCollisionChecker) -> None:
        meshes = robot_link_meshes(PARAMS)
        self.parts = {lk: list(m.split(only_watertight=False)) for lk, m in meshes.items()}
        self.arm_mgr: dict[str, CollisionManager] = {}
        self.link_mgr: dict[str, CollisionManager] = {}
        for lk, ps in self.parts.items():
            arm = lk.split("_", 1)[0]
            am = self.arm_mgr.setdefault(arm, CollisionManager())
            lm = self.link_mgr[lk] = CollisionManager()
            for k, p in enumerate(ps):
                am.add_object(f"{lk}#{k}", p)
                lm.add_object(f"{lk}#{k}", p)
        links = list(self.parts)
        self.same = [(a, b) for i, a in enumerate(links) for b in links[i + 1:]
                     if a.split("_", 1)[0] == b.split("_", 1)[0]
                     and (min(a, b), max(a, b)) not in checker.allowed]

    def check(self, state: dict[str, float]) -> tuple[bool, float, float]:
        """(in contact, smallest checked-pair distance, smallest cross-arm distance) [m]."""
        frames = forward_kinematics(PARAMS, state)
        for lk, ps in self.parts.items():
            arm = lk.split("_", 1)[0]
            for k in range(len(ps)):
                self.arm_mgr[arm].set_transform(f"{lk}#{k}", frames[lk])
                self.link_mgr[lk].set_transform(f"{lk}#{k}", frames[lk])
        hit, cross = False, math.inf
        arms = list(self.arm_mgr)
        for i, a in enumerate(arms):
            for b in arms[i + 1:]:
                hit |= bool(self.arm_mgr[a].in_collision_other(self.arm_mgr[b]))
                cross = min(cross, _udist(self.arm_mgr[a], self.arm_mgr[b]))
        d = cross
        for a, b in self.same:
            hit |= bool(self.link_mgr[a].in_collision_other(self.link_mgr[b]))
            d = min(d, _udist(self.link_mgr[a], self.link_mgr[b]))
        return hit, d, cross


@functools.cache
def _oracle() -> _Oracle:
    """The one oracle of this module (built on first use)."""
    return _Oracle(RobotCollisionChecker(PARAMS))


def _dense(path: np.ndarray) -> dict[str, float | bool]:
    """Every sample of the polyline at DENSE_STEP_RAD per joint, checked by the oracle."""
    oracle = _oracle()
    states: list[dict[str, float]] = []
    for a, b in itertools.pairwise(path):
        seg = samples_for_segment({N2: a[0], N3: a[1]}, {N2: b[0], N3: b[1]}, DENSE_STEP_RAD)
        states += seg[1:] if states else seg
    if len(path) == 1:
        states = [{N2: path[0, 0], N3: path[0, 1]}]
    collides, d_min, cross_min = False, math.inf, math.inf
    for s in states:
        hit, d, cross = oracle.check({**SCENE, **s})
        collides |= hit
        d_min, cross_min = min(d_min, d), min(cross_min, cross)
    return {"collides": collides, "min": d_min, "cross": cross_min, "n": len(states)}


# Middle-arm paths near the left arm in the paper's scene (paper_v_a). Two kinds, short segments
# so that the oracle stays cheap: (1) anywhere in the band of J2/J3 where the middle arm's
# forearm and wrist pass the left arm (a coarse distance map of the scene shows it); (2) around
# points of the contact boundary (found by bisection along J3), so that many paths graze or
# just hit the left arm.
_BOUNDARY_SEEDS_DEG = ((-30.0, 80.0, 110.0), (-20.0, 75.0, 100.0), (-10.0, 50.0, 75.0),
                       (0.0, 30.0, 59.0))
"""(J2, free J3, colliding J3) [deg]: J3 brackets of the first contact with the left arm."""


@functools.cache
def _contact(k: int) -> tuple[float, float]:
    """(J2, J3) [rad] within 1e-7 rad of the first contact along J3 of seed ``k``."""
    q2, lo, hi = (DEG(x) for x in _BOUNDARY_SEEDS_DEG[k])
    def hits(q3: float) -> bool:
        return _oracle().check({**SCENE, N2: q2, N3: q3})[0]

    assert not hits(lo) and hits(hi)
    while hi - lo > 1e-7:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if hits(mid) else (mid, hi)
    return q2, hi


_start = st.tuples(st.floats(-35.0, 0.0), st.floats(20.0, 120.0))
_step = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))


@st.composite
def _band_paths(draw: st.DrawFn) -> np.ndarray:
    q = [np.array(draw(_start))]
    for step in draw(st.lists(_step, min_size=1, max_size=2)):
        q.append(q[-1] + np.array(step))
    return np.radians(np.array(q))


@st.composite
def _boundary_paths(draw: st.DrawFn) -> np.ndarray:
    c = np.array(_contact(draw(st.integers(0, len(_BOUNDARY_SEEDS_DEG) - 1))))
    # J3 offsets mostly on the free side (negative), reaching a little past the contact.
    ends = draw(st.lists(st.tuples(st.floats(-0.03, 0.03), st.floats(-0.03, 0.004)),
                         min_size=2, max_size=3))
    return np.array([c + np.array(e) for e in ends])


_paths = st.one_of(_band_paths(), _boundary_paths(), _boundary_paths())


def _assert_agrees(checker: RobotCollisionChecker, path: np.ndarray) -> str:
    rep = path_checker(checker, ARM).check_path(SCENE, path)
    oracle = _dense(path)
    if oracle["collides"]:
        assert not rep.certified, f"a dense sample collides but the path was certified: {rep}"
        return "collides"
    if not rep.certified:
        # Conservative refusals are allowed only for a real reason: too close, never "free".
        assert rep.reason in ("too_close", "collision", "budget")
        assert rep.reason != "collision" or rep.first_collision_pairs
        return "refused-free"
    slack = rep.bound.displacement(DENSE_STEP_RAD, DENSE_STEP_RAD)  # oracle's own grain [m]
    for got, bound, dense in ((rep.min_distance, rep.min_distance_bound, oracle["min"]),
                              (rep.min_cross_arm_distance, rep.min_cross_arm_bound,
                               oracle["cross"])):
        assert bound <= dense + 1e-7  # the certified lower bound is below every real pose
        assert got <= dense + TOL_M + 1e-7  # refined: within the tolerance of the minimum
        assert got >= dense - slack - 1e-7  # an attained value: not below the true minimum
    moves = bool(np.any(np.diff(path, axis=0)))
    assert rep.n_samples >= 2 if moves else rep.n_samples == 1
    return "certified"


@settings(max_examples=16, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(_paths)
@example(np.radians([[0.0, 20.0], [0.0, 23.0]]))  # clear, about 44 mm from the left arm
def test_certified_check_agrees_with_dense_oracle(checker: RobotCollisionChecker,
                                                  path: np.ndarray) -> None:
    _assert_agrees(checker, path)


def test_grazing_path_is_certified_with_an_accurate_minimum(
        checker: RobotCollisionChecker) -> None:
    """A segment that ends just short of the left arm passes with a small, accurate minimum."""
    pc = path_checker(checker, ARM)
    q2, contact = _contact(2)  # J2 = -10 deg: the first contact along J3 with the left arm
    graze = np.array([[q2, contact - 0.06], [q2, contact - 0.004]])
    rep = pc.check_path(SCENE, graze)
    oracle = _dense(graze)
    assert rep.certified and not oracle["collides"]
    assert 0.0 < rep.min_cross_arm_bound <= oracle["cross"] <= rep.min_cross_arm_distance + 1e-9
    assert rep.min_cross_arm_distance - rep.min_cross_arm_bound <= TOL_M
    assert {p.split("_")[0] for p in rep.cross_arm_pair} == {"left", "middle"}


def test_contact_between_two_old_samples_is_refused(checker: RobotCollisionChecker) -> None:
    """The flaw of the sampled check: a chord of the contact boundary with the left arm, its
    ends 1e-5 rad on the free side, 0.0035 rad long (one 0.005 rad step of the old check, so it
    tested the ends only), whose middle grazes the left arm (found by a search along the
    boundary near J2 = -21.4 deg)."""
    chord = np.radians([[-21.506078043983102, 85.1574367010701],
                        [-21.305277794699684, 84.95310995627636]])
    old = [{**SCENE, **s} for s in samples_for_segment(
        {N2: chord[0, 0], N3: chord[0, 1]}, {N2: chord[1, 0], N3: chord[1, 1]}, 0.005)]
    assert len(old) == 2 and not checker.check_trajectory(old).in_collision
    assert _dense(chord)["collides"]
    rep = path_checker(checker, ARM).check_path(SCENE, chord)
    assert not rep.certified and rep.in_collision and rep.first_collision_index == 0
    assert rep.reason == "too_close"  # a few micrometres: below the certification floor
    assert {p.split("_")[0] for p in rep.first_collision_pairs[0]} == {"left", "middle"}


def test_paper_target_path_is_certified_with_few_samples(checker: RobotCollisionChecker) -> None:
    """The paper's long move (start -> the IK target of Fig. 13) via the planner's waypoints."""
    path = np.radians([[0.0, 0.0], [-43.5, 109.5], [-42.22046173, 126.82086536],
                       [-32.13, 130.18]])
    rep = path_checker(checker, ARM).check_path(SCENE, path)
    assert rep.certified and rep.reason == ""
    old = sum(len(samples_for_segment({N2: a[0], N3: a[1]}, {N2: b[0], N3: b[1]}, 0.005)) - 1
              for a, b in itertools.pairwise(path)) + 1
    assert rep.n_samples < old / 3
    assert rep.max_step_rad <= 0.05 + 1e-12
    assert 0.0 < rep.min_cross_arm_bound <= rep.min_cross_arm_distance
    assert rep.min_cross_arm_distance - rep.min_cross_arm_bound <= TOL_M
    # The minimum agrees with the old sampled check where it found it (about 32.6 mm).
    assert rep.min_cross_arm_distance == pytest.approx(0.0326, abs=1e-3)
    s = [x.s for x in rep.samples]
    assert s == sorted(s) and s[-1] == pytest.approx(np.sum(np.linalg.norm(np.diff(path, axis=0),
                                                                           axis=1)))


# -- the displacement bound ----------------------------------------------------------------------
_MOVING = [lk for lk in robot_link_meshes(PARAMS)
           if lk.startswith(f"{ARM}_") and lk not in (f"{ARM}_base", f"{ARM}_carriage")]


def _vertices(state: dict[str, float]) -> np.ndarray:
    """(N, 3) robot-frame vertices of the moving links' meshes at ``state`` [m]."""
    frames = forward_kinematics(PARAMS, state)
    meshes = robot_link_meshes(PARAMS)
    return np.vstack([np.asarray(meshes[lk].vertices) @ frames[lk][:3, :3].T + frames[lk][:3, 3]
                      for lk in _MOVING])


_held = st.fixed_dictionaries({
    f"{ARM}_j1_lift": st.floats(0.0, 0.3),
    f"{ARM}_j4_wrist_yaw": st.floats(-2.9, 2.9),
    f"{ARM}_j5_wrist_pitch": st.floats(-1.5, 1.5),
    f"{ARM}_j6_wrist_roll": st.floats(-2.9, 2.9),
    f"{ARM}_passive_slide": st.floats(-0.02, 0.02),
})


@settings(max_examples=40, deadline=None, derandomize=True)
@given(_held, st.floats(-2.9, 2.9), st.floats(-2.9, 2.9), st.floats(-0.05, 0.05),
       st.floats(-0.05, 0.05))
def test_displacement_bound_holds_for_every_vertex(checker: RobotCollisionChecker,
                                                   held: dict[str, float], q2: float, q3: float,
                                                   dq2: float, dq3: float) -> None:
    base = {**SCENE, **held, N2: q2, N3: q3}
    bound = path_checker(checker, ARM).motion_bound(base)
    # Along the straight step, at a few intermediate points too (the bound is on the path).
    v0 = _vertices(base)
    for t in (0.25, 0.5, 1.0):
        vt = _vertices({**base, N2: q2 + t * dq2, N3: q3 + t * dq3})
        moved = float(np.max(np.linalg.norm(vt - v0, axis=1)))
        assert moved <= bound.displacement(t * dq2, t * dq3) + 1e-12
    # Not vacuous: a pure J3 step moves the farthest J3-carried vertex by r3 |dq3| (chord).
    if abs(dq3) > 1e-3:
        v1 = _vertices({**base, N3: q3 + dq3})
        moved = float(np.max(np.linalg.norm(v1 - v0, axis=1)))
        assert moved >= 0.999 * (bound.r3 - 2e-6) * 2 * math.sin(abs(dq3) / 2)


def test_bound_axes_are_vertical_and_radii_plausible(checker: RobotCollisionChecker) -> None:
    bound = path_checker(checker, ARM).motion_bound(SCENE)
    assert bound.j2_axis == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)
    assert bound.j3_axis == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)
    arm = PARAMS.arm(ARM)
    assert bound.axis_distance == pytest.approx(arm.upper_arm.length, abs=1e-12)
    # The forearm's far corner (J5 = 90 deg points the tool down, inside the forearm).
    corner = math.hypot(arm.forearm.length, arm.forearm.width / 2)
    assert corner < bound.r3 <= corner + 1e-5
    assert bound.r2 == pytest.approx(bound.axis_distance + bound.r3, abs=1e-5)


def test_moving_and_constant_pairs(checker: RobotCollisionChecker) -> None:
    pc = PathChecker(checker, ARM)
    assert set(pc.moving) == set(_MOVING)
    # Same-arm pairs inside the J3-carried group, and the other arms' pairs, are constant.
    assert ("middle_forearm", "middle_implant") in pc._constant
    assert ("left_end_effector", "left_wrist_pitch_link") in pc._constant
    # So are the moving arm's column and carriage against the other arms; never a pair of a
    # moving link with a link of another group.
    assert ("left_base", "middle_base") in pc._constant
    assert ("middle_carriage", "right_upper_arm") in pc._constant
    for a, b in pc._constant:
        if a in pc.moving or b in pc.moving:
            assert pc.group[a] == pc.group[b], (a, b)


def test_bad_input_is_refused(checker: RobotCollisionChecker) -> None:
    pc = path_checker(checker, ARM)
    for path in (np.zeros((0, 2)), np.zeros((3, 3)), np.array([[0.0, math.nan]])):
        with pytest.raises(InvalidPose):
            pc.check_path(SCENE, path)
    with pytest.raises(InvalidPose):
        pc.check_path(SCENE, np.zeros((2, 2)), safety=1.0)
    one = pc.check_path(SCENE, np.zeros((1, 2)))
    assert one.certified and one.n_samples == 1
    budget = pc.check_path(SCENE, np.radians([[0.0, 0.0], [-40.0, 0.0]]), max_samples=3)
    assert not budget.certified and budget.reason == "budget"


# -- keep-out zones --------------------------------------------------------------------------------
def test_path_through_a_zone_is_refused_and_around_it_accepted(
        checker: RobotCollisionChecker) -> None:
    pc = path_checker(checker, ARM)
    tool = forward_kinematics(PARAMS, {**SCENE, N2: DEG(-20.0), N3: 0.0})[f"{ARM}_tool"][:3, 3]
    spec = CylinderZone(center_m=tuple(map(float, tool)), radius_m=0.02, height_m=0.10)
    checker.set_environment({"retractor": zone_mesh(spec)})
    try:
        through = np.radians([[0.0, 0.0], [-30.0, 0.0]])
        rep = pc.check_path(SCENE, through)
        assert not rep.certified and rep.failure_in_environment and not rep.in_collision
        env = rep.environment_report()
        assert env.in_collision and env.first_collision_index is not None
        assert {o for _, o in env.first_collision_pairs} == {"retractor"}
        assert rep.first_collision_q is not None and rep.first_collision_q[0] > DEG(-20.0)
        # Around it: fold the elbow first (the wrist passes inside the zone), then stretch out
        # beyond it.
        around = np.radians([[0.0, 0.0], [0.0, -60.0], [-30.0, -60.0], [-30.0, 0.0]])
        rep = pc.check_path(SCENE, around)
        assert rep.certified, rep
        assert 0.0 < rep.env_min_bound <= rep.env_min_distance
        assert rep.env_min_distance - rep.env_min_bound <= TOL_M
        assert rep.env_closest_pair[1] == "retractor"
        # Oracle for the zone: dense samples of the same path with check_environment.
        states = []
        for a, b in itertools.pairwise(around):
            seg = samples_for_segment({N2: a[0], N3: a[1]}, {N2: b[0], N3: b[1]}, 0.002)
            states += [{**SCENE, **s} for s in (seg[1:] if states else seg)]
        dense = checker.check_environment(states, list(pc.moving))
        assert not dense.in_collision
        assert rep.env_min_bound <= dense.min_distance + 1e-7
        assert rep.env_min_distance <= dense.min_distance + TOL_M + 1e-7
    finally:
        checker.set_environment({})
