"""Tests for the search footprint (planner.footprint): recorded only on request, and checked
against the brute-force oracle (tests/oracle.py) rather than the planner's own grid."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from oracle import collides

from planner import PlanarArm, PlannerOptions, SearchFootprint, plan
from planner.astar import weighted_astar
from planner.footprint import polyline_cells
from tests.planner.scenes import (
    PAPER_ARM,
    PAPER_GOAL,
    PAPER_OBSTACLES,
    PAPER_START,
    arms,
    obstacle_lists,
)


def _brute_force_free(arm: PlanarArm, obstacles: list, fp: SearchFootprint,
                      cells: np.ndarray) -> bool:
    """Every listed cell is free at its centre and its four corners, by the oracle."""
    r = fp.resolution
    for i, j in cells:
        for du, dv in ((0.5, 0.5), (0, 0), (0, 1), (1, 0), (1, 1)):
            t1, t2 = fp.lo[0] + (i + du) * r, fp.lo[1] + (j + dv) * r
            if collides(arm, obstacles, t1, t2):
                return False
    return True


def _check(arm: PlanarArm, obstacles: list, start: tuple[float, float],
           goal: tuple[float, float], res_deg: float) -> None:
    result = plan(arm, obstacles, start, goal,
                  PlannerOptions(resolution=math.radians(res_deg), footprint=True))
    fp = result.footprint
    if result.status in ("invalid_start", "invalid_goal"):
        assert fp is None
        return
    assert fp is not None and result.grid is not None
    assert fp.shape == result.grid.shape
    assert fp.resolution == result.grid.resolution
    expanded = fp.expanded()
    assert expanded.shape == fp.shape and expanded.dtype == bool
    assert int(expanded.sum()) == fp.expanded_count <= result.expanded
    cells = np.argwhere(expanded)
    assert _brute_force_free(arm, obstacles, fp, cells)
    if len(fp.path_cells):
        # the path's cells were all expanded: the goal's cell is expanded when it is reached
        assert expanded[fp.path_cells[:, 0], fp.path_cells[:, 1]].all()
        steps = np.abs(np.diff(fp.path_cells, axis=0))
        assert steps.max(initial=0) <= 1
        assert tuple(fp.path_cells[0]) in {tuple(c) for c in cells}  # the start's cell
    if result.ok:
        assert len(fp.polyline_cells) > 0 or result.path.shape[0] == 2
        # Every cell that a dense sampling of the path visits is listed.
        n1, n2 = fp.shape
        samples = np.concatenate([np.linspace(a, b, 400) for a, b in
                                  zip(result.path[:-1], result.path[1:], strict=True)])
        ij = np.floor((samples - np.asarray(fp.lo)) / fp.resolution).astype(int)
        ij = ij[(ij[:, 0] >= 0) & (ij[:, 0] < n1) & (ij[:, 1] >= 0) & (ij[:, 1] < n2)]
        sampled = {tuple(c) for c in ij}
        listed = {tuple(c) for c in fp.polyline_cells}
        assert sampled <= listed  # no cell the path visits is missing
    else:
        assert len(fp.polyline_cells) == 0 and len(fp.path_cells) == 0


def test_no_footprint_unless_asked() -> None:
    result = plan(PAPER_ARM, PAPER_OBSTACLES, PAPER_START, PAPER_GOAL)
    assert result.ok and result.footprint is None
    free = np.ones((5, 5), dtype=bool)
    assert weighted_astar(free, {(0, 0): 0.0}, {(4, 4): 0.0}, (4.5, 4.5), (0.0, 0.0),
                          1.0).closed is None


def test_paper_scene_footprint_against_the_oracle() -> None:
    _check(PAPER_ARM, list(PAPER_OBSTACLES), PAPER_START, PAPER_GOAL, 1.0)


def test_footprint_leaves_the_plan_unchanged() -> None:
    opts = PlannerOptions(resolution=math.radians(1.0))
    plain = plan(PAPER_ARM, PAPER_OBSTACLES, PAPER_START, PAPER_GOAL, opts)
    rec = plan(PAPER_ARM, PAPER_OBSTACLES, PAPER_START, PAPER_GOAL,
               PlannerOptions(resolution=math.radians(1.0), footprint=True))
    assert np.array_equal(plain.path, rec.path) and plain.expanded == rec.expanded
    assert rec.footprint is not None
    assert len(rec.footprint.path_cells) == len(rec.grid_path) - 2  # the exact ends aside


def test_astar_closed_set_is_exactly_the_expanded_cells() -> None:
    free = np.ones((6, 6), dtype=bool)
    free[:, 3] = False
    found = weighted_astar(free, {(0, 0): 0.0}, {(0, 5): 0.0}, (0.5, 5.5), (0.0, 0.0), 1.0,
                           0.5, record=True)
    assert found.closed is not None
    assert found.closed[:, :3].all() and not found.closed[:, 3:].any()
    assert int(found.closed.sum()) == found.expanded == 18


def test_direct_segment_has_no_expansions_and_its_cells() -> None:
    arm = PlanarArm(0.3, 0.02, 0.3, 0.02)
    result = plan(arm, [], (0.0, 0.0), (0.1, 0.05),
                  PlannerOptions(resolution=math.radians(1.0), footprint=True))
    assert result.ok and result.footprint is not None
    fp = result.footprint
    assert fp.expanded_count == 0 and not fp.expanded().any() and len(fp.path_cells) == 0
    assert len(fp.polyline_cells) >= 6  # 0.1 rad ~ 5.7 cells along theta1


def test_polyline_cells_by_hand() -> None:
    # From (0.5, 0.5) to (2.5, 1.5) in unit cells: crosses x = 1, y = 1, x = 2.
    cells = polyline_cells(np.array([[0.5, 0.5], [2.5, 1.5]]), (4, 4), (0.0, 0.0), 1.0)
    assert cells.tolist() == [[0, 0], [1, 0], [1, 1], [2, 1]]
    # Out of the grid: left out; a revisit is listed once.
    cells = polyline_cells(np.array([[0.5, 0.5], [5.5, 0.5], [0.5, 0.5]]), (3, 3),
                           (0.0, 0.0), 1.0)
    assert cells.tolist() == [[0, 0], [1, 0], [2, 0]]  # (5, 0) is outside


def test_packed_bits_round_trip() -> None:
    rng = np.random.default_rng(5)
    mask = rng.random((7, 13)) > 0.5
    fp = SearchFootprint.build((7, 13), (0.0, 0.0), 0.1, mask, np.empty((0, 2)),
                               np.empty((0, 2)))
    assert len(fp.expanded_bits) == math.ceil(7 * 13 / 8)
    assert np.array_equal(fp.expanded(), mask)
    flat = np.unpackbits(np.frombuffer(fp.expanded_bits, np.uint8))
    assert flat[3 * 13 + 4] == mask[3, 4]  # cell (i, j) is bit i * n2 + j, MSB first


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_scenes_footprint_against_the_oracle(data: st.DataObject) -> None:
    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm, max_size=4))
    lim = math.radians(170)
    start = (data.draw(st.floats(-lim, lim)), data.draw(st.floats(-lim, lim)))
    goal = (data.draw(st.floats(-lim, lim)), data.draw(st.floats(-lim, lim)))
    assume(not collides(arm, obstacles, *start) and not collides(arm, obstacles, *goal))
    _check(arm, obstacles, start, goal, data.draw(st.sampled_from([3.0, 4.0])))


@pytest.mark.parametrize("res_deg", [1.0, 2.0])
def test_paper_scene_at_two_resolutions(res_deg: float) -> None:
    _check(PAPER_ARM, list(PAPER_OBSTACLES), PAPER_START, PAPER_GOAL, res_deg)
