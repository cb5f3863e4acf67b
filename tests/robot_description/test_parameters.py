"""Tests for parameters.py: loading robot.toml and its validation errors."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import pytest

from robot_description.errors import ParameterError, RobotDescriptionError
from robot_description.parameters import DEFAULT_PATH, load_parameters, parse_parameters


@pytest.fixture(scope="module")
def raw() -> dict:
    with DEFAULT_PATH.open("rb") as fh:
        return tomllib.load(fh)


def test_default_file_loads_in_si_units() -> None:
    p = load_parameters()
    assert tuple(p.arms) == ("middle", "left", "right")
    mid = p.arm("middle")
    # The middle arm must be the planner's example arm (examples/scenes/*.json).
    assert (mid.upper_arm.length, mid.upper_arm.width) == (0.32, 0.07)
    assert (mid.forearm.length, mid.forearm.width) == (0.28, 0.06)
    assert mid.joint("j2_shoulder").lower == pytest.approx(-math.radians(170))
    assert mid.passive_kind == "prismatic"
    assert p.arm("left").passive_kind == p.arm("right").passive_kind == "spherical"
    assert p.arm("left").mount.yaw == pytest.approx(-p.arm("right").mount.yaw)
    assert [j.name for j in mid.joints if j.passive] == ["middle_passive_slide"]
    assert [j.name for j in p.arm("left").joints if j.passive] == [
        "left_passive_rx", "left_passive_ry", "left_passive_rz"
    ]


def _set(data: dict, dotted: str, value: object) -> dict:
    out = copy.deepcopy(data)
    *path, last = dotted.split(".")
    node = out
    for k in path:
        node = node[k]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return out


_DELETE = object()


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("arms.left.upper_arm.width", _DELETE, r"missing key arms\.left\.upper_arm\.width"),
        ("arms.left.upper_arm.widht", 0.07, r"unknown key\(s\) arms\.left\.upper_arm\.widht"),
        ("arms.middle.forearm.length", "long", r"arms\.middle\.forearm\.length must be a number"),
        ("arms.middle.forearm.length", -0.2, r"arms\.middle\.forearm\.length must be > 0"),
        ("arms.middle.mount.x", math.nan, r"arms\.middle\.mount\.x must be finite"),
        ("arms.right.passive", "ball", r"arms\.right\.passive must be one of"),
        ("arms.right.joints.j3_elbow.lower_deg", 175.0,
         r"arms\.right\.joints\.j3_elbow\.lower_deg must be < the upper"),
        ("arms.right.joints.j2_shoulder.upper_deg", 190.0,
         r"arms\.right\.joints\.j2_shoulder limits must lie inside \[-180, 180\]"),
        ("arms.left.joints.j1_lift.velocity", 0.0,
         r"arms\.left\.joints\.j1_lift\.velocity must be > 0"),
        ("arms.left.wrist.housing_radius", 0.04,
         r"arms\.left\.wrist\.housing_radius=0\.04 must be"),
        ("arms.left.forearm.wrist_offset", 0.01, r"arms\.left\.forearm\.wrist_offset=0\.01"),
        ("arms.left.joints.passive_slide", {"lower": 0.0},
         r"unknown key\(s\) arms\.left\.joints\.passive_slide"),
        ("arms.middle.joints.j2_shoulder.lower", -3.0,
         r"unknown key\(s\) arms\.middle\.joints\.j2_shoulder\.lower;"),
        ("robot", 3, r"robot must be a table"),
    ],
)
def test_validation_error_names_the_key(raw: dict, key: str, value: object, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        parse_parameters(_set(raw, key, value))


def test_errors_derive_from_root_and_file_errors(tmp_path: Path) -> None:
    assert issubclass(ParameterError, RobotDescriptionError)
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\nname = 1\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_parameters(bad)
    with pytest.raises(ParameterError, match="cannot read"):
        load_parameters(tmp_path / "missing.toml")
