"""Tests for grid.py: the conservative grid never frees a colliding configuration."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracle import collides, forearm_margin, upper_arm_margin

from planner import build_grid
from planner.errors import InvalidInput
from tests.planner.scenes import PAPER_ARM, PAPER_OBSTACLES, arms, obstacle_lists


def _boundary_free_cells(occupied: np.ndarray) -> np.ndarray:
    """(k, 2) free cells with an occupied 8-neighbour: where a wrong grid would show first."""
    pad = np.pad(occupied, 1, constant_values=False)
    near = np.zeros_like(occupied)
    n1, n2 = occupied.shape
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            near |= pad[1 + di : 1 + di + n1, 1 + dj : 1 + dj + n2]
    return np.argwhere(near & ~occupied)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_free_cells_are_free_everywhere_inside(data: st.DataObject) -> None:
    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm))
    clearance = data.draw(st.sampled_from([0.0, 0.01]))
    res = math.radians(data.draw(st.sampled_from([2.0, 4.0, 6.0])))
    grid = build_grid(arm, obstacles, res, clearance)
    cells = _boundary_free_cells(grid.occupied)
    if len(cells) == 0:
        return
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    picks = cells[rng.choice(len(cells), size=min(12, len(cells)), replace=False)]
    # Corners, edge midpoints and random interior points of each closed cell.
    offsets = [(0, 0), (0, 1), (1, 0), (1, 1), (0.5, 0), (0, 0.5), (1, 0.5), (0.5, 1)]
    offsets += [tuple(rng.random(2)) for _ in range(6)]
    for i, j in picks:
        for u, v in offsets:
            t1 = grid.lo[0] + (i + u) * res
            t2 = grid.lo[1] + (j + v) * res
            assert not collides(arm, obstacles, t1, t2, clearance), (i, j, u, v)


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_grid_blocks_only_cells_near_obstacles(data: st.DataObject) -> None:
    """A cell is blocked only if its centre is within the grid's stated inflation."""
    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm))
    res = math.radians(data.draw(st.sampled_from([2.0, 5.0])))
    grid = build_grid(arm, obstacles, res)
    delta = 2 * (arm.l1 + arm.forearm_reach) * math.sin(res / 4)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    blocked = np.argwhere(grid.occupied)
    if len(blocked) == 0:
        return
    for i, j in blocked[rng.choice(len(blocked), size=min(20, len(blocked)), replace=False)]:
        t1, t2 = grid.centre(i, j)
        upper_ok = upper_arm_margin(arm, obstacles, t1) > arm.upper_arm_reach * res / 2 + 1e-9
        fore_ok = (
            forearm_margin(arm, obstacles, t1, t2) > delta + arm.forearm_reach * res / 2 + 1e-9
        )
        assert not (upper_ok and fore_ok), (i, j)


def test_grid_shape_and_cell_convention() -> None:
    grid = build_grid(PAPER_ARM, PAPER_OBSTACLES, math.radians(1.0))
    assert grid.shape == (340, 340)
    assert np.allclose(grid.lo, np.radians([-170, -170]))
    assert np.allclose(grid.centre(0, 0), np.radians([-169.5, -169.5]))
    assert grid.cell_of(np.radians([-169.2, 10.0])) == (0, 180)


def test_no_obstacles_means_free_grid() -> None:
    grid = build_grid(PAPER_ARM, [], math.radians(2.0))
    assert not grid.occupied.any()


def test_obstacle_at_the_shoulder_blocks_everything() -> None:
    from planner import PointObstacle

    grid = build_grid(PAPER_ARM, [PointObstacle((0.0, 0.01))], math.radians(5.0))
    assert grid.occupied.all() and grid.upper_blocked.all()


def test_bad_resolution_is_refused() -> None:
    for res in (0.0, -1.0, math.nan, math.inf, 10.0):
        try:
            build_grid(PAPER_ARM, PAPER_OBSTACLES, res)
        except InvalidInput:
            continue
        raise AssertionError(f"resolution {res} accepted")
