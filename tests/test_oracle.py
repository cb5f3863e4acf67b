"""Hand-checkable tests of the brute-force geometry oracle (tests/oracle.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import (
    Rectangle,
    arm_obstacle_distance,
    collides,
    crossing_robustness,
    forearm_margin,
    forearm_signed_distance,
    point_in_rectangle,
    point_rectangle_distance,
    point_segment_distance,
    rectangle_depth,
    segment_rectangle_distance,
    segment_rectangle_max_depth,
    segment_segment_distance,
    segments_intersect,
    signed_rectangle_distance,
    upper_arm_margin,
    upper_arm_signed_distance,
)
from scipy.spatial import cKDTree

from planner.arm import PlanarArm
from planner.obstacles import PointObstacle, SegmentObstacle

# ------------------------------------------------------------------ point-segment


@pytest.mark.parametrize(
    ("p", "expected"),
    [
        ((0.5, 2.0), 2.0),  # above the middle: perpendicular foot
        ((-3.0, 4.0), 5.0),  # beyond end a: distance to a (3-4-5)
        ((4.0, -4.0), 5.0),  # beyond end b=(1,0): (3, -4)
        ((0.25, 0.0), 0.0),  # on the segment
        ((1.0, 0.0), 0.0),  # at an end point
    ],
)
def test_point_segment_distance(p: tuple[float, float], expected: float) -> None:
    assert point_segment_distance(p, (0.0, 0.0), (1.0, 0.0)) == pytest.approx(expected)


def test_point_segment_distance_degenerate_segment() -> None:
    assert point_segment_distance((3.0, 4.0), (0.0, 0.0), (0.0, 0.0)) == pytest.approx(5.0)


# ------------------------------------------------------------------ segment-segment


def test_crossing_segments_intersect_with_zero_distance() -> None:
    assert segments_intersect((-1, -1), (1, 1), (-1, 1), (1, -1))
    assert segment_segment_distance((-1, -1), (1, 1), (-1, 1), (1, -1)) == 0.0


def test_t_junction_touching_counts_as_intersecting() -> None:
    assert segments_intersect((0, 0), (2, 0), (1, 0), (1, 5))
    assert segment_segment_distance((0, 0), (2, 0), (1, 0), (1, 5)) == 0.0


def test_parallel_segments_distance() -> None:
    assert segment_segment_distance((0, 0), (1, 0), (0, 0.3), (1, 0.3)) == pytest.approx(0.3)


def test_collinear_disjoint_and_overlapping() -> None:
    assert not segments_intersect((0, 0), (1, 0), (2, 0), (3, 0))
    assert segment_segment_distance((0, 0), (1, 0), (2, 0), (3, 0)) == pytest.approx(1.0)
    assert segments_intersect((0, 0), (2, 0), (1, 0), (3, 0))
    assert segment_segment_distance((0, 0), (2, 0), (1, 0), (3, 0)) == 0.0


def test_skew_segments_end_point_distance() -> None:
    # (0,0)-(1,0) and (2,1)-(2,3): closest pair (1,0)-(2,1), distance sqrt(2).
    assert segment_segment_distance((0, 0), (1, 0), (2, 1), (2, 3)) == pytest.approx(math.sqrt(2))
    # A segment that would cross if extended: (0.5,0.1)-(0.5,2) vs x-axis unit segment: 0.1.
    assert segment_segment_distance((0, 0), (1, 0), (0.5, 0.1), (0.5, 2)) == pytest.approx(0.1)


def test_zero_length_segments() -> None:
    assert segments_intersect((0.5, 0), (0.5, 0), (0, 0), (1, 0))
    assert not segments_intersect((0.5, 0.1), (0.5, 0.1), (0, 0), (1, 0))
    assert segment_segment_distance((0, 0), (0, 0), (3, 4), (3, 4)) == pytest.approx(5.0)


# ------------------------------------------------------------------ rectangles

# Axis-aligned: s along +X from (0,0), length 2, |y| <= 0.5.
BOX = Rectangle((0.0, 0.0), 0.0, 2.0, 0.5)
# The same box rotated by 90 deg: along +Y from the origin, |x| <= 0.5.
BOX_UP = Rectangle((0.0, 0.0), math.pi / 2, 2.0, 0.5)


def test_rectangle_corners() -> None:
    got = BOX.corners()
    expected = [(0, -0.5), (2, -0.5), (2, 0.5), (0, 0.5)]
    for g, e in zip(got, expected, strict=True):
        assert g == pytest.approx(e)


@pytest.mark.parametrize(
    ("p", "inside"),
    [
        ((1.0, 0.0), True),
        ((0.0, 0.5), True),
        ((2.0, -0.5), True),
        ((2.01, 0), False),
        ((1.0, 0.51), False),
        ((-0.01, 0.0), False),
    ],
)
def test_point_in_rectangle(p: tuple[float, float], inside: bool) -> None:
    assert point_in_rectangle(p, BOX) is inside


@pytest.mark.parametrize(
    ("p", "expected"),
    [
        ((1.0, 0.8), 0.3),  # above the top edge
        ((-0.4, 0.0), 0.4),  # left of the short edge at s = 0
        ((2.3, -0.9), 0.5),  # off the corner (2, -0.5): (0.3, 0.4) -> 0.5
        ((1.0, 0.2), 0.0),  # inside
    ],
)
def test_point_rectangle_distance(p: tuple[float, float], expected: float) -> None:
    assert point_rectangle_distance(p, BOX) == pytest.approx(expected)


def test_point_rectangle_distance_rotated() -> None:
    # BOX_UP covers |x| <= 0.5, 0 <= y <= 2. Point (0.8, 1) -> 0.3; (0.8, 2.4) -> corner 0.5.
    assert point_rectangle_distance((0.8, 1.0), BOX_UP) == pytest.approx(0.3)
    assert point_rectangle_distance((0.8, 2.4), BOX_UP) == pytest.approx(0.5)
    assert point_in_rectangle((-0.49, 0.1), BOX_UP)
    assert not point_in_rectangle((-0.51, 0.1), BOX_UP)


def test_segment_rectangle_distance_cases() -> None:
    # Passing straight through (no end point inside): 0.
    assert segment_rectangle_distance((1.0, -3.0), (1.0, 3.0), BOX) == 0.0
    # One end inside.
    assert segment_rectangle_distance((1.0, 0.0), (5.0, 5.0), BOX) == 0.0
    # Parallel above the box.
    assert segment_rectangle_distance((-1.0, 1.0), (3.0, 1.0), BOX) == pytest.approx(0.5)
    # Diagonal passing the corner (2, 0.5): line x + y = 3 -> distance 0.5 / sqrt(2).
    d = segment_rectangle_distance((3.0, 0.0), (0.0, 3.0), BOX)
    assert d == pytest.approx(0.5 / math.sqrt(2))
    # Entirely inside.
    assert segment_rectangle_distance((0.5, 0.1), (1.5, -0.1), BOX) == 0.0


def test_degenerate_zero_width_rectangle_is_a_segment() -> None:
    line = Rectangle((0.0, 0.0), 0.0, 2.0, 0.0)
    assert point_rectangle_distance((1.0, 0.3), line) == pytest.approx(0.3)
    assert segment_rectangle_distance((1.0, -1.0), (1.0, 1.0), line) == 0.0
    assert segment_rectangle_distance((3.0, -1.0), (3.0, 1.0), line) == pytest.approx(1.0)


def test_rectangle_depths() -> None:
    assert rectangle_depth((1.0, 0.0), BOX) == pytest.approx(0.5)
    assert rectangle_depth((0.1, 0.0), BOX) == pytest.approx(0.1)
    # A horizontal chord through the middle reaches depth 0.5 (the mid-line).
    assert segment_rectangle_max_depth((-1.0, 0.0), (3.0, 0.0), BOX) == pytest.approx(0.5)
    # A vertical chord at x = 0.2 reaches depth 0.2.
    assert segment_rectangle_max_depth((0.2, -2.0), (0.2, 2.0), BOX) == pytest.approx(0.2)
    assert signed_rectangle_distance((0.2, -2.0), (0.2, 2.0), BOX) == pytest.approx(-0.2)
    assert signed_rectangle_distance((1.0, 0.8), (1.0, 0.8), BOX) == pytest.approx(0.3)


# ------------------------------------------------------------------ the arm

ARM = PlanarArm(l1=0.3, w1=0.04, l2=0.25, w2=0.06)


def test_upper_arm_distance_side_and_cap() -> None:
    # theta1 = 0: spine (0,0)-(0.3,0), half-width 0.02.
    assert upper_arm_signed_distance(ARM, PointObstacle((0.15, 0.1)), 0.0) == pytest.approx(0.08)
    assert upper_arm_signed_distance(ARM, PointObstacle((0.4, 0.0)), 0.0) == pytest.approx(0.08)
    assert upper_arm_signed_distance(ARM, PointObstacle((-0.05, 0.0)), 0.0) == pytest.approx(0.03)
    # Inside: depth 0.02 - 0.005.
    assert upper_arm_signed_distance(ARM, PointObstacle((0.1, 0.005)), 0.0) == pytest.approx(-0.015)


def test_forearm_distance_rectangle_and_elbow_disk() -> None:
    # theta1 = 0, theta2 = 0: E = (0.3, 0), forearm along +X to x = 0.55, |y| <= 0.03.
    p_side = PointObstacle((0.4, 0.1))
    assert forearm_signed_distance(ARM, p_side, 0.0, 0.0) == pytest.approx(0.07)
    p_tip = PointObstacle((0.6, 0.0))
    assert forearm_signed_distance(ARM, p_tip, 0.0, 0.0) == pytest.approx(0.05)
    # Behind the elbow: only the elbow disk (radius 0.03) matters: (0.2, 0) -> 0.07.
    p_back = PointObstacle((0.2, 0.0))
    assert forearm_signed_distance(ARM, p_back, 0.0, 0.0) == pytest.approx(0.07)
    # Diagonally behind: (0.3 - 0.04, 0.03) -> |(-0.04, 0.03)| - 0.03 = 0.02 (disk, not corner).
    p_diag = PointObstacle((0.26, 0.03))
    assert forearm_signed_distance(ARM, p_diag, 0.0, 0.0) == pytest.approx(0.02)
    # Far corner (0.55, 0.03): point (0.58, 0.07) -> (0.03, 0.04) -> 0.05.
    assert forearm_signed_distance(ARM, PointObstacle((0.58, 0.07)), 0.0, 0.0) == pytest.approx(
        0.05
    )


def test_forearm_distance_rotated() -> None:
    # theta1 = pi/2: E = (0, 0.3); theta2 = -pi/2 -> forearm along +X: y in [0.27, 0.33].
    p = PointObstacle((0.1, 0.4))
    assert forearm_signed_distance(ARM, p, math.pi / 2, -math.pi / 2) == pytest.approx(0.07)


def test_segment_obstacle_distances() -> None:
    # Vertical segment x = 0.15, y in [0.05, 0.2] vs upper arm at theta1 = 0: gap 0.05 - 0.02.
    seg = SegmentObstacle((0.15, 0.05), (0.15, 0.2))
    up, _ = arm_obstacle_distance(ARM, seg, 0.0, 0.0)
    assert up == pytest.approx(0.03)
    # A segment crossing the forearm: distance 0. Depth 0.03 (half width); the centre line is
    # crossed 0.1 from the tip, robustness 0.05: the signed value is the larger, -0.05.
    cross = SegmentObstacle((0.45, -1.0), (0.45, 1.0))
    _, fore = arm_obstacle_distance(ARM, cross, 0.0, 0.0)
    assert fore == 0.0
    assert forearm_signed_distance(ARM, cross, 0.0, 0.0) == pytest.approx(-0.05)


def test_collides_threshold_radius_and_clearance() -> None:
    p = PointObstacle((0.4, 0.1), radius=0.05)  # forearm gap 0.07
    assert not collides(ARM, [p], 0.0, 0.0, clearance=0.0)
    assert not collides(ARM, [p], 0.0, 0.0, clearance=0.019)
    assert collides(ARM, [p], 0.0, 0.0, clearance=0.021)
    assert forearm_margin(ARM, [p], 0.0, 0.0, clearance=0.01) == pytest.approx(0.01)
    # Exactly touching counts as a collision (closed sets).
    touching = PointObstacle((0.4, 0.03))
    assert collides(ARM, [touching], 0.0, 0.0)


def test_upper_arm_collision_blocks_every_theta2() -> None:
    p = PointObstacle((0.15, 0.01))
    for theta2 in (-3.0, -1.0, 0.0, 2.0, math.pi):
        assert collides(ARM, [p], 0.0, theta2)
    assert upper_arm_margin(ARM, [p], 0.0) == pytest.approx(-0.01)


def test_empty_obstacle_list() -> None:
    assert not collides(ARM, [], 0.0, 0.0)
    assert upper_arm_margin(ARM, [], 0.0) == math.inf


# ------------------------------------------------------------------ dense-sampling cross-check

_coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
_point = st.tuples(_coord, _coord)


def _sampled_rect(rect: Rectangle, n: int = 120) -> np.ndarray:
    """Grid of points filling the rectangle, boundary included, (n*n, 2) [m]."""
    s = np.linspace(0.0, rect.length, n)
    t = np.linspace(-rect.half_width, rect.half_width, n)
    ss, tt = np.meshgrid(s, t)
    u, nn = np.array(rect.u), np.array(rect.n)
    return np.array(rect.origin) + ss.reshape(-1, 1) * u + tt.reshape(-1, 1) * nn


def _sampled_segment(a: tuple[float, float], b: tuple[float, float], n: int = 400) -> np.ndarray:
    lam = np.linspace(0.0, 1.0, n).reshape(-1, 1)
    return np.array(a) * (1.0 - lam) + np.array(b) * lam


@settings(max_examples=60, deadline=None)
@given(
    a=_point,
    b=_point,
    origin=_point,
    angle=st.floats(-math.pi, math.pi),
    length=st.floats(0.05, 1.0),
    half_width=st.floats(0.0, 0.3),
)
def test_segment_rectangle_distance_matches_dense_sampling(
    a: tuple[float, float],
    b: tuple[float, float],
    origin: tuple[float, float],
    angle: float,
    length: float,
    half_width: float,
) -> None:
    """The exact distance is a lower bound of, and close to, the sampled point-pair distance."""
    rect = Rectangle(origin, angle, length, half_width)
    seg_pts = _sampled_segment(a, b)
    rect_pts = _sampled_rect(rect)
    sampled = float(cKDTree(rect_pts).query(seg_pts)[0].min())
    exact = segment_rectangle_distance(a, b, rect)
    seg_step = math.dist(a, b) / 399
    rect_step = math.hypot(length, 2 * half_width) / 119
    assert exact <= sampled + 1e-12
    assert sampled - exact <= seg_step + rect_step + 1e-12


@settings(max_examples=60, deadline=None)
@given(a=_point, b=_point, c=_point, d=_point)
def test_segment_segment_distance_matches_dense_sampling(
    a: tuple[float, float], b: tuple[float, float], c: tuple[float, float], d: tuple[float, float]
) -> None:
    """Exact segment distance vs all pairs of 400 samples on each segment."""
    p, q = _sampled_segment(a, b), _sampled_segment(c, d)
    sampled = float(np.sqrt(((p[:, None, :] - q[None, :, :]) ** 2).sum(axis=2)).min())
    exact = segment_segment_distance(a, b, c, d)
    step = (math.dist(a, b) + math.dist(c, d)) / 399
    assert exact <= sampled + 1e-12
    assert sampled - exact <= step + 1e-12


@settings(max_examples=40, deadline=None)
@given(
    a=_point,
    b=_point,
    angle=st.floats(-math.pi, math.pi),
    half_width=st.floats(0.0, 0.4),
)
def test_segment_rectangle_max_depth_matches_dense_sampling(
    a: tuple[float, float], b: tuple[float, float], angle: float, half_width: float
) -> None:
    """The enumerated maximum depth equals the maximum over 2001 segment samples (to a step)."""
    rect = Rectangle((-0.5, 0.1), angle, 1.0, half_width)
    pts = _sampled_segment(a, b, 2001)
    sampled = max(rectangle_depth((float(x), float(y)), rect) for x, y in pts)
    exact = segment_rectangle_max_depth(a, b, rect)
    assert exact >= sampled - 1e-12
    assert exact - sampled <= math.dist(a, b) / 2000 + 1e-12


def test_crossing_robustness() -> None:
    # X crossing at the middle: each end point is sqrt(2) from the other segment -> half of it.
    assert crossing_robustness((-1, -1), (1, 1), (-1, 1), (1, -1)) == pytest.approx(
        math.sqrt(2) / 2
    )
    # T-junction (end point on the other segment): not a proper crossing.
    assert crossing_robustness((0, 0), (2, 0), (1, 0), (1, 5)) == 0.0
    # Crossing near the end (2, 0), whose distance to the other segment is 0.2 / sqrt(4.04).
    got = crossing_robustness((0, 0), (2, 0), (1.8, -1), (2.0, 1))
    assert got == pytest.approx(0.5 * 0.2 / math.sqrt(4.04))
    assert crossing_robustness((0, 0), (1, 0), (2, -1), (2, 1)) == 0.0  # disjoint


def test_zero_width_links_get_a_penetration_measure() -> None:
    thin = PlanarArm(l1=0.3, w1=0.0, l2=0.25, w2=0.0)
    seg = SegmentObstacle((0.15, -0.1), (0.15, 0.1))  # crosses the upper arm at its middle
    assert upper_arm_signed_distance(thin, seg, 0.0) == pytest.approx(-0.05)
    cross = SegmentObstacle((0.4, -0.1), (0.4, 0.2))  # crosses the forearm 0.1 from E
    assert forearm_signed_distance(thin, cross, 0.0, 0.0) == pytest.approx(-0.05)
    touching = SegmentObstacle((0.55, 0.0), (0.55, 0.2))  # T-junction at the tip
    assert forearm_signed_distance(thin, touching, 0.0, 0.0) == 0.0
