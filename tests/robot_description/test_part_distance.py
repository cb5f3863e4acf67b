"""Tests for part_distance.py: the ball cover contains its part, the ball bound never exceeds the
distance fcl measures, and the branch and bound finds the same minimum as fcl over every pair;
and that these checks would catch an unsound cover (balls too small: a skipped pair that is in
fact the closest one).

The exhaustive reference is independent of part_distance: trimesh CollisionManagers of the link
meshes' convex parts, posed by forward kinematics, one unsigned fcl query per pair.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from trimesh.collision import CollisionManager

from robot_description.collision import RobotCollisionChecker
from robot_description.kinematics import forward_kinematics
from robot_description.meshes import robot_link_meshes
from robot_description.parameters import load_parameters
from robot_description.part_distance import Block, PartSet, search, sphere_cover
from robot_description.path_check import path_checker
from robot_description.presets import preset_state

fcl = pytest.importorskip("fcl")

PARAMS = load_parameters()
ARM = "middle"
SCENE = preset_state(PARAMS, "paper_v_a")
DEG = math.radians


@functools.cache
def _parts() -> list[tuple[str, str, np.ndarray]]:
    """(part name, link, (N, 3) vertices in the link frame) of every convex part."""
    out = []
    for lk, mesh in robot_link_meshes(PARAMS).items():
        for k, p in enumerate(mesh.split(only_watertight=False)):
            out.append((f"{lk}#{k}", lk, np.asarray(p.vertices)))
    return out


def _inside_hull(verts: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) random points of the convex hull of ``verts`` (convex combinations), plus the
    vertices themselves and the midpoints of random vertex pairs (on edges and faces)."""
    w = rng.dirichlet(np.full(len(verts), 0.3), size=n)
    i, j = rng.integers(0, len(verts), size=(2, n))
    return np.vstack([w @ verts, verts, (verts[i] + verts[j]) / 2])


