"""Tests for certify.py: a certified segment is free at every dense sample; a hit is refused;
and a segment with room to spare is certified (so a checker that refuses everything fails
these tests as surely as one that accepts everything: see the mutation tests at the end)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import collides, forearm_margin, upper_arm_margin

from planner import PlanarArm, build_grid
from planner.certify import _MAX_SAMPLES, SegmentChecker, grid_segment_free, grid_segments_free
from planner.grid import OccupancyGrid
from planner.obstacles import Obstacle
from tests.planner.scenes import PAPER_ARM, PAPER_OBSTACLES, arms, obstacle_lists

_DENSE = 400
_GRID_RES = math.radians(3.0)


def _dense(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    return q0 + np.linspace(0.0, 1.0, _DENSE)[:, None] * (q1 - q0)


def _dense_hits(arm, obstacles, q0, q1, clearance: float = 0.0) -> bool:
    return any(collides(arm, obstacles, *q, clearance) for q in _dense(q0, q1))


def _dense_margin(arm: PlanarArm, obstacles, q0, q1, clearance: float = 0.0) -> float:
    """Smallest oracle margin [m] over the dense samples (<= 0: a sample collides)."""
    return min(min(upper_arm_margin(arm, obstacles, q[0], clearance),
                   forearm_margin(arm, obstacles, q[0], q[1], clearance))
               for q in _dense(q0, q1))


def _roomy(arm: PlanarArm, q0: np.ndarray, q1: np.ndarray, margin: float) -> bool:
    """Whether a sound bisection must certify the segment: the clearance moves at most
    K = reach |dq1| + forearm_reach |dq2| [m] along it and the dense samples are 1/(_DENSE-1)
    apart, so a dense margin above 2 K/(_DENSE-1) keeps the true clearance above half that
    margin everywhere, and samples that far apart (well under _MAX_SAMPLES) prove it."""
    dq = np.abs(q1 - q0)
    k = arm.reach * dq[0] + arm.forearm_reach * dq[1]
    if margin <= 0.0:
        return False
    # The margin must be one the checker's squared distances can hold: 7e-238 m underflows
    # to a contact (a refusal, the safe side), which no check can be asked to see.
    if margin <= 1e-9:
        return False
    return k == 0.0 or (margin > 4.0 * k / (_DENSE - 1) and 4.0 * k / margin < _MAX_SAMPLES / 4)


angle = st.floats(-math.radians(170), math.radians(170))

CheckerFactory = Callable[[PlanarArm, list[Obstacle], float], SegmentChecker]


def check_segment_checker(make: CheckerFactory, data: st.DataObject) -> None:
    """Sound (certified => no dense hit) and complete with room to spare (roomy => certified)."""
    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm))
    clearance = data.draw(st.sampled_from([0.0, 0.01]))
    q0 = np.array([data.draw(angle), data.draw(angle)])
    q1 = q0 + np.array([data.draw(st.floats(-1.0, 1.0)), data.draw(st.floats(-1.0, 1.0))])
    certified = make(arm, obstacles, clearance).segment_free(q0, q1)
    margin = _dense_margin(arm, obstacles, q0, q1, clearance)
    if certified:
        assert margin > 0.0, "certified a segment that collides"
    if _roomy(arm, q0, q1, margin):
        assert certified, f"refused a segment with {margin * 1e3:.1f} mm to spare"


def check_grid_segment(free: Callable[[OccupancyGrid, np.ndarray, np.ndarray], bool],
                       data: st.DataObject) -> None:
    """Sound (free in the grid => no dense hit) and complete where every cell the segment
    meets is free for sure: each point more than (K1 + K2) res + delta clear, K1, K2 the
    arm's reaches and delta the grid's forearm inflation (planner.grid)."""
    grid = build_grid(PAPER_ARM, PAPER_OBSTACLES, _GRID_RES)
    lo, hi = grid.lo + 1e-6, grid.lo + np.array(grid.shape) * _GRID_RES - 1e-6
    q0 = np.clip([data.draw(angle), data.draw(angle)], lo, hi)
    q1 = np.clip(q0 + np.array([data.draw(st.floats(-1, 1)), data.draw(st.floats(-1, 1))]),
                 lo, hi)
    ok = free(grid, q0, q1)
    margin = _dense_margin(PAPER_ARM, PAPER_OBSTACLES, q0, q1)
    if ok:
        assert margin > 0.0, "a grid-free segment collides"
    dq = np.abs(q1 - q0)
    k = PAPER_ARM.reach * dq[0] + PAPER_ARM.forearm_reach * dq[1]
    cell = (PAPER_ARM.reach + PAPER_ARM.forearm_reach) * _GRID_RES
    delta = 2 * PAPER_ARM.reach * math.sin(_GRID_RES / 4)
    if margin > cell + delta + k / (_DENSE - 1):
        assert ok, f"refused a segment {margin * 1e3:.0f} mm clear of everything"


@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_segment_free_agrees_with_dense_sampling(data: st.DataObject) -> None:
    check_segment_checker(SegmentChecker, data)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_grid_segment_free_agrees_with_dense_sampling(data: st.DataObject) -> None:
    check_grid_segment(grid_segment_free, data)


def test_segment_grazing_an_obstacle_is_refused() -> None:
    # At theta = 0 the forearm's far edge is at x = l1 + l2; a point 0.1 mm beyond it is hit
    # when the arm swings through theta1 = 0 with a 0.2 mm clearance.
    from planner import PointObstacle

    arm = PlanarArm(0.3, 0.0, 0.2, 0.0)
    point = [PointObstacle((0.5001, 0.0))]
    checker = SegmentChecker(arm, point, margin=0.0002)
    assert not checker.segment_free(np.array([-0.3, 0.0]), np.array([0.3, 0.0]))
    assert SegmentChecker(arm, point, 0.0).segment_free(np.array([-0.3, 0.0]), np.array([0.3, 0.0]))


def test_segment_with_vanishing_clearance_all_along_is_refused_with_bounded_work() -> None:
    # A point 0.1 nm outside the upper arm's shoulder disk: the clearance is the same 0.1 nm
    # for every theta1, so no finite sampling proves the sweep; it must be refused, quickly.
    from planner import PointObstacle

    arm = PlanarArm(0.3, 0.04, 0.2, 0.02)
    checker = SegmentChecker(arm, [PointObstacle((0.0, -(0.02 + 1e-10)))])
    assert checker.point_free(np.array([1.0, 0.0]))
    assert not checker.segment_free(np.array([1.0, 0.0]), np.array([2.0, 0.0]))


# -- mutation checks: the property tests above must catch a checker that lies either way -------


class _RefusesAll(SegmentChecker):
    def segments_free(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        return np.zeros(len(np.reshape(q0, (-1, 2))), dtype=bool)


class _AcceptsAll(SegmentChecker):
    def segments_free(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        return np.ones(len(np.reshape(q0, (-1, 2))), dtype=bool)


@pytest.mark.parametrize("mutant", [_RefusesAll, _AcceptsAll], ids=["refuses", "accepts"])
def test_the_segment_property_catches_a_lying_checker(mutant: type[SegmentChecker]) -> None:
    @settings(max_examples=300, deadline=None, database=None)
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        check_segment_checker(mutant, data)

    with pytest.raises(AssertionError):
        prop()


@pytest.mark.parametrize("answer", [False, True], ids=["refuses", "accepts"])
def test_the_grid_property_catches_a_lying_checker(answer: bool) -> None:
    @settings(max_examples=300, deadline=None, database=None)
    @given(data=st.data())
    def prop(data: st.DataObject) -> None:
        check_grid_segment(lambda grid, q0, q1: answer, data)

    with pytest.raises(AssertionError):
        prop()


# -- batched checks: the same answers as one segment at a time ---------------------------------


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_batched_grid_segments_are_sound_and_complete(data: st.DataObject) -> None:
    check_grid_segment(lambda grid, q0, q1: bool(grid_segments_free(grid, q0[None], q1[None])[0]),
                       data)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), res_deg=st.sampled_from([1.0, 3.0, 7.0]))
def test_batched_grid_segments_match_the_scalar_test(seed: int, res_deg: float) -> None:
    """Random segments, and ones along grid lines, through lattice points, of zero length and
    leaving the grid: the batch answers exactly as grid_segment_free does for each."""
    grid = build_grid(PAPER_ARM, PAPER_OBSTACLES, math.radians(res_deg))
    rng = np.random.default_rng(seed)
    n = 60
    q0 = rng.uniform(-3.2, 3.2, (n, 2))
    q1 = q0 + rng.uniform(-1.0, 1.0, (n, 2))
    q1[:5] = q0[:5]  # points
    q1[5:10, 0] = q0[5:10, 0]  # along theta2
    lattice = grid.lo + rng.integers(0, 20, (20, 2)) * grid.resolution
    q0[10:20], q1[10:20] = lattice[:10], lattice[10:]  # grid corners to grid corners
    centres = grid.centre(rng.integers(0, 20, 20), rng.integers(0, 20, 20))
    q0[20:30], q1[20:30] = centres[:10], centres[10:]
    want = [grid_segment_free(grid, a, b) for a, b in zip(q0, q1, strict=True)]
    assert grid_segments_free(grid, q0, q1).tolist() == want
    assert grid_segments_free(grid, q0[:0], q1[:0]).shape == (0,)


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_a_batch_of_segments_gets_the_answers_each_gets_alone(data: st.DataObject) -> None:
    """Each segment's sampling depends on its own gaps only, so batching changes nothing."""
    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm))
    checker = SegmentChecker(arm, obstacles)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    q0 = rng.uniform(-3.0, 3.0, (12, 2))
    q1 = q0 + rng.uniform(-1.0, 1.0, (12, 2))
    q1[0] = q0[0]
    alone = [checker.segment_free(a, b) for a, b in zip(q0, q1, strict=True)]
    assert checker.segments_free(q0, q1).tolist() == alone
