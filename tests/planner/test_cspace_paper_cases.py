"""Explicit checks of the paper's section III cases (points, segments perpendicular to X,
arbitrary points / segments by rotation, thickness) with closed-form expectations derived
independently from the geometry, plus oracle comparisons and regression examples.

Closed forms used (P an obstacle core, rho the total margin radius = link half-width +
obstacle radius + clearance, angles CCW):

* Upper arm vs a point at distance x from O (x > rho): colliding theta1 = theta_P +- alpha with
  alpha = asin(rho / x) when sqrt(x^2 - rho^2) <= l1 (contact on the flat side), else
  alpha = acos((x^2 + l1^2 - rho^2) / (2 x l1)) (contact on the end cap), empty if x > l1 + rho.
* Forearm vs a point at distance d from the elbow with h2 + r < d <= l2: colliding
  theta2 = beta +- asin((h2 + r) / d), beta = direction(P - E) - theta1.
  For l2 < d < sqrt(l2^2 + h2^2) (r = 0) only the far corners reach it: two arcs
  beta +- [acos(l2 / d), asin(h2 / d)].
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from interval_checks import (
    PI,
    canonical_form_problems,
    check_forearm,
    check_upper,
    circle_sets_close,
    drop_points,
    merge,
    shifted,
    tolerant_view,
    wrap,
)
from oracle import collides, elbow

from planner.arm import PlanarArm
from planner.cspace import colliding_theta2, forearm_intervals, upper_arm_intervals
from planner.obstacles import PointObstacle, SegmentObstacle

ARM = PlanarArm(l1=0.3, w1=0.04, l2=0.25, w2=0.04)  # h1 = h2 = 0.02, R2 = 0.25080
WIDE = PlanarArm(l1=0.3, w1=0.1, l2=0.25, w2=0.04)  # h1 = 0.05 != h2 = 0.02
THIN = PlanarArm(l1=0.3, w1=0.0, l2=0.25, w2=0.0)  # zero-thickness links
GRID = np.linspace(-PI, PI, 73)


def arc(centre: float, half: float) -> np.ndarray:
    """The closed arc centre +- half [rad] in split-at-pi interval form."""
    return shifted(np.array([[-half, half]]), centre)


def assert_intervals(got: np.ndarray, expected: np.ndarray, atol: float = 1e-9) -> None:
    """Same circular set (zero-length pieces ignored, ulp-level defects tolerated)."""
    got_v = tolerant_view(np.asarray(got, dtype=float))
    assert circle_sets_close(got_v, np.asarray(expected, dtype=float), atol), (
        f"got {np.asarray(got).tolist()}, expected {np.asarray(expected).tolist()}"
    )


def f1p(x: float, d: float, l1: float) -> float:
    """Paper eq. (1): theta1 at which the elbow is at distance d from P = (x, 0) [rad]."""
    return math.acos((l1**2 + x**2 - d**2) / (2 * l1 * x))


def elbow_angle(x: float, d: float, l1: float) -> float:
    """Angle at the elbow between E->O and E->P in triangle O, E, P [rad]."""
    return math.acos((l1**2 + d**2 - x**2) / (2 * l1 * d))


def upper_half_angle(x: float, rho: float, l1: float) -> float:
    """Half-width alpha of the upper-arm band for a point at distance x (see module doc)."""
    if math.sqrt(x * x - rho * rho) <= l1:
        return math.asin(rho / x)
    return math.acos((x * x + l1 * l1 - rho * rho) / (2 * x * l1))


def forearm_direction(arm: PlanarArm, p: tuple[float, float], theta1: float) -> float:
    """beta = direction of P - E relative to the upper arm (a theta2 value) [rad]."""
    ex, ey = elbow(arm, theta1)
    return wrap(math.atan2(p[1] - ey, p[0] - ex) - theta1)


# ============================================================ B. points on the +X axis


class TestPointFirstCase:
    """l1 + w1/2 <= x <= l1 + R2: only the forearm is obstructed (paper eqs 1-3)."""

    x = 0.4

    def test_upper_arm_never_blocked(self) -> None:
        assert len(drop_points(upper_arm_intervals(ARM, [PointObstacle((self.x, 0.0))]))) == 0

    @pytest.mark.parametrize("d", [0.12, 0.2, 0.25])
    @pytest.mark.parametrize("sign", [1.0, -1.0])
    def test_eqs_1_to_3(self, d: float, sign: float) -> None:
        """theta1 = +-f1P(x, d); theta2 in -+(pi - eps) +- asin(w2 / 2d) (eqs 2, 3)."""
        theta1 = sign * f1p(self.x, d, ARM.l1)
        eps = elbow_angle(self.x, d, ARM.l1)
        theta2_uc = -(PI - eps - math.asin(ARM.w2 / (2 * d)))  # eq. (2)
        theta2_lc = -(PI - eps + math.asin(ARM.w2 / (2 * d)))  # eq. (3)
        expected = np.array([[theta2_lc, theta2_uc]]) * sign
        expected = np.sort(expected, axis=1)
        obs = [PointObstacle((self.x, 0.0))]
        got = forearm_intervals(ARM, obs, theta1)
        assert_intervals(got, expected)
        check_forearm(got, ARM, obs, theta1, 0.0)
        assert np.array_equal(colliding_theta2(ARM, obs, theta1), got)

    def test_corner_only_reach_gives_two_arcs(self) -> None:
        """l2 < d < R2: the tip misses P, only the far corners sweep it (eqs 2-3 do not apply)."""
        d = 0.2505
        theta1 = f1p(self.x, d, ARM.l1)
        beta = forearm_direction(ARM, (self.x, 0.0), theta1)
        a_in, a_out = math.acos(ARM.l2 / d), math.asin(ARM.h2 / d)
        expected = merge(
            [
                tuple(r)
                for r in np.vstack(
                    [
                        arc(beta - (a_in + a_out) / 2, (a_out - a_in) / 2),
                        arc(beta + (a_in + a_out) / 2, (a_out - a_in) / 2),
                    ]
                )
            ]
        )
        obs = [PointObstacle((self.x, 0.0))]
        got = forearm_intervals(ARM, obs, theta1)
        assert_intervals(got, expected)
        check_forearm(got, ARM, obs, theta1, 0.0)

    @pytest.mark.parametrize("d", [0.26, 0.4, 0.69])
    def test_elbow_too_far_no_obstacle(self, d: float) -> None:
        """d in [R2, x + l1]: P is not a C-space obstacle of the forearm."""
        theta1 = f1p(self.x, d, ARM.l1)
        assert len(drop_points(forearm_intervals(ARM, [PointObstacle((self.x, 0.0))], theta1))) == 0

    def test_thickness_and_clearance_widen_by_asin(self) -> None:
        """Radius r and clearance c act as a wider forearm: half-angle asin((h2 + r + c) / d)."""
        d, r, c = 0.2, 0.01, 0.005
        theta1 = f1p(self.x, d, ARM.l1)
        beta = forearm_direction(ARM, (self.x, 0.0), theta1)
        expected = arc(beta, math.asin((ARM.h2 + r + c) / d))
        got = forearm_intervals(ARM, [PointObstacle((self.x, 0.0), radius=r)], theta1, c)
        assert_intervals(got, expected)
        same = forearm_intervals(ARM, [PointObstacle((self.x, 0.0), radius=r + c)], theta1)
        assert_intervals(same, expected)


class TestPointSecondCase:
    """x <= l1 + w1/2: a theta1 band blocks every theta2; outside it the forearm as before."""

    @pytest.mark.parametrize(
        ("x", "contact"),
        [(0.2, "side"), (0.302, "side, past l1"), (0.31, "cap"), (0.345, "cap")],
    )
    def test_upper_arm_band_closed_form(self, x: float, contact: str) -> None:
        alpha = upper_half_angle(x, WIDE.h1, WIDE.l1)
        obs = [PointObstacle((x, 0.0))]
        got = upper_arm_intervals(WIDE, obs)
        assert_intervals(got, np.array([[-alpha, alpha]]))
        check_upper(got, WIDE, obs, 0.0)

    def test_band_edge_between_l1_and_cap_uses_the_flat_side(self) -> None:
        """l1 < x < sqrt(l1^2 + h1^2): the end-cap formula (paper eq 17) would be wrong."""
        x = 0.302
        cap_formula = math.acos((x * x + WIDE.l1**2 - WIDE.h1**2) / (2 * x * WIDE.l1))
        side_formula = math.asin(WIDE.h1 / x)
        assert abs(cap_formula - side_formula) > 1e-4  # the two really differ here
        hi = np.asarray(upper_arm_intervals(WIDE, [PointObstacle((x, 0.0))]))[:, 1].max()
        assert hi == pytest.approx(side_formula, abs=1e-9)

    def test_beyond_upper_reach_but_radius_reaches(self) -> None:
        x = 0.36  # > l1 + h1 = 0.35
        assert len(drop_points(upper_arm_intervals(WIDE, [PointObstacle((x, 0.0))]))) == 0
        r = 0.02
        alpha = upper_half_angle(x, WIDE.h1 + r, WIDE.l1)
        got = upper_arm_intervals(WIDE, [PointObstacle((x, 0.0), radius=r)])
        assert_intervals(got, np.array([[-alpha, alpha]]))

    def test_full_theta2_inside_band_forearm_outside(self) -> None:
        x = 0.2
        obs = [PointObstacle((x, 0.0))]
        alpha = upper_half_angle(x, ARM.h1, ARM.l1)
        for theta1 in (0.0, 0.5 * alpha, -0.99 * alpha):
            assert np.asarray(colliding_theta2(ARM, obs, theta1)).tolist() == [[-PI, PI]]
        # Outside the band: d in [l1 - x, R2], forearm arcs as in the first case.
        for theta1 in (1.2 * alpha, 0.4, -1.0, 2.0):
            got = colliding_theta2(ARM, obs, theta1)
            assert np.array_equal(got, forearm_intervals(ARM, obs, theta1))
            ex, ey = elbow(ARM, theta1)
            d = math.hypot(x - ex, ey)
            if ARM.h2 < d <= ARM.l2:
                beta = forearm_direction(ARM, (x, 0.0), theta1)
                assert_intervals(got, arc(beta, math.asin(ARM.h2 / d)))
            check_forearm(got, ARM, obs, theta1, 0.0)

    def test_point_on_negative_x_axis_flips_signs(self) -> None:
        """Symmetry: P = (-x, 0) maps to the mirrored angles."""
        x, theta1 = 0.2, 0.9
        pos = forearm_intervals(ARM, [PointObstacle((x, 0.0))], theta1)
        neg = forearm_intervals(ARM, [PointObstacle((x, 0.0))], -theta1)
        assert_intervals(neg, merge([(-hi, -lo) for lo, hi in np.asarray(pos)]))


def test_point_beyond_reach_is_no_obstacle() -> None:
    for ang in np.linspace(-PI, PI, 13):
        p = (1.01 * ARM.reach * math.cos(ang), 1.01 * ARM.reach * math.sin(ang))
        obs = [PointObstacle(p)]
        assert len(upper_arm_intervals(ARM, obs)) == 0
        for theta1 in GRID:
            assert len(drop_points(forearm_intervals(ARM, obs, theta1))) == 0
    # The same point with a radius reaching inside O_max is an obstacle again.
    p = (ARM.reach + 0.01, 0.0)
    assert len(drop_points(forearm_intervals(ARM, [PointObstacle(p, radius=0.02)], 0.0))) == 1


def test_point_in_elbow_disk_blocks_all_theta2() -> None:
    theta1 = 0.7
    ex, ey = elbow(ARM, theta1)
    p = (ex + 0.015 * math.cos(2.0), ey + 0.015 * math.sin(2.0))  # |P - E| < h2 = 0.02
    assert np.asarray(forearm_intervals(ARM, [PointObstacle(p)], theta1)).tolist() == [[-PI, PI]]
    # Just outside the disk, a clearance of 0.006 brings it back inside.
    q = (ex + 0.025 * math.cos(2.0), ey + 0.025 * math.sin(2.0))
    assert np.asarray(forearm_intervals(ARM, [PointObstacle(q)], theta1, 0.006)).tolist() == [
        [-PI, PI]
    ]


def test_point_at_the_shoulder_blocks_every_theta1() -> None:
    assert np.asarray(upper_arm_intervals(ARM, [PointObstacle((0.0, 0.0))])).tolist() == [[-PI, PI]]


# ============================================================ eqs 4-6: arbitrary points


@pytest.mark.parametrize("x", [0.2, 0.4, 0.5])
@pytest.mark.parametrize("alpha", [0.3, 1.9, -2.6, PI / 2])
def test_polar_rotation_of_a_point(x: float, alpha: float) -> None:
    """Rotating P by alpha shifts the upper-arm set by alpha and keeps forearm(theta1 + alpha)."""
    base = [PointObstacle((x, 0.0), radius=0.01)]
    rot = [PointObstacle((x * math.cos(alpha), x * math.sin(alpha)), radius=0.01)]
    up0, up1 = upper_arm_intervals(ARM, base, 0.004), upper_arm_intervals(ARM, rot, 0.004)
    assert circle_sets_close(tolerant_view(up1), shifted(tolerant_view(up0), alpha))
    for theta1 in (0.0, 0.3, -0.8, 2.5):
        f0 = forearm_intervals(ARM, base, theta1, 0.004)
        f1 = forearm_intervals(ARM, rot, wrap(theta1 + alpha), 0.004)
        assert circle_sets_close(tolerant_view(f1), tolerant_view(f0), 1e-8), (theta1, f0, f1)


# ============================================================ C. segments perpendicular to X


def _vertical(x: float, y1: float, y2: float, radius: float = 0.0) -> SegmentObstacle:
    return SegmentObstacle((x, y1), (x, y2), radius=radius)


def test_segment_case1_outside_omax_is_empty() -> None:
    seg = _vertical(0.3, 0.5, 0.7)  # nearest point (0.3, 0.5): 0.583 > reach 0.5508
    assert math.hypot(0.3, 0.5) > ARM.reach
    assert len(upper_arm_intervals(ARM, [seg])) == 0
    for theta1 in GRID:
        assert len(drop_points(forearm_intervals(ARM, [seg], theta1))) == 0


def test_segment_case2_tangent_to_omax_like_its_point() -> None:
    """Touching O_max at P1 only: the mapping of P1 alone, i.e. measure zero."""
    seg = _vertical(ARM.reach, 0.0, 0.2)
    pt = PointObstacle((ARM.reach, 0.0))
    assert len(drop_points(upper_arm_intervals(ARM, [seg]))) == 0
    for theta1 in GRID:
        s = drop_points(forearm_intervals(ARM, [seg], theta1), 1e-6)
        p = drop_points(forearm_intervals(ARM, [pt], theta1), 1e-6)
        assert len(s) == 0 and len(p) == 0


class TestSegmentCase3:
    """P1 inside O_max, P2 outside: x = 0.45, y in [0.02, 0.6] (forearm only, Fig. 7a)."""

    seg = _vertical(0.45, 0.02, 0.6)

    def test_upper_arm_free(self) -> None:
        assert len(upper_arm_intervals(ARM, [self.seg])) == 0

    def test_theta1_max_eq_9(self) -> None:
        """Beyond theta1max = acos((x - R2) / l1) the forearm cannot reach the line."""
        t_max = math.acos((0.45 - ARM.forearm_reach) / ARM.l1)
        assert len(drop_points(forearm_intervals(ARM, [self.seg], t_max - 0.01))) == 1
        assert len(drop_points(forearm_intervals(ARM, [self.seg], t_max + 0.01))) == 0

    def test_tip_corner_contacts_eqs_7_8(self) -> None:
        """Far corners touch the line: theta2 = -theta1 +- (acos(d_rol / R2) + atan(w2 / 2 l2)).

        (The contact points lie well inside [y1, y2] here; this symmetric form is what the
        geometry gives, the paper's eq. 8 prints the arctan term with the opposite sign.)
        """
        theta1 = 0.8
        d_rol = 0.45 - ARM.l1 * math.cos(theta1)  # eq. (11)
        big_a = math.acos(d_rol / ARM.forearm_reach)
        delta = math.atan(ARM.w2 / (2 * ARM.l2))
        got = forearm_intervals(ARM, [self.seg], theta1)
        assert_intervals(got, np.array([[-theta1 - big_a - delta, -theta1 + big_a + delta]]))
        check_forearm(got, ARM, [self.seg], theta1, 0.0)

    @pytest.mark.parametrize("theta1", [-0.5, 0.0, 0.3, 0.6, 0.75, 1.2, 2.5])
    def test_against_oracle(self, theta1: float) -> None:
        check_forearm(forearm_intervals(ARM, [self.seg], theta1), ARM, [self.seg], theta1, 0.0)


class TestSegmentCase3Upper:
    """d_op1 < l1 + w1/2: the segment also obstructs the upper arm (Fig. 8, eqs 16-18)."""

    def test_box2_side_contact(self) -> None:
        """P1 = (0.2, 0.05), d_op1 < l1: lower end where the flat side touches P1."""
        x, y1 = 0.2, 0.05
        seg = _vertical(x, y1, 0.7)
        t_uc = math.acos((x - WIDE.h1) / WIDE.l1)  # cap touches the line x = 0.2 (eq. 16)
        d = math.hypot(x, y1)
        t_lc = math.atan2(y1, x) - math.asin(WIDE.h1 / d)  # flat side touches P1
        got = upper_arm_intervals(WIDE, [seg])
        assert_intervals(got, np.array([[t_lc, t_uc]]))
        check_upper(got, WIDE, [seg], 0.0)

    def test_box1_cap_contact_eq_17(self) -> None:
        """P1 = (0.3, 0.1), l1 <= d_op1 <= l1 + h1 with the end cap touching P1 (eq. 17)."""
        arm = ARM  # h1 = 0.02
        x, y1 = 0.3, 0.1
        seg = _vertical(x, y1, 0.5)
        d = math.hypot(x, y1)
        assert arm.l1 <= d <= arm.l1 + arm.h1
        t_lc = math.atan2(y1, x) - math.acos((arm.l1**2 + d**2 - arm.h1**2) / (2 * arm.l1 * d))
        t_uc = math.acos((x - arm.h1) / arm.l1)
        got = upper_arm_intervals(arm, [seg])
        assert_intervals(got, np.array([[t_lc, t_uc]]))
        check_upper(got, arm, [seg], 0.0)

    def test_band_blocks_all_theta2(self) -> None:
        seg = _vertical(0.2, 0.05, 0.7)
        iv = tolerant_view(upper_arm_intervals(WIDE, [seg]))
        mid = float(iv[:, 0].mean() + iv[:, 1].mean()) / 2
        assert np.asarray(colliding_theta2(WIDE, [seg], mid)).tolist() == [[-PI, PI]]
        assert all(collides(WIDE, [seg], mid, t2) for t2 in GRID)


class TestSegmentCase4:
    """Both ends inside O_max: x = 0.35, y in [0.05, 0.15]."""

    seg = _vertical(0.35, 0.05, 0.15)

    def test_upper_arm_free(self) -> None:
        assert math.hypot(0.35, 0.05) > ARM.l1 + ARM.h1
        assert len(upper_arm_intervals(ARM, [self.seg])) == 0

    @pytest.mark.parametrize("theta1", [PI, 2.0, -2.0, -PI])
    def test_line_out_of_forearm_reach_is_empty(self, theta1: float) -> None:
        assert abs(0.35 - ARM.l1 * math.cos(theta1)) >= ARM.forearm_reach  # d_rol >= R2
        assert len(forearm_intervals(ARM, [self.seg], theta1)) == 0

    @pytest.mark.parametrize("theta1", [-0.6, -0.2, 0.0, 0.2, 0.35, 0.5, 0.9, 1.3])
    def test_against_oracle(self, theta1: float) -> None:
        got = forearm_intervals(ARM, [self.seg], theta1)
        check_forearm(got, ARM, [self.seg], theta1, 0.0)


# ============================================================ arbitrary segments (rotation)


def _rotate(p: tuple[float, float], alpha: float) -> tuple[float, float]:
    c, s = math.cos(alpha), math.sin(alpha)
    return (c * p[0] - s * p[1], s * p[0] + c * p[1])


@pytest.mark.parametrize("alpha", [0.4, -1.3, 2.9, -PI + 0.05])
@pytest.mark.parametrize(
    "seg",
    [_vertical(0.45, 0.02, 0.6), _vertical(0.2, 0.05, 0.7, 0.01), _vertical(0.33, -0.05, 0.15)],
)
def test_rotating_the_scene_shifts_intervals(seg: SegmentObstacle, alpha: float) -> None:
    rot = SegmentObstacle(_rotate(seg.a, alpha), _rotate(seg.b, alpha), radius=seg.radius)
    up0, up1 = upper_arm_intervals(WIDE, [seg]), upper_arm_intervals(WIDE, [rot])
    assert circle_sets_close(tolerant_view(up1), shifted(tolerant_view(up0), alpha), 1e-8)
    for theta1 in (-1.0, 0.1, 0.7, 2.0):
        f0 = forearm_intervals(WIDE, [seg], theta1)
        f1 = forearm_intervals(WIDE, [rot], wrap(theta1 + alpha))
        assert circle_sets_close(tolerant_view(f1), tolerant_view(f0), 1e-8), (theta1, f0, f1)


# ============================================================ thickness and clearance


def test_segment_radius_closed_form_upper() -> None:
    """A radius r widens the upper-arm band as if h1 grew by r (side and cap)."""
    x, y1, r = 0.2, 0.05, 0.01
    seg = _vertical(x, y1, 0.7, radius=r)
    t_uc = math.acos((x - WIDE.h1 - r) / WIDE.l1)
    t_lc = math.atan2(y1, x) - math.asin((WIDE.h1 + r) / math.hypot(x, y1))
    assert_intervals(upper_arm_intervals(WIDE, [seg]), np.array([[t_lc, t_uc]]))


@pytest.mark.parametrize("theta1", [0.0, 0.5, 0.8, 1.5, -2.0])
def test_clearance_equals_extra_radius(theta1: float) -> None:
    obs_c = [_vertical(0.3, -0.1, 0.4, radius=0.01), PointObstacle((-0.2, 0.3), radius=0.02)]
    obs_r = [_vertical(0.3, -0.1, 0.4, radius=0.025), PointObstacle((-0.2, 0.3), radius=0.035)]
    c = 0.015
    assert circle_sets_close(
        tolerant_view(upper_arm_intervals(ARM, obs_c, c)),
        tolerant_view(upper_arm_intervals(ARM, obs_r)),
        1e-9,
    )
    f_c = forearm_intervals(ARM, obs_c, theta1, c)
    assert circle_sets_close(
        tolerant_view(f_c), tolerant_view(forearm_intervals(ARM, obs_r, theta1))
    )
    check_forearm(f_c, ARM, obs_c, theta1, c)
    check_upper(upper_arm_intervals(ARM, obs_c, c), ARM, obs_c, c)


# ============================================================ zero-thickness arm


def test_thin_arm_point_on_axis_closed_form() -> None:
    """w1 = w2 = 0, P = (x, 0), x <= l1, radius r: upper band |theta1| <= asin(r / x)."""
    x, r = 0.2, 0.01
    got = upper_arm_intervals(THIN, [PointObstacle((x, 0.0), radius=r)])
    assert_intervals(got, np.array([[-math.asin(r / x), math.asin(r / x)]]))


def test_thin_arm_zero_radius_is_measure_zero() -> None:
    """A bare point against a zero-width upper arm: only theta1 = 0 touches (may be omitted)."""
    got = np.asarray(upper_arm_intervals(THIN, [PointObstacle((0.2, 0.0))]), dtype=float)
    assert len(drop_points(got)) == 0
    for lo, hi in got:
        assert lo == pytest.approx(0.0, abs=1e-9) and hi == pytest.approx(0.0, abs=1e-9)
    # Beyond l1 the zero-width upper arm is never touched.
    assert len(upper_arm_intervals(THIN, [PointObstacle((0.31, 0.0))])) == 0


def test_thin_forearm_closed_form() -> None:
    """theta1 = pi/2, E = (0, l1): forearm half-angle asin(r / d) around the direction of P."""
    r, theta1 = 0.01, PI / 2
    p = (0.1, 0.15)
    d = math.hypot(p[0], p[1] - THIN.l1)
    assert d <= THIN.l2
    got = forearm_intervals(THIN, [PointObstacle(p, radius=r)], theta1)
    assert_intervals(got, arc(forearm_direction(THIN, p, theta1), math.asin(r / d)))
    check_forearm(got, THIN, [PointObstacle(p, radius=r)], theta1, 0.0)


@pytest.mark.parametrize("theta1", [-2.0, 0.0, 0.4, 1.0, PI])
def test_thin_arm_segment_against_oracle(theta1: float) -> None:
    obs = [SegmentObstacle((0.1, -0.2), (0.4, 0.3)), PointObstacle((-0.1, 0.05), radius=0.005)]
    check_forearm(forearm_intervals(THIN, obs, theta1, 0.002), THIN, obs, theta1, 0.002)
    check_upper(upper_arm_intervals(THIN, obs, 0.002), THIN, obs, 0.002)


# ============================================================ canonical-form regressions


def test_no_spurious_gap_at_the_arc_centre_forearm() -> None:
    """P at the forearm tip direction: one arc +-asin(h2 / d), not two touching halves."""
    arm = PlanarArm(l1=0.5, w1=0.0, l2=0.5, w2=0.0625)
    got = np.asarray(forearm_intervals(arm, [PointObstacle((1.0, 0.0))], 0.0), dtype=float)
    half = math.asin(arm.h2 / 0.5)
    assert not canonical_form_problems(got), got.tolist()
    assert got.shape == (1, 2) and np.allclose(got, [[-half, half]], atol=1e-12)


def test_no_spurious_gap_at_the_arc_centre_upper() -> None:
    arm = PlanarArm(l1=0.5, w1=0.0625, l2=0.5, w2=0.0)
    got = np.asarray(upper_arm_intervals(arm, [PointObstacle((0.5, 0.0))]), dtype=float)
    half = upper_half_angle(0.5, arm.h1, arm.l1)
    assert not canonical_form_problems(got), got.tolist()
    assert got.shape == (1, 2) and np.allclose(got, [[-half, half]], atol=1e-12)


def test_wrapping_arc_is_split_exactly_at_pi() -> None:
    """Forearm folded back onto the shoulder point: arc around theta2 = pi split at +-pi."""
    arm = PlanarArm(l1=0.34375, w1=0.0, l2=0.5, w2=0.03125)
    got = np.asarray(forearm_intervals(arm, [PointObstacle((0.0, 0.0))], 0.0), dtype=float)
    half = math.asin(arm.h2 / arm.l1)
    assert not canonical_form_problems(got), got.tolist()
    assert got.shape == (2, 2)
    assert got[0, 0] == -PI and got[1, 1] == PI
    assert np.allclose(got, [[-PI, -PI + half], [PI - half, PI]], atol=1e-12)


def test_colliding_theta2_just_below_zero_on_axis_point() -> None:
    """theta1 = -1e-17 is inside the upper-arm band |theta1| <= asin(rho / x): every theta2
    collides (oracle margin -0.039 m). A spurious gap at the band centre would lose it."""
    arm = PlanarArm(l1=0.5, w1=0.0, l2=0.5, w2=0.0)
    obs = [PointObstacle((0.3125, 0.0), radius=0.0390625)]
    assert all(collides(arm, obs, -1e-17, t2) for t2 in GRID)
    assert np.asarray(colliding_theta2(arm, obs, -1e-17)).tolist() == [[-PI, PI]]


def test_intervals_ignore_joint_limits() -> None:
    """The C-space mapping is over [-pi, pi] whatever the joint limits are (no clipping)."""
    tight = PlanarArm(l1=0.3, w1=0.04, l2=0.25, w2=0.04, limits=((-0.5, 0.5), (-1.0, 0.2)))
    obs = [PointObstacle((-0.2, 0.05), radius=0.01), _vertical(0.45, 0.02, 0.6)]
    assert np.array_equal(upper_arm_intervals(tight, obs), upper_arm_intervals(ARM, obs))
    for theta1 in (2.5, 0.8, -3.0):
        assert np.array_equal(
            forearm_intervals(tight, obs, theta1), forearm_intervals(ARM, obs, theta1)
        )
