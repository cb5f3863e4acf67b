"""Tests for robot_scene.py: the ghost's colour and configuration as the scene sends them."""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from app.console.pose_target import matrix_of_wxyz
from app.console.robot_scene import GHOST_BAD, GHOST_OK, RobotScene, rgb8
from robot_description.kinematics import forward_kinematics
from robot_description.parameters import load_parameters
from robot_description.presets import preset_state

PARAMS = load_parameters()
STATE = preset_state(PARAMS, "paper_v_a")


@pytest.fixture(scope="module")
def scene() -> Iterator[RobotScene]:
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield RobotScene(server, PARAMS)
    finally:
        server.stop()


def _frame_pose(scene: RobotScene, link: str) -> np.ndarray:
    """(4, 4) pose of the ghost's frame of ``link``: the product of the frame handles' poses
    from the ghost's root down (what the browser composes)."""
    frames = {h.name: h for h in scene.ghost._joint_frames}  # viser 1.1: its frame handles
    name = next(n for n in frames if n.endswith(f"/{link}"))
    parts = name.split("/")
    T = np.eye(4)
    for k in range(2, len(parts) + 1):
        h = frames.get("/".join(parts[:k]))
        if h is None:
            continue
        M = np.eye(4)
        M[:3, :3] = matrix_of_wxyz(h.wxyz)
        M[:3, 3] = h.position
        T = T @ M
    return T


def test_rgb8() -> None:
    assert rgb8(GHOST_OK) == (51, 153, 255)
    assert rgb8(GHOST_BAD) == (242, 38, 38)
    assert rgb8((-1.0, 0.5, 2.0)) == (0, 128, 255)


def test_the_ghost_is_blue_when_ok_and_red_when_not(scene: RobotScene) -> None:
    """Issue 13, defect 1: float colours assigned to a mesh handle reached the browser as 0-255
    integers (black: a grey ghost over the white background, whatever the target)."""
    scene.show_ghost("middle", STATE, ok=False)
    assert scene.ghost_colour() == (242, 38, 38)
    shown = [m for m in scene._ghost_meshes if m.visible]
    assert shown and all(isinstance(c, int) for m in shown for c in m.color)
    scene.show_ghost("middle", STATE, ok=True)
    assert scene.ghost_colour() == (51, 153, 255)
    scene.show_ghost(None, None)
    assert scene.ghost_colour() is None
    scene.show_target_marker((0.5, 0.0, 0.8), ok=False)
    assert tuple(scene._marker.color) == (242, 38, 38)
    scene.show_target_marker(None)
    assert not scene._marker.visible


def test_the_ghost_shows_every_joint_of_the_configuration(scene: RobotScene) -> None:
    goal = dict(STATE)
    goal["middle_j1_lift"] += 0.04
    goal["middle_j2_shoulder"] += math.radians(-10.0)
    goal["middle_j4_wrist_yaw"] += math.radians(25.0)
    goal["middle_j5_wrist_pitch"] += math.radians(-15.0)
    goal["middle_j6_wrist_roll"] += math.radians(30.0)
    scene.show_ghost("middle", goal, ok=True)
    want = forward_kinematics(PARAMS, goal)["middle_tool"]
    np.testing.assert_allclose(_frame_pose(scene, "middle_tool"), want, atol=1e-6)
