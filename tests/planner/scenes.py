"""Small fixed scenes and hypothesis strategies shared by the planner tests."""

from __future__ import annotations

import math

from hypothesis import strategies as st

from planner import PlanarArm, PointObstacle, SegmentObstacle

PAPER_ARM = PlanarArm(0.32, 0.07, 0.28, 0.06)
PAPER_OBSTACLES = (
    PointObstacle((0.35, 0.10)),
    SegmentObstacle((0.20, 0.30), (0.40, 0.10), 0.01),
)
PAPER_START = (0.0, 0.0)
PAPER_GOAL = (math.radians(-32.13), math.radians(130.18))


@st.composite
def arms(draw: st.DrawFn) -> PlanarArm:
    """Random plausible arms (metres) with +-170 deg limits."""
    l1 = draw(st.floats(0.15, 0.45))
    l2 = draw(st.floats(0.15, 0.45))
    w1 = draw(st.floats(0.0, 0.08))
    w2 = draw(st.floats(0.0, 0.08))
    return PlanarArm(l1, w1, l2, w2)


@st.composite
def obstacle_lists(draw: st.DrawFn, arm: PlanarArm, max_size: int = 3) -> list:
    """1..max_size random points and segments within 1.1x the arm's reach."""
    reach = 1.1 * arm.reach
    coord = st.floats(-reach, reach)
    radius = st.sampled_from([0.0, 0.005, 0.02])
    out = []
    for _ in range(draw(st.integers(1, max_size))):
        if draw(st.booleans()):
            out.append(PointObstacle((draw(coord), draw(coord)), draw(radius)))
        else:
            a = (draw(coord), draw(coord))
            b = (a[0] + draw(st.floats(-0.3, 0.3)), a[1] + draw(st.floats(-0.3, 0.3)))
            out.append(SegmentObstacle(a, b, draw(radius)))
    return out
