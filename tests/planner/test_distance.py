"""Tests for distance.py: exact link distances against the independent oracle."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import arm_obstacle_distance

from planner.distance import link_distances
from planner.obstacles import PointObstacle, SegmentObstacle, obstacle_arrays
from tests.planner.scenes import arms

coord = st.floats(-0.9, 0.9)


@settings(max_examples=300, deadline=None)
@given(
    arm=arms(),
    a=st.tuples(coord, coord),
    b=st.tuples(coord, coord),
    point=st.booleans(),
    t1=st.floats(-math.pi, math.pi),
    t2=st.floats(-math.pi, math.pi),
)
def test_link_distances_match_oracle(arm, a, b, point, t1, t2) -> None:
    obstacle = PointObstacle(a) if point else SegmentObstacle(a, b)
    oa, ob, _ = obstacle_arrays([obstacle])
    upper, fore = link_distances(arm, oa, ob, np.array([[t1, t2]]))
    want_upper, want_fore = arm_obstacle_distance(arm, obstacle, t1, t2)
    # Both sides are exact where the distance is positive; inside, only the sign must agree.
    for got, want in ((upper[0, 0], want_upper), (fore[0, 0], want_fore)):
        if want > 1e-9:
            assert abs(got - want) < 1e-9
        else:
            assert got <= 1e-9


def test_segment_crossing_the_upper_arm_has_zero_distance() -> None:
    from planner import PlanarArm

    arm = PlanarArm(0.3, 0.02, 0.2, 0.02)
    crossing = SegmentObstacle((0.15, -0.2), (0.15, 0.2))
    oa, ob, _ = obstacle_arrays([crossing])
    upper, _ = link_distances(arm, oa, ob, np.array([[0.0, 1.0]]))
    assert upper[0, 0] <= 0.0


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_clearance_of_many_configurations_is_the_oracle_gap(data: st.DataObject) -> None:
    """clearance (both links in one pass, every obstacle, radii and margin) is the oracle's
    smallest distance minus radius minus margin, for a batch of configurations at once."""
    from planner.distance import clearance
    from tests.planner.scenes import obstacle_lists

    arm = data.draw(arms())
    obstacles = data.draw(obstacle_lists(arm, max_size=4))
    margin = data.draw(st.sampled_from([0.0, 0.01]))
    angle = st.floats(-math.pi, math.pi)
    qs = [(data.draw(angle), data.draw(angle)) for _ in range(5)]
    got = clearance(arm, *obstacle_arrays(obstacles), np.array(qs), margin)
    for k, q in enumerate(qs):
        want = min(min(arm_obstacle_distance(arm, ob, *q)) - ob.radius for ob in obstacles) - margin
        if want > 1e-9:
            assert abs(got[k] - want) < 1e-9
        else:
            assert got[k] <= 1e-9
