"""Property tests: the analytic C-space intervals (planner.cspace) agree with the brute-force
workspace oracle (tests/oracle.py) on random arms, obstacles, radii, clearances and angles.

Every check samples 721 uniform angles, each interval end point +- 1e-6 rad, each interval mid
point and the refined local minima of the oracle margin (to catch missed narrow arcs), and
requires ``angle in intervals  <=>  oracle margin <= 0`` except where |margin| < 1e-7 m
(tangency), and that every end point not at +-pi is critical (|margin| < 1e-6 m). Rounding-level
defects of the returned arrays (ulp gaps, pi - 1 ulp, reversed tangency points) are repaired
before that comparison and reported separately by test_intervals_are_canonical.

Set ORACLE_EXAMPLES_SCALE=N to multiply every max_examples for a longer bug hunt.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from interval_checks import (
    AMBIGUOUS_M,
    PI,
    TOLERANT_SLACK,
    canonical_form_problems,
    check_forearm,
    check_upper,
    validate_intervals,
)
from oracle import Obstacle, elbow, upper_arm_margin

from planner.arm import PlanarArm
from planner.cspace import colliding_theta2, forearm_intervals, upper_arm_intervals
from planner.obstacles import PointObstacle, SegmentObstacle

SETTINGS = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
# Multiply every max_examples, e.g. ORACLE_EXAMPLES_SCALE=20 for a long bug hunt.
SCALE = max(1, int(os.environ.get("ORACLE_EXAMPLES_SCALE", "1")))

# ------------------------------------------------------------------ strategies


def _maybe_zero(hi: float) -> st.SearchStrategy[float]:
    return st.one_of(st.just(0.0), st.floats(0.0, hi))


@st.composite
def arms(draw: st.DrawFn, thin: bool = False) -> PlanarArm:
    """l1, l2 in [0.1, 0.5] m; w1, w2 in [0, 0.1] m (often exactly 0; always 0 when thin)."""
    return PlanarArm(
        l1=draw(st.floats(0.1, 0.5)),
        w1=0.0 if thin else draw(_maybe_zero(0.1)),
        l2=draw(st.floats(0.1, 0.5)),
        w2=0.0 if thin else draw(_maybe_zero(0.1)),
    )


def _polar(r: float, ang: float, centre: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
    return (centre[0] + r * math.cos(ang), centre[1] + r * math.sin(ang))


@st.composite
def points(draw: st.DrawFn, arm: PlanarArm, theta1: float) -> tuple[float, float]:
    """A point placed where the geometry is interesting for this arm and this theta1 [m]."""
    ang = draw(st.floats(-PI, PI))
    kind = draw(st.sampled_from(["anywhere", "shoulder", "elbow", "upper", "fore", "beyond"]))
    e = elbow(arm, theta1)
    if kind == "anywhere":
        return _polar(draw(st.floats(0.0, 1.2 * arm.reach)), ang)
    if kind == "shoulder":
        return _polar(draw(st.floats(0.0, 0.03)), ang)
    if kind == "beyond":
        return _polar(draw(st.floats(arm.reach, 1.2 * arm.reach)), ang)
    if kind == "elbow":
        # Near the circles that matter around the elbow: h2, l2 and the forearm reach.
        base = draw(st.sampled_from([arm.h2, arm.l2, arm.forearm_reach, arm.l1]))
        rho = max(0.0, base + draw(st.floats(-0.03, 0.03)))
        return _polar(rho, ang, e)
    if kind == "upper":
        # Near the upper-arm boundary (side or end cap) at theta1.
        s = draw(st.floats(-0.05, arm.l1 + 0.05))
        t = draw(st.floats(-arm.h1 - 0.05, arm.h1 + 0.05))
        c, sn = math.cos(theta1), math.sin(theta1)
        return (s * c - t * sn, s * sn + t * c)
    # "fore": near / on the forearm at a random theta2.
    phi = theta1 + draw(st.floats(-PI, PI))
    s = draw(st.floats(-arm.h2 - 0.05, arm.l2 + 0.05))
    t = draw(st.floats(-arm.h2 - 0.05, arm.h2 + 0.05))
    c, sn = math.cos(phi), math.sin(phi)
    return (e[0] + s * c - t * sn, e[1] + s * sn + t * c)


@st.composite
def obstacles(draw: st.DrawFn, arm: PlanarArm, theta1: float, kind: str) -> Obstacle:
    """A point or segment obstacle (kind "point", "segment" or "any") with radius in [0, 0.05]."""
    if kind == "any":
        kind = draw(st.sampled_from(["point", "segment"]))
    radius = draw(_maybe_zero(0.05))
    p = draw(points(arm, theta1))
    if kind == "point":
        return PointObstacle(p, radius=radius)
    if draw(st.booleans()):
        q = draw(points(arm, theta1))  # two independently placed end points
    else:  # a segment through p (crossing the arm when p is on it)
        half = draw(st.floats(0.0, 0.3))
        ang = draw(st.floats(-PI, PI))
        dx, dy = half * math.cos(ang), half * math.sin(ang)
        p, q = (p[0] - dx, p[1] - dy), (p[0] + dx, p[1] + dy)
    return SegmentObstacle(p, q, radius=radius)


@st.composite
def scenes(
    draw: st.DrawFn, kind: str, max_obstacles: int = 1, thin: bool = False
) -> tuple[PlanarArm, list[Obstacle], float, float]:
    """(arm, obstacles, theta1 [rad], clearance [m]); thin: zero widths, radii and clearance."""
    arm = draw(arms(thin))
    theta1 = draw(st.floats(-PI, PI))
    count = draw(st.integers(1, max_obstacles))
    obs = [draw(obstacles(arm, theta1, kind)) for _ in range(count)]
    if thin:
        obs = [SegmentObstacle(o.a, o.b) for o in obs]
        return arm, obs, theta1, 0.0
    clearance = draw(_maybe_zero(0.03))
    return arm, obs, theta1, clearance


# ------------------------------------------------------------------ forearm over theta2


@pytest.mark.slow  # heavy: the fast loop skips it
@settings(max_examples=150 * SCALE, **SETTINGS)
@given(scenes("point"))
def test_forearm_intervals_point_obstacles(scene: tuple) -> None:
    arm, obs, theta1, clearance = scene
    check_forearm(forearm_intervals(arm, obs, theta1, clearance), arm, obs, theta1, clearance)


@pytest.mark.slow  # heavy: the fast loop skips it
@settings(max_examples=150 * SCALE, **SETTINGS)
@given(scenes("segment"))
def test_forearm_intervals_segment_obstacles(scene: tuple) -> None:
    arm, obs, theta1, clearance = scene
    check_forearm(forearm_intervals(arm, obs, theta1, clearance), arm, obs, theta1, clearance)


@settings(max_examples=50 * SCALE, **SETTINGS)
@given(scenes("any", max_obstacles=3))
def test_forearm_intervals_several_obstacles(scene: tuple) -> None:
    arm, obs, theta1, clearance = scene
    check_forearm(forearm_intervals(arm, obs, theta1, clearance), arm, obs, theta1, clearance)


@settings(max_examples=60 * SCALE, **SETTINGS)
@given(scenes("segment", max_obstacles=2, thin=True))
def test_forearm_intervals_zero_width_arm_bare_segments(scene: tuple) -> None:
    """w1 = w2 = 0, radius = clearance = 0: collisions are segment crossings only."""
    arm, obs, theta1, clearance = scene
    check_forearm(forearm_intervals(arm, obs, theta1, clearance), arm, obs, theta1, clearance)


# ------------------------------------------------------------------ upper arm over theta1


@settings(max_examples=120 * SCALE, **SETTINGS)
@given(scenes("point"))
def test_upper_arm_intervals_point_obstacles(scene: tuple) -> None:
    arm, obs, _, clearance = scene
    check_upper(upper_arm_intervals(arm, obs, clearance), arm, obs, clearance)


@settings(max_examples=120 * SCALE, **SETTINGS)
@given(scenes("segment"))
def test_upper_arm_intervals_segment_obstacles(scene: tuple) -> None:
    arm, obs, _, clearance = scene
    check_upper(upper_arm_intervals(arm, obs, clearance), arm, obs, clearance)


@settings(max_examples=40 * SCALE, **SETTINGS)
@given(scenes("any", max_obstacles=3))
def test_upper_arm_intervals_several_obstacles(scene: tuple) -> None:
    arm, obs, _, clearance = scene
    check_upper(upper_arm_intervals(arm, obs, clearance), arm, obs, clearance)


@settings(max_examples=60 * SCALE, **SETTINGS)
@given(scenes("segment", max_obstacles=2, thin=True))
def test_upper_arm_intervals_zero_width_arm_bare_segments(scene: tuple) -> None:
    arm, obs, _, clearance = scene
    check_upper(upper_arm_intervals(arm, obs, clearance), arm, obs, clearance)


# ------------------------------------------------------------------ combined theta2 set


@settings(max_examples=150 * SCALE, **SETTINGS)
@given(scenes("any", max_obstacles=2))
def test_colliding_theta2_is_full_or_forearm(scene: tuple) -> None:
    """Full circle when the oracle says the upper arm collides, else the forearm intervals."""
    arm, obs, theta1, clearance = scene
    got = np.asarray(colliding_theta2(arm, obs, theta1, clearance), dtype=float)
    validate_intervals(got, slack=TOLERANT_SLACK)
    m = upper_arm_margin(arm, obs, theta1, clearance)
    if abs(m) < AMBIGUOUS_M:
        return
    if m <= 0.0:
        assert got.tolist() == [[-PI, PI]], f"upper arm collides (margin {m:.3e} m) but got {got}"
    else:
        fore = np.asarray(forearm_intervals(arm, obs, theta1, clearance), dtype=float)
        assert np.array_equal(got, fore), f"upper arm free (margin {m:.3e}) but {got} != {fore}"


# ------------------------------------------------------------------ canonical form (no oracle)


@settings(max_examples=300 * SCALE, **SETTINGS)
@given(scenes("any", max_obstacles=3))
def test_intervals_are_canonical(scene: tuple) -> None:
    """Merged unions (no ulp-wide gaps between intervals) and wrap splits exactly at +-pi."""
    arm, obs, theta1, clearance = scene
    for name, iv in (
        ("upper_arm_intervals", upper_arm_intervals(arm, obs, clearance)),
        ("forearm_intervals", forearm_intervals(arm, obs, theta1, clearance)),
    ):
        iv = np.asarray(iv, dtype=float)
        validate_intervals(iv, slack=TOLERANT_SLACK)
        problems = canonical_form_problems(iv)
        assert not problems, f"{name}: {problems}; intervals={iv.tolist()}"
