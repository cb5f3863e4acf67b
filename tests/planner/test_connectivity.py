"""connected_ends against an exhaustive breadth-first search on random grids, and the search."""

from __future__ import annotations

from collections import deque

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.astar import weighted_astar
from planner.connectivity import connected_ends

Cell = tuple[int, int]


def _reachable(free: np.ndarray, start: Cell) -> set[Cell]:
    """Every free cell the search's 8-connected moves reach from a free start (no wrap)."""
    n1, n2 = free.shape
    seen = {start}
    todo = deque([start])
    while todo:
        i, j = todo.popleft()
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                c = (i + di, j + dj)
                if 0 <= c[0] < n1 and 0 <= c[1] < n2 and free[c] and c not in seen:
                    seen.add(c)
                    todo.append(c)
    return seen


@st.composite
def _problem(draw: st.DrawFn) -> tuple[np.ndarray, dict[Cell, float], dict[Cell, float]]:
    n1 = draw(st.integers(1, 14))
    n2 = draw(st.integers(1, 14))
    density = draw(st.floats(0.0, 0.8))
    seed = draw(st.integers(0, 2**32 - 1))
    free = np.random.default_rng(seed).random((n1, n2)) >= density
    cells = [(int(i), int(j)) for i, j in np.argwhere(free)]
    if not cells:
        free[0, 0] = True
        cells = [(0, 0)]
    pick = st.sampled_from(cells)
    sources = {c: 0.1 for c in draw(st.lists(pick, min_size=1, max_size=4))}
    targets = {c: 0.2 for c in draw(st.lists(pick, min_size=1, max_size=4))}
    return free, sources, targets


@settings(max_examples=300, deadline=None)
@given(_problem())
def test_agrees_with_breadth_first_search(
    problem: tuple[np.ndarray, dict[Cell, float], dict[Cell, float]],
) -> None:
    free, sources, targets = problem
    reach = {s: _reachable(free, s) for s in sources}
    want_targets = {t for t in targets if any(t in r for r in reach.values())}
    want_sources = {s for s in sources if any(t in reach[s] for t in want_targets)}
    got_sources, got_targets = connected_ends(free, sources, targets)
    assert set(got_targets) == want_targets
    assert set(got_sources) == want_sources
    assert all(got_sources[c] == sources[c] for c in got_sources)
    assert all(got_targets[c] == targets[c] for c in got_targets)


@settings(max_examples=200, deadline=None)
@given(_problem(), st.sampled_from([0.5, 0.7, 0.9]))
def test_the_search_finds_a_path_exactly_when_the_ends_are_connected(
    problem: tuple[np.ndarray, dict[Cell, float], dict[Cell, float]], weight: float
) -> None:
    free, sources, targets = problem
    kept_sources, kept_targets = connected_ends(free, sources, targets)
    goal = next(iter(targets))
    found = weighted_astar(free, sources, targets, (goal[0] + 0.5, goal[1] + 0.5), (0.0, 0.0),
                           1.0, weight)
    assert found.found == bool(kept_targets)
    if found.found:  # the path runs between kept ends
        assert tuple(found.cells[0]) in kept_sources
        assert tuple(found.cells[-1]) in kept_targets


def test_diagonal_between_two_occupied_side_cells_connects() -> None:
    free = np.array([[True, False], [False, True]])
    assert connected_ends(free, {(0, 0): 0.0}, {(1, 1): 0.0}) == ({(0, 0): 0.0}, {(1, 1): 0.0})


def test_the_grid_does_not_wrap_round_the_joint_limits() -> None:
    free = np.ones((5, 6), dtype=bool)
    free[:, 2] = False  # a wall; the only other way round is through the limit, not allowed
    free[2, :] = [True, True, False, True, True, True]
    assert connected_ends(free, {(2, 0): 0.0}, {(2, 5): 0.0}) == ({}, {})
    free = np.ones((6, 5), dtype=bool)
    free[2, :] = False
    assert connected_ends(free, {(0, 2): 0.0}, {(5, 2): 0.0}) == ({}, {})
