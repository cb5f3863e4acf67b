"""The one planning scene (robot_description.planning_scene) against its parts built by hand:
the other arms' obstacles, then the zones over the moving arm's band, in its planar frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_description.extraction import moving_arm_model, planar_scene
from robot_description.kinematics import cspace_frame
from robot_description.parameters import load_parameters
from robot_description.planning_scene import planning_scene
from robot_description.presets import preset_state
from robot_description.zones import CylinderZone, Zone, planar_zone_obstacles

PARAMS = load_parameters()


def _cylinder_on_band(state: dict[str, float], xy: tuple[float, float], name: str) -> Zone:
    """A vertical cylinder through planar (x, y) [m] of the middle arm, across its band."""
    _, band = moving_arm_model(PARAMS, state, "middle")
    frame = cspace_frame(PARAMS, "middle", state["middle_j1_lift"])
    c = frame @ np.array([xy[0], xy[1], 0.5 * (band[0] + band[1]), 1.0])
    spec = CylinderZone(center_m=(float(c[0]), float(c[1]), float(c[2])), radius_m=0.03,
                        height_m=0.3)
    return Zone(id=name, created_at="2026-12-17T00:00:00.000+00:00", zone=spec)


@pytest.mark.parametrize("lift_mm", [100.0, 140.0])
def test_the_scene_is_the_arms_then_the_zones_over_the_band(lift_mm: float) -> None:
    state = preset_state(PARAMS, "paper_v_a")
    state["middle_j1_lift"] = lift_mm / 1e3
    zones = (_cylinder_on_band(state, (0.42, -0.25), "a" * 32),
             _cylinder_on_band(state, (0.30, 0.20), "b" * 32))
    scene = planning_scene(PARAMS, state, "middle", zones)
    arm, base, start = planar_scene(PARAMS, state, "middle")
    _, band = moving_arm_model(PARAMS, state, "middle")
    to_planar = np.linalg.inv(cspace_frame(PARAMS, "middle", state["middle_j1_lift"]))
    expected = tuple(base) + tuple(planar_zone_obstacles(zones, to_planar, band))
    assert scene.arm == arm and scene.obstacles == expected
    assert scene.n_arm_obstacles == len(base) and len(expected) == len(base) + 2
    assert np.array_equal(scene.start, start) and scene.band == band
    assert np.allclose(scene.to_planar, to_planar)


def test_a_lift_motion_widens_the_band_the_zones_are_taken_over() -> None:
    state = preset_state(PARAMS, "paper_v_a")
    goal = {"middle_j1_lift": state["middle_j1_lift"] + 0.04}
    held = planning_scene(PARAMS, state, "middle")
    moving = planning_scene(PARAMS, state, "middle", goal=goal)
    assert moving.band[0] <= held.band[0] and moving.band[1] >= held.band[1] + 0.04 - 1e-9
    assert moving.band == moving_arm_model(PARAMS, state, "middle", goal=goal)[1]
    assert math.isclose(float(np.linalg.det(moving.to_planar[:3, :3])), 1.0)
