"""Tests for the console's small parts without a browser: the stored camera's validation, the
zones' short names in messages, the stepper's line, the joint plot's legend, the gizmo's
motion scaling, the proposed targets' names and poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.console.camera_views import VIEWS, CameraView
from app.console.gizmo_drag import TRANSLATION_SCALE, ScaledDrag
from app.console.joint_plot import plot_frame, plot_series
from app.console.pose_target import PoseTarget
from app.console.proposed_targets import describe, label_of, pose_of
from app.console.stepper import steps_text
from app.console.zone_names import ZoneNames


def test_a_stored_camera_round_trips() -> None:
    view = VIEWS["Top"]
    assert CameraView.from_json(view.to_json()) == view


@pytest.mark.parametrize(("text", "why"), [
    ("not json", "must be JSON"),
    ("[1, 2, 3]", "JSON object"),
    ('{"position": [0, 0, 1], "look_at": [0, 0, 0]}', "'up' as three numbers"),
    ('{"position": [0, 0], "look_at": [0, 0, 0], "up": [0, 0, 1]}', "'position' must be"),
    ('{"position": [0, 0, "x"], "look_at": [0, 0, 0], "up": [0, 0, 1]}', "'position' as"),
    ('{"position": [0, 0, 1e999], "look_at": [0, 0, 0], "up": [0, 0, 1]}', "finite"),
    ('{"position": [1, 1, 1], "look_at": [1, 1, 1], "up": [0, 0, 1]}', "its own position"),
    ('{"position": [0, 0, 1], "look_at": [0, 0, 0], "up": [0, 0, 0]}', "'up' is zero"),
])
def test_a_bad_stored_camera_is_refused_with_the_reason(text: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        CameraView.from_json(text)


def test_messages_name_zones_by_their_short_names() -> None:
    names = ZoneNames()
    a, b = "3f2a9c1e" + "0" * 24, "77aa11bb" + "1" * 24
    assert (names.name(a), names.name(b)) == ("Z1", "Z2")
    text = (f"forearm collides with zone {a[:8]} cylinder; the left arm starts inside the "
            f"footprint of keep-out zone {b}")
    assert names.shorten(text) == ("forearm collides with zone Z1 cylinder; the left arm "
                                   "starts inside the footprint of keep-out zone Z2")
    assert names.shorten("no zone here") == "no zone here"


def test_the_stepper_line_ticks_what_is_done_and_marks_what_is_next() -> None:
    assert steps_text("target").startswith("**1. Plan**")
    planned = steps_text("planned")
    assert "~~1. Plan~~ &#10003;" in planned and "**2. Preview**" in planned
    assert "**3. Approve**" in planned and "**4. Execute**" not in planned
    assert "**4. Execute**" in steps_text("approved")
    assert "**4. Execute** (running)" in steps_text("executing")


def test_the_joint_plot_legend_has_numbers_not_dashes() -> None:
    j2 = np.array([-32.1, -20.0, 10.0])
    e2 = np.array([-32.1, -25.04, np.nan])
    labels = [s["label"] for s in plot_series(j2, j2 + 1.0, e2, None)]
    assert labels == ["t [s]", "J2 planned -32.1 -> 10.0 deg", "J3 planned -31.1 -> 11.0 deg",
                      "J2 executed -25.0 deg", "J3 executed: not yet"]
    assert [s["label"] for s in plot_series()][1] == "J2 planned: no plan"


def test_a_gizmo_drag_moves_the_target_a_quarter_of_the_way_and_turns_it_as_the_gizmo() -> None:
    start = PoseTarget.from_rpy((0.5, 0.0, 0.8), (0.0, 0.0, 0.0))
    drag = ScaledDrag(start, np.array(start.position))
    turned = PoseTarget.from_rpy((0.7, 0.1, 0.8), (0.0, 0.0, math.radians(30.0)))
    got = drag.target_at(turned)
    assert np.allclose(got.position, (0.5 + 0.2 * TRANSLATION_SCALE, 0.1 * TRANSLATION_SCALE,
                                      0.8))
    assert np.allclose(got.rotation, turned.rotation)
    assert np.allclose(drag.target_at(start).position, start.position)


def test_a_proposed_target_is_named_and_posed_as_proposed() -> None:
    t = {"id": "a" * 32, "arm": "middle", "step": "3", "frame": "robot",
         "source": "igtl:Target_Middle_3", "registration": "",
         "received_at": "2026-12-17T16:00:01.5+00:00",
         "goal": {"position_m": [0.5, 0.02, 0.75], "rpy_deg": [0.0, 0.0, 90.0]}}
    assert label_of(t) == "middle arm step 3 (igtl:Target_Middle_3)"
    assert label_of({**t, "step": None}) == "middle arm (igtl:Target_Middle_3)"
    pose = pose_of(t)
    assert np.allclose(pose.position, (0.5, 0.02, 0.75))
    assert np.allclose(np.degrees(pose.rpy), (0.0, 0.0, 90.0))
    assert "(500.0, 20.0, 750.0) mm" in describe(t) and "received 16:00:01 UTC" in describe(t)
    with pytest.raises(ValueError, match=r"goal\.position_m and goal\.rpy_deg"):
        pose_of({**t, "goal": {"position_m": [0.5, 0.0, 0.7]}})
    with pytest.raises(ValueError, match="three finite numbers"):
        pose_of({**t, "goal": {"position_m": [0.5, 0.0], "rpy_deg": [0, 0, 0]}})


def test_the_joint_plot_frame_interpolates_what_has_run_and_ranges_over_all() -> None:
    t = np.array([0.0, 1.0, 2.0])
    q = np.radians([[0.0, 10.0], [5.0, 20.0], [10.0, 30.0]])
    ran = np.array([[0.0, 0.0, math.radians(10.0)], [1.5, math.radians(-20.0),
                                                      math.radians(25.0)]])
    scales, series, (_, j2, j3, e2, e3) = plot_frame(t, q, ran)
    assert np.allclose(j2, [0, 5, 10]) and np.allclose(j3, [10, 20, 30])
    assert np.allclose(e2[:2], [0.0, -20.0 / 1.5]) and np.isnan(e2[2])
    assert np.allclose(e3[:2], [10.0, 10.0 + 15.0 / 1.5])
    lo, hi = scales["y"]["range"]
    assert lo == pytest.approx(-20.0 / 1.5 - 5.0) and hi == pytest.approx(35.0)
    assert scales["x"] == {"time": False, "range": (0.0, 2.0)}
    assert series[3]["label"] == f"J2 executed {-20.0 / 1.5:.1f} deg"
    _, _, (_, _, _, none2, _) = plot_frame(t, q, np.zeros((0, 3)))
    assert np.isnan(none2).all()
