"""Tests for astar.py on grids whose answers can be checked by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.astar import weighted_astar
from planner.errors import InvalidInput


def _search(free: np.ndarray, src: tuple[int, int], dst: tuple[int, int], w: float = 0.5):
    goal = (dst[0] + 0.5, dst[1] + 0.5)  # cell centre with lo = 0 and resolution 1
    return weighted_astar(free, {src: 0.0}, {dst: 0.0}, goal, (0.0, 0.0), 1.0, w)


def test_open_grid_goes_straight_along_the_diagonal() -> None:
    found = _search(np.ones((5, 5), dtype=bool), (0, 0), (4, 4))
    assert found.cost == pytest.approx(4 * math.sqrt(2))
    assert found.cells.tolist() == [[k, k] for k in range(5)]


def test_wall_with_one_gap_costs_four_diagonals_and_four_straights() -> None:
    free = np.ones((5, 5), dtype=bool)
    free[0:4, 2] = False  # a wall across column 2, open only in row 4
    found = _search(free, (0, 0), (0, 4))
    assert found.cost == pytest.approx(4 + 4 * math.sqrt(2))
    assert [4, 2] in found.cells.tolist()
    assert found.cells[0].tolist() == [0, 0] and found.cells[-1].tolist() == [0, 4]


def test_steps_are_between_8_neighbours_of_free_cells() -> None:
    rng = np.random.default_rng(3)
    free = rng.random((30, 30)) > 0.3
    free[0, 0] = free[29, 29] = True
    found = _search(free, (0, 0), (29, 29), w=0.7)
    if found.found:
        steps = np.abs(np.diff(found.cells, axis=0))
        assert steps.max() == 1 and (steps.sum(axis=1) > 0).all()
        assert free[found.cells[:, 0], found.cells[:, 1]].all()


def test_unreachable_target_ends_with_every_reachable_cell_expanded_once() -> None:
    free = np.ones((6, 6), dtype=bool)
    free[:, 3] = False
    found = _search(free, (0, 0), (0, 5))
    assert not found.found and math.isinf(found.cost)
    assert found.expanded == 18  # columns 0-2, each cell exactly once


def test_weight_trades_cost_for_expansions() -> None:
    free = np.ones((40, 40), dtype=bool)
    free[5:35, 20] = False
    plain = _search(free, (20, 0), (20, 39), w=0.5)
    greedy = _search(free, (20, 0), (20, 39), w=0.9)
    assert greedy.expanded < plain.expanded
    assert plain.cost <= greedy.cost <= 9 * plain.cost  # bounded by w / (1 - w)


@pytest.mark.parametrize("w", [0.49, 0.91, math.nan])
def test_weight_outside_range_is_refused(w: float) -> None:
    with pytest.raises(InvalidInput, match="weight"):
        _search(np.ones((3, 3), dtype=bool), (0, 0), (2, 2), w=w)
