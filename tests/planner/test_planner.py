"""Tests for planner.py: exact ends, certified paths, clear refusals."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from oracle import arm_obstacle_distance, collides

from planner import (
    GoalInCollision,
    InvalidInput,
    NoPath,
    PlanarArm,
    PlannerOptions,
    PointObstacle,
    SegmentObstacle,
    StartInCollision,
    plan,
)
from tests.planner.scenes import (
    PAPER_ARM,
    PAPER_GOAL,
    PAPER_OBSTACLES,
    PAPER_START,
    arms,
    obstacle_lists,
)


def _assert_valid_path(arm, obstacles, path, start, goal, clearance=0.0) -> None:
    assert np.array_equal(path[0], np.asarray(start, dtype=float))
    assert np.array_equal(path[-1], np.asarray(goal, dtype=float))
    (lo1, hi1), (lo2, hi2) = arm.limits
    assert np.all(path[:, 0] >= lo1) and np.all(path[:, 0] <= hi1)
    assert np.all(path[:, 1] >= lo2) and np.all(path[:, 1] <= hi2)
    for a, b in itertools.pairwise(path):
        steps = max(2, int(np.hypot(*(b - a)) / math.radians(0.25)))
        for s in np.linspace(0, 1, steps):
            assert not collides(arm, obstacles, *(a + s * (b - a)), clearance)


@pytest.mark.parametrize("w", [0.5, 0.7, 0.9])
@pytest.mark.parametrize("res_deg", [1.0, 0.5])
def test_paper_scene_plans_a_detour(w: float, res_deg: float) -> None:
    opts = PlannerOptions(resolution=math.radians(res_deg), weight=w)
    result = plan(PAPER_ARM, PAPER_OBSTACLES, PAPER_START, PAPER_GOAL, opts)
    assert result.status == "ok", result.message
    _assert_valid_path(PAPER_ARM, PAPER_OBSTACLES, result.path, PAPER_START, PAPER_GOAL)
    straight = math.hypot(PAPER_GOAL[0] - PAPER_START[0], PAPER_GOAL[1] - PAPER_START[1])
    assert result.length > straight  # the straight motion collides, so the path bends
    assert result.length == pytest.approx(np.sum(np.hypot(*np.diff(result.path, axis=0).T)))
    assert result.expanded > 0
    assert len(result.path) <= len(result.grid_path)


def test_free_straight_motion_is_returned_as_is() -> None:
    result = plan(PAPER_ARM, [], (0.1, 0.2), (-0.5, 1.0))
    assert result.ok and len(result.path) == 2 and result.expanded == 0


def test_clearance_keeps_the_path_farther_away() -> None:
    opts = PlannerOptions(clearance=0.01)
    result = plan(PAPER_ARM, PAPER_OBSTACLES, PAPER_START, PAPER_GOAL, opts)
    assert result.ok
    _assert_valid_path(PAPER_ARM, PAPER_OBSTACLES, result.path, PAPER_START, PAPER_GOAL, 0.01)


def test_start_and_goal_in_collision_are_refused() -> None:
    point = [PointObstacle((0.5, 0.0), 0.01)]  # on the forearm when the arm is stretched along +X
    start = plan(PAPER_ARM, point, (0.0, 0.0), (1.0, 1.0))
    assert start.status == "invalid_start" and "start collides" in start.message
    assert plan(PAPER_ARM, point, (1.0, 1.0), (0.0, 0.0)).status == "invalid_goal"
    with pytest.raises(StartInCollision):
        start.raise_for_status()


def test_wall_of_c_space_obstacles_gives_no_path() -> None:
    # A post right beside the shoulder blocks a band of theta1 for every theta2.
    post = [SegmentObstacle((0.0, -0.12), (0.0, -0.30), 0.01)]
    result = plan(PAPER_ARM, post, (math.radians(-60), 0.0), (math.radians(-120), 0.0))
    assert result.status == "no_path"
    assert len(result.path) == 0 and result.length == 0.0
    with pytest.raises(NoPath):
        result.raise_for_status()


def test_failure_gives_the_exception_of_each_status_with_its_message() -> None:
    point = [PointObstacle((0.5, 0.0), 0.01)]
    post = [SegmentObstacle((0.0, -0.12), (0.0, -0.30), 0.01)]
    cases = [(plan(PAPER_ARM, point, (0.0, 0.0), (1.0, 1.0)), StartInCollision),
             (plan(PAPER_ARM, point, (1.0, 1.0), (0.0, 0.0)), GoalInCollision),
             (plan(PAPER_ARM, post, (math.radians(-60), 0.0), (math.radians(-120), 0.0)),
              NoPath)]
    for result, kind in cases:
        failed = result.failure()
        assert type(failed) is kind and failed.status == result.status
        assert str(failed) == result.message
    assert plan(PAPER_ARM, [], (0.1, 0.2), (-0.5, 1.0)).failure() is None


@pytest.mark.parametrize(
    ("start", "goal", "match"),
    [
        ((math.radians(171), 0.0), (0.0, 0.0), "outside the joint limits"),
        ((0.0, 0.0), (0.0, -math.radians(175)), "outside the joint limits"),
        ((math.nan, 0.0), (0.0, 0.0), "finite"),
        ((0.0, math.inf), (0.0, 0.0), "finite"),
        ((0.0,), (0.0, 0.0), "two joint angles"),
    ],
)
def test_malformed_start_or_goal_raises(start, goal, match: str) -> None:
    with pytest.raises(InvalidInput, match=match):
        plan(PAPER_ARM, PAPER_OBSTACLES, start, goal)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"weight": 0.4},
        {"weight": 0.95},
        {"resolution": 0.0},
        {"clearance": -0.1},
        {"resolution": math.nan},
    ],
)
def test_bad_options_are_refused(kwargs) -> None:
    with pytest.raises(InvalidInput):
        PlannerOptions(**kwargs)


def test_bad_arm_is_refused() -> None:
    for args in [(0.0, 0.1, 0.3, 0.1), (0.3, -0.1, 0.3, 0.1), (0.3, 0.1, math.nan, 0.1)]:
        with pytest.raises(InvalidInput):
            PlanarArm(*args)
    with pytest.raises(InvalidInput, match="reversed"):
        PlanarArm(0.3, 0.1, 0.3, 0.1, limits=((1.0, -1.0), (-1.0, 1.0)))


def _gap(arm: PlanarArm, obstacles: list, q: tuple[float, float]) -> float:
    """The oracle's smallest distance minus radius over the obstacles [m] (inf without any)."""
    return min((min(arm_obstacle_distance(arm, ob, *q)) - ob.radius for ob in obstacles),
               default=math.inf)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_scenes_give_certified_paths_or_a_reason(data: st.DataObject) -> None:
    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm, max_size=4))
    lim = math.radians(170)
    start = (data.draw(st.floats(-lim, lim)), data.draw(st.floats(-lim, lim)))
    goal = (data.draw(st.floats(-lim, lim)), data.draw(st.floats(-lim, lim)))
    opts = PlannerOptions(resolution=math.radians(data.draw(st.sampled_from([2.0, 3.0]))))
    # Within a nanometre of contact, float rounding alone decides (the oracle and the planner
    # compute the same distance in different orders); hypothesis finds such ties (e.g. a point
    # 1e-38 m off a zero-width link), which say nothing about the planner.
    assume(all(abs(_gap(arm, obstacles, q)) > 1e-9 for q in (start, goal)))
    result = plan(arm, obstacles, start, goal, opts)
    if collides(arm, obstacles, *start):
        assert result.status == "invalid_start"
    elif collides(arm, obstacles, *goal):
        assert result.status == "invalid_goal"
    elif result.ok:
        _assert_valid_path(arm, obstacles, result.path, start, goal)
    else:
        assert result.status == "no_path" and result.message
