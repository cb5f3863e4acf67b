"""Tests for the benchmark's baseline map: the fast map is the exhaustive one, cell for cell."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.baseline import build_grid, build_grid_exhaustive
from tests.planner.scenes import arms, obstacle_lists


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_fast_map_equals_thresholding_every_centre(data: st.DataObject) -> None:
    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm, max_size=5))
    res = math.radians(data.draw(st.sampled_from([3.0, 4.0, 7.0])))
    clearance = data.draw(st.sampled_from([0.0, 0.01]))
    fast = build_grid(arm, obstacles, res, clearance)
    slow = build_grid_exhaustive(arm, obstacles, res, clearance)
    assert np.array_equal(fast.occupied, slow.occupied)
    assert np.array_equal(fast.lo, slow.lo)


def test_no_obstacles_gives_a_free_map() -> None:
    from tests.planner.scenes import PAPER_ARM

    assert not build_grid(PAPER_ARM, [], math.radians(2.0)).occupied.any()
