"""The stopping travel of a motion that also moves the lift and the wrist (app.service.envelope),
against a brute-force simulation of the per-joint halt."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from app.bridge.base import TrackingLimits
from app.service.envelope import stopping_travel
from robot_description.parameters import load_parameters
from robot_description.path_check import MotionBound

PARAMS = load_parameters()
ARM = "middle"
NAMES = [j.name for j in PARAMS.arm(ARM).joints if not j.passive][:6]


def _bound(radii: tuple[float, ...]) -> MotionBound:
    return MotionBound(r2=radii[1], r3=radii[2], j2_axis=(0.0, 0.0, 1.0),
                       j3_axis=(0.0, 0.0, 1.0), axis_distance=0.3, radii=radii)


def _brute(radii: np.ndarray, v: np.ndarray, a: np.ndarray, t_trip: float) -> float:
    """Largest weighted-L1 deviation from the line of motion over 4000 instants of the halt
    (the distance to the line, a convex piecewise-linear function of the line position s, is
    minimised exactly: at one of its breakpoints q_j / v_j), plus the travel during the trip
    delay, sum R_k v_k t_trip. An attained deviation: never above the true maximum."""
    t_stop = v / a
    t = np.linspace(0.0, max(float(t_stop.max()), 1e-9), 4000)[:, None]
    tt = np.minimum(t, t_stop)
    q = v * tt - 0.5 * a * tt ** 2  # (T, 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        breaks = np.where(v > 0, q / v, 0.0)  # (T, 6)
    s = breaks[:, :, None]  # (T, 6, 1)
    dev = (radii * np.abs(q[:, None, :] - s * v)).sum(axis=2).min(axis=1)  # (T,)
    return float(dev.max()) + float(radii @ v) * t_trip


@settings(max_examples=60, deadline=None)
@given(scale=st.floats(0.05, 1.0), t_trip=st.floats(0.0, 0.05),
       decel=st.lists(st.floats(0.5, 20.0), min_size=6, max_size=6),
       radii=st.lists(st.floats(0.01, 0.5), min_size=5, max_size=5),
       moving=st.lists(st.booleans(), min_size=4, max_size=4))
def test_stopping_travel_bounds_the_simulated_halt(scale: float, t_trip: float,
                                                   decel: list[float], radii: list[float],
                                                   moving: list[bool]) -> None:
    r = np.array([1.0, radii[0], radii[1], *radii[2:]])
    mask = np.array([moving[0], True, True, *moving[1:]])
    r = np.where(mask, r, 0.0)
    v = np.array([PARAMS.arm(ARM).joint(n).velocity * scale for n in NAMES]) * mask
    a = np.array(decel)
    limits = TrackingLimits(windows={}, trip_delay_s=t_trip,
                            stop_decel=dict(zip(NAMES, decel, strict=True)))
    bound = stopping_travel(ARM, _bound(tuple(float(x) for x in r)), PARAMS, limits, scale)
    brute = _brute(r, v, a, t_trip)
    assert bound >= brute - 1e-9, (bound, brute)


def test_a_lift_and_wrist_motion_adds_their_stopping_travel() -> None:
    limits = TrackingLimits(windows={}, trip_delay_s=0.03,
                            stop_decel={n: 2.0 for n in NAMES})
    planar = stopping_travel(ARM, _bound((0.0, 0.4, 0.2, 0.0, 0.0, 0.0)), PARAMS, limits, 0.25)
    six = stopping_travel(ARM, _bound((1.0, 0.4, 0.2, 0.05, 0.05, 0.05)), PARAMS, limits, 0.25)
    v = {n: PARAMS.arm(ARM).joint(n).velocity * 0.25 for n in NAMES}
    t_halt = max(v[n] / 2.0 for n in NAMES)
    extra = (v[NAMES[0]] + 0.05 * sum(v[n] for n in NAMES[3:])) * (0.03 + t_halt)
    assert math.isclose(six - planar, extra, rel_tol=1e-12)
