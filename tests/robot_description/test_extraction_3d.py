"""Planar-free means free in 3D for everything J2 and J3 move, against the full 3D model."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.distance import clearance
from planner.obstacles import obstacle_arrays
from robot_description.collision import RobotCollisionChecker
from robot_description.extraction import planar_scene
from robot_description.parameters import ARM_NAMES, load_parameters

PARAMS = load_parameters()
CHECKER = RobotCollisionChecker(PARAMS)


def _arm_of(link: str) -> str:
    return link.split("_", 1)[0]


def _carried(link: str, moving: str) -> bool:
    """A link of the moving arm that J2 or J3 moves (not its column or carriage)."""
    return _arm_of(link) == moving and link not in (f"{moving}_base", f"{moving}_carriage")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_planar_free_configurations_keep_the_moving_arm_clear_in_3d(data: st.DataObject) -> None:
    moving = data.draw(st.sampled_from(ARM_NAMES))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    state: dict[str, float] = {}
    for arm in PARAMS.arms.values():
        for j in arm.joints:
            state[j.name] = float(rng.uniform(j.lower, j.upper))
    # Bring the other arms to nearly the moving arm's height, so that they meet its band.
    lift = state[f"{moving}_j1_lift"]
    for arm in PARAMS.arms.values():
        if arm.name != moving and rng.random() < 0.8:
            j = arm.joint("j1_lift")
            state[j.name] = float(np.clip(lift + rng.uniform(-0.05, 0.05), j.lower, j.upper))
    arm, obstacles, _ = planar_scene(PARAMS, state, moving)
    (lo1, hi1), (lo2, hi2) = arm.limits
    q = np.column_stack([rng.uniform(lo1, hi1, 400), rng.uniform(lo2, hi2, 400)])
    a, b, r = obstacle_arrays(obstacles)
    c = clearance(arm, a, b, r, q)
    free = np.flatnonzero(c > 0)
    # The closest free misses are where a wrong model would show first; a few random ones too.
    picks = list(free[np.argsort(c[free])][:10]) + list(rng.permutation(free)[:4])
    for k in picks:
        s = dict(state)
        s[f"{moving}_j2_shoulder"], s[f"{moving}_j3_elbow"] = float(q[k, 0]), float(q[k, 1])
        report = CHECKER.check(s)
        hits = [
            p for p in report.pairs
            if _arm_of(p[0]) != _arm_of(p[1]) and (_carried(p[0], moving) or _carried(p[1], moving))
        ]
        assert not hits, (moving, q[k].tolist(), float(c[k]), hits)