def _covered(points: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(N,) True where a point lies in some ball."""
    return (np.linalg.norm(points[:, None, :] - c[None, :, :], axis=2) <= r[None, :]).any(axis=1)


def test_cover_contains_every_part_of_the_robot() -> None:
    rng = np.random.default_rng(0)
    for name, _, verts in _parts():
        c, r = sphere_cover(verts)
        pts = _inside_hull(verts, rng, 400)
        assert _covered(pts, c, r).all(), name
        # Not vacuous: no ball is larger than the part itself.
        diameter = np.linalg.norm(verts[:, None, :] - verts[None, :, :], axis=2).max()
        assert r.max() <= diameter + 1e-6, name


_clouds = st.tuples(
    st.integers(0, 2**32 - 1),
    st.tuples(st.floats(1e-4, 0.5), st.floats(1e-4, 0.5), st.floats(0.0, 0.5)),
    st.integers(1, 40))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(_clouds)
def test_cover_contains_the_hull_of_any_point_cloud(cloud: tuple[int, tuple[float, ...], int]
                                                    ) -> None:
    """Boxes, needles, plates and single points in any orientation."""
    seed, size, n = cloud
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    verts = (rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array(size)) @ q.T + rng.normal(size=3)
    c, r = sphere_cover(verts)
    assert _covered(_inside_hull(verts, rng, 300), c, r).all()


# -- the bound and the search against fcl over every pair ------------------------------------
class _Exhaustive:
    """Every part of the robot in its own trimesh manager; poses by forward kinematics."""

    def __init__(self) -> None:
        self.mgr: dict[str, CollisionManager] = {}
        self.link: dict[str, str] = {}
        meshes = robot_link_meshes(PARAMS)
        for lk, mesh in meshes.items():
            for k, p in enumerate(mesh.split(only_watertight=False)):
                m = CollisionManager()
                m.add_object("x", p)
                self.mgr[f"{lk}#{k}"] = m
                self.link[f"{lk}#{k}"] = lk

    def pose(self, state: dict[str, float]) -> None:
        frames = forward_kinematics(PARAMS, state)
        for name, m in self.mgr.items():
            m.set_transform("x", frames[self.link[name]])

    def distance(self, a: str, b: str) -> float:
        data = fcl.DistanceData(fcl.DistanceRequest(enable_signed_distance=False))
        self.mgr[a]._manager.distance(self.mgr[b]._manager, data, fcl.defaultDistanceCallback)
        return float(data.result.min_distance)


@functools.cache
def _exhaustive() -> _Exhaustive:
    return _Exhaustive()


@functools.cache
def _set() -> tuple[PartSet, list[int], list[int]]:
    """A PartSet of every part (its own geometry), the middle arm's moving parts and the other
    arms' parts."""
    checker = RobotCollisionChecker(PARAMS)
    pc = path_checker(checker, ARM)
    ps = pc._ps
    moving = [i for i, lk in enumerate(ps.link) if lk in pc.moving]
    others = [i for i, lk in enumerate(ps.link) if not lk.startswith(f"{ARM}_")]
    return ps, moving, others


def _posed(ps: PartSet, state: dict[str, float]) -> None:
    frames = forward_kinematics(PARAMS, state)
    for lk in set(ps.link):
        ps.pose([i for i, x in enumerate(ps.link) if x == lk], frames[lk])


# Middle-arm poses with its wrist and forearm near the left arm (paper_v_a), where the closest
# pair changes from pose to pose, a few of them in contact.
_near = st.tuples(st.floats(-40.0, 0.0), st.floats(20.0, 135.0), st.floats(0.0, 0.3))


def _state(p: tuple[float, float, float]) -> dict[str, float]:
    return {**SCENE, f"{ARM}_j2_shoulder": DEG(p[0]), f"{ARM}_j3_elbow": DEG(p[1]),
            f"{ARM}_j1_lift": p[2]}


def _check_pose(ps: PartSet, moving: list[int], others: list[int], p: tuple[float, ...],
                cutoff: float = math.inf) -> tuple[float, float, float, bool]:
    """(exhaustive minimum, search value, smallest bound, exact) at pose p."""
    state = _state(p)  # type: ignore[arg-type]
    _posed(ps, state)
    ex = _exhaustive()
    ex.pose(state)
    block = Block.of(ps, moving, ps, others)
    lb = block.bounds(ps, ps)
    dist = np.array([[ex.distance(ps.names[i], ps.names[j]) for j in others] for i in moving])
    # The bound never exceeds the distance (an intersecting pair: -1, its bound <= 0).
    assert np.all(lb <= np.where(dist < 0, 0.0, dist) + 1e-9), (p, float((lb - dist).max()))
    v, _, _, exact = search(ps, ps, block, lb, cutoff)
    return float(dist.min()), v, float(lb.min()), exact


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(_near)
def test_search_finds_the_minimum_over_every_pair(p: tuple[float, float, float]) -> None:
    ps, moving, others = _set()
    best, v, _, exact = _check_pose(ps, moving, others, p)
    assert exact and v == pytest.approx(best, abs=1e-9)


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(_near, st.floats(0.0, 0.15))
def test_search_below_a_cutoff_is_exact_or_a_lower_bound(p: tuple[float, float, float],
                                                         cutoff: float) -> None:
    ps, moving, others = _set()
    best, v, low, exact = _check_pose(ps, moving, others, p, cutoff)
    if best < cutoff:  # it may matter: measured
        assert exact and v == pytest.approx(best, abs=1e-9)
    else:  # a proven lower bound, at least the cutoff or the balls' bound
        assert not exact or v == pytest.approx(best, abs=1e-9)
        assert v <= best + 1e-9 and v >= min(cutoff, low) - 1e-12


def test_an_unsound_cover_is_caught() -> None:
    """The checks above have teeth: with every ball shrunk to 60 % (no longer containing its
    part), the search skips pairs that are in fact the closest, and the same poses show it."""
    ps, moving, others = _set()
    poses = [(-30.0, 80.0 + 2.5 * k, 0.0) for k in range(12)] + [(-10.0, 60.0, 0.0)]
    saved = ps.radius.copy()
    wrong = 0
    try:
        ps.radius *= 0.6
        for p in poses:
            state = _state(p)
            _posed(ps, state)
            ex = _exhaustive()
            ex.pose(state)
            block = Block.of(ps, moving, ps, others)  # radii sums taken from the shrunk balls
            v, *_ = search(ps, ps, block, block.bounds(ps, ps))
            best = min(ex.distance(ps.names[i], ps.names[j]) for i in moving for j in others)
            wrong += v > best + 1e-9
    finally:
        ps.radius[:] = saved
    assert wrong > 0


# -- the path check's bounds in place of distances ---------------------------------------------
def test_sample_bounds_are_below_the_distances_they_stand_for() -> None:
    """Without refinement the check measures a sample only where its value can shorten a step;
    every value it keeps as a bound is at most the distance measured there independently."""
    checker = RobotCollisionChecker(PARAMS)
    checker.set_environment({})
    pc = path_checker(checker, ARM)
    path = np.radians([[0.0, 0.0], [-43.5, 109.5], [-42.22046173, 126.82086536],
                       [-32.13, 130.18]])
    rep = pc.check_path(SCENE, path, min_tol_m=None)
    assert rep.certified
    bounds = [x for x in rep.samples if not x.exact[1]]
    assert bounds, "nothing was left as a bound: the test would prove nothing"
    ex = _exhaustive()
    others = [n for n in ex.mgr if not n.startswith(f"{ARM}_")]
    mov = [n for n in ex.mgr if ex.link[n] in pc.moving]
    for x in bounds:
        state = {**SCENE, **dict(zip(pc.joint_names, x.joints, strict=True))}
        ex.pose(state)
        cross = min(ex.distance(a, b) for a in mov for b in others)
        assert x.d_cross <= cross + 1e-9
        assert x.d_robot <= cross + 1e-9  # the robot distance includes the cross-arm pairs
