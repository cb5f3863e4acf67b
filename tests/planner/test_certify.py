"""Tests for certify.py: a certified segment is free at every dense sample; a hit is refused."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import collides

from planner import build_grid
from planner.certify import SegmentChecker, grid_segment_free
from tests.planner.scenes import PAPER_ARM, PAPER_OBSTACLES, arms, obstacle_lists

_DENSE = 400


def _dense_hits(arm, obstacles, q0, q1, clearance: float = 0.0) -> bool:
    return any(
        collides(arm, obstacles, *(q0 + s * (q1 - q0)), clearance)
        for s in np.linspace(0.0, 1.0, _DENSE)
    )


angle = st.floats(-math.radians(170), math.radians(170))


@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_segment_free_agrees_with_dense_sampling(data: st.DataObject) -> None:
    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm))
    clearance = data.draw(st.sampled_from([0.0, 0.01]))
    q0 = np.array([data.draw(angle), data.draw(angle)])
    q1 = q0 + np.array([data.draw(st.floats(-1.0, 1.0)), data.draw(st.floats(-1.0, 1.0))])
    checker = SegmentChecker(arm, obstacles, clearance)
    certified = checker.segment_free(q0, q1)
    hit = _dense_hits(arm, obstacles, q0, q1, clearance)
    if certified:
        assert not hit
    if hit:
        assert not certified


def test_segment_grazing_an_obstacle_is_refused() -> None:
    # At theta = 0 the forearm's far edge is at x = l1 + l2; a point 0.1 mm beyond it is hit
    # when the arm swings through theta1 = 0 with a 0.2 mm clearance.
    from planner import PlanarArm, PointObstacle

    arm = PlanarArm(0.3, 0.0, 0.2, 0.0)
    point = [PointObstacle((0.5001, 0.0))]
    checker = SegmentChecker(arm, point, margin=0.0002)
    assert not checker.segment_free(np.array([-0.3, 0.0]), np.array([0.3, 0.0]))
    assert SegmentChecker(arm, point, 0.0).segment_free(np.array([-0.3, 0.0]), np.array([0.3, 0.0]))


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_grid_segment_free_implies_free(data: st.DataObject) -> None:
    grid = build_grid(PAPER_ARM, PAPER_OBSTACLES, math.radians(3.0))
    q0 = np.array([data.draw(angle), data.draw(angle)])
    q1 = np.clip(
        q0 + np.array([data.draw(st.floats(-1, 1)), data.draw(st.floats(-1, 1))]),
        -math.radians(170),
        math.radians(170),
    )
    if grid_segment_free(grid, q0, q1):
        assert not _dense_hits(PAPER_ARM, PAPER_OBSTACLES, q0, q1)


def test_segment_with_vanishing_clearance_all_along_is_refused_with_bounded_work() -> None:
    # A point 0.1 nm outside the upper arm's shoulder disk: the clearance is the same 0.1 nm
    # for every theta1, so no finite sampling proves the sweep; it must be refused, quickly.
    from planner import PlanarArm, PointObstacle

    arm = PlanarArm(0.3, 0.04, 0.2, 0.02)
    checker = SegmentChecker(arm, [PointObstacle((0.0, -(0.02 + 1e-10)))])
    assert checker.point_free(np.array([1.0, 0.0]))
    assert not checker.segment_free(np.array([1.0, 0.0]), np.array([2.0, 0.0]))
