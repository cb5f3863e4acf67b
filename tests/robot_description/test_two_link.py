"""The shared two-link core and angle-fitting rule (two_link), and the wrist decomposition."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_description.kinematics import IKFailure, rpy_matrix, solve_ik
from robot_description.parameters import JointLimits, load_parameters
from robot_description.position_ik import solve_tool_position, tool_position
from robot_description.presets import preset_state
from robot_description.two_link import (
    LIMIT_TOL,
    ReachFailure,
    fit_angle,
    fit_joint,
    limit_message,
    principal_angle,
    solve_two_link,
)
from robot_description.wrist import SINGULAR_COS, split_singular, wrist_solutions

PARAMS = load_parameters()
TWO_PI = 2.0 * math.pi
angles = st.floats(-20.0, 20.0, allow_nan=False)
limits = st.tuples(st.floats(-2 * TWO_PI, 2 * TWO_PI), st.floats(0.0, 2.5 * TWO_PI)).map(
    lambda t: (t[0], t[0] + t[1]))


def _rev(name: str, lo_deg: float, hi_deg: float) -> JointLimits:
    return JointLimits(name, "revolute", False, math.radians(lo_deg), math.radians(hi_deg),
                       1.0, 1.0, 1.0)


@settings(max_examples=300, deadline=None)
@given(q=angles)
def test_principal_angle_is_the_same_turn_in_the_half_open_interval(q: float) -> None:
    p = principal_angle(q)
    assert -math.pi < p <= math.pi
    assert abs(math.remainder(p - q, TWO_PI)) < 1e-12


@settings(max_examples=300, deadline=None)
@given(q=angles, lim=limits)
def test_fit_angle_takes_the_turn_nearest_zero_inside_the_limits(
        q: float, lim: tuple[float, float]) -> None:
    lo, hi = lim
    # Oracle: every turn of q, brute force.
    turns = [q + k * TWO_PI for k in range(-12, 13)]
    inside = [t for t in turns if lo - LIMIT_TOL <= t <= hi + LIMIT_TOL]
    got = fit_angle(q, lo, hi)
    if not inside:
        # Round-off of the turns may put one a few ulps either side of the tolerance band.
        assert got is None or min(abs(got - lo), abs(got - hi)) <= LIMIT_TOL + 1e-12
        return
    assert got is not None
    assert lo - LIMIT_TOL - 1e-12 <= got <= hi + LIMIT_TOL + 1e-12
    assert abs(math.remainder(got - q, TWO_PI)) < 1e-12
    assert abs(got) <= min(abs(t) for t in inside) + 1e-12


def test_fit_angle_ties_and_the_principal_preference() -> None:
    assert fit_angle(math.pi, -math.pi, math.pi) == math.pi
    assert fit_angle(-math.pi, -math.pi, math.pi) == math.pi
    assert fit_angle(-math.pi, -math.pi, 0.5) == -math.pi
    assert fit_angle(3.0, -1.0, 7.0) == pytest.approx(3.0)  # not 3 - 2 pi: outside
    assert fit_angle(5.0, -7.0, 7.0) == pytest.approx(5.0 - TWO_PI)  # nearer 0
    assert fit_angle(math.radians(175), math.radians(-170), math.radians(170)) is None


def test_joint_limit_failure_names_joint_value_and_limits_in_degrees() -> None:
    j2 = _rev("middle_j2_shoulder", -170.0, 170.0)
    # No turn of -185 deg fits [-170, 170]: the failure reports the principal value, 175 deg.
    value, msg = fit_joint(j2, math.radians(-185.0))
    assert value == pytest.approx(math.radians(175.0))
    assert msg == "middle_j2_shoulder = 175 deg outside its limits [-170, 170] deg"
    assert limit_message(PARAMS.arm("left").joint("j1_lift"), 0.31) == (
        "left_j1_lift = 0.31 m outside its limits [0, 0.3] m")
    assert fit_joint(j2, math.radians(-190.0)) == (pytest.approx(math.radians(170.0)), None)
    lift = PARAMS.arm("middle").joint("j1_lift")
    assert fit_joint(lift, 0.3 + 0.5 * LIMIT_TOL) == (0.3 + 0.5 * LIMIT_TOL, None)
    assert fit_joint(lift, -0.01)[1] == "middle_j1_lift = -0.01 m outside its limits [0, 0.3] m"


@settings(max_examples=300, deadline=None)
@given(l1=st.floats(0.05, 1.0), l2=st.floats(0.0, 1.0), t1=st.floats(-math.pi, math.pi),
       t2=st.floats(-math.pi, math.pi), offset=st.floats(-1.0, 1.0))
def test_two_link_solution_reaches_the_tip_on_both_branches(
        l1: float, l2: float, t1: float, t2: float, offset: float) -> None:
    b = t2 + offset
    tip = np.array([l1 * math.cos(t1) + l2 * math.cos(t1 + b),
                    l1 * math.sin(t1) + l2 * math.sin(t1 + b)])
    sol = solve_two_link(l1, l2, float(tip[0]), float(tip[1]), offset)
    assert not isinstance(sol, ReachFailure)
    for s, sign in zip(sol, (1.0, -1.0), strict=True):
        beta = s.elbow + offset
        assert sign * beta >= 0.0
        got = (l1 * math.cos(s.shoulder) + l2 * math.cos(s.shoulder + beta),
               l1 * math.sin(s.shoulder) + l2 * math.sin(s.shoulder + beta))
        np.testing.assert_allclose(got, tip, atol=1e-9)


def test_two_link_reach_failures() -> None:
    far = solve_two_link(0.32, 0.25, 0.58, 0.0)
    assert far == ReachFailure("out_of_reach", pytest.approx(0.58), pytest.approx(0.57))
    near = solve_two_link(0.32, 0.25, 0.03, 0.02)
    assert isinstance(near, ReachFailure) and near.kind == "too_close"
    assert near.bound == pytest.approx(0.07)
    rim = solve_two_link(0.32, 0.25, 0.57, 0.0)
    assert not isinstance(rim, ReachFailure)
    # On the rim both branches are the stretched arm (acos near 1: sqrt(eps)-conditioned).
    assert (rim[0].shoulder, rim[0].elbow) == pytest.approx((rim[1].shoulder, rim[1].elbow),
                                                            abs=1e-7)


def test_both_solvers_report_a_joint_limit_the_same_way() -> None:
    """The pose and the position solver fail J2 behind the shoulder with the same rule."""
    arm = "middle"
    state = preset_state(PARAMS, "paper_v_a")
    # Tool pointing straight down (J5 = 90 deg): the tool point is on the J4 axis, so both
    # solvers see the same two-link problem (the position solver's offset phi is 0).
    # Source elbow_down at J2 = -150 deg: its elbow_up twin needs J2 = -180 deg.
    state[f"{arm}_j2_shoulder"], state[f"{arm}_j3_elbow"] = math.radians(-150.0), -0.6
    p = tool_position(PARAMS, arm, state)
    pos = solve_tool_position(PARAMS, arm, p, state)
    T = np.eye(4)
    T[:3, :3] = rpy_matrix((0.0, math.pi / 2, 0.0))
    T[:3, 3] = p
    pose = solve_ik(PARAMS, arm, T, {"passive_slide": 0.0})
    for ik in (pos, pose):
        up = ik.elbow_up
        assert isinstance(up, IKFailure) and up.joint == f"{arm}_j2_shoulder"
        assert up.message.endswith("deg outside its limits [-170, 170] deg")
        assert up.value == pytest.approx(math.pi, abs=0.1)
        assert ik.elbow_down["j2_shoulder"] == pytest.approx(math.radians(-150.0))
    assert pos.elbow_up.message == pose.elbow_up.message  # type: ignore[union-attr]


@settings(max_examples=300, deadline=None)
@given(psi=angles, b=st.floats(-math.pi / 2, math.pi / 2), c=angles)
def test_wrist_solutions_reproduce_the_rotation(psi: float, b: float, c: float) -> None:
    R = rpy_matrix((c, b, psi))  # Rz(psi) Ry(b) Rx(c)
    ws = wrist_solutions(R)
    assert ws.singular == (abs(math.cos(b)) <= SINGULAR_COS or ws.singular)
    for w in ws.variants:
        np.testing.assert_allclose(rpy_matrix((w.roll, w.pitch, w.yaw)), R, atol=1e-12)
        assert (math.cos(w.pitch) >= -1e-12) == (w.variant == "no_flip")
    if not ws.singular:
        assert [w.variant for w in ws.variants] == ["no_flip", "flip"]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_singular_wrist_keeps_only_the_coupled_angle(sign: float) -> None:
    R = rpy_matrix((0.2, sign * math.pi / 2, 0.5))
    ws = wrist_solutions(R)
    assert ws.singular and ws.sign == sign and len(ws.variants) == 1
    assert ws.coupled == pytest.approx(0.5 - sign * 0.2)
    j4, j6 = _rev("j4", -170, 170), _rev("j6", -170, 170)
    assert split_singular(0.3, sign, j4, j6) == (pytest.approx(0.3), 0.0)
    # 175 deg does not fit J4: J4 stops at 170 deg and J6 takes the rest.
    a, c = split_singular(math.radians(175.0), sign, j4, j6)  # type: ignore[misc]
    assert a == pytest.approx(math.radians(170.0))
    assert a - sign * c == pytest.approx(math.radians(175.0))
    assert split_singular(math.radians(175.0), sign, j4, _rev("j6", -2, 2)) is None
