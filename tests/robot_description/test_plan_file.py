"""The surgical plan file: schema validation, registration into robot coordinates, the example."""

from __future__ import annotations

import copy
import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robot_description.collision import RobotCollisionChecker
from robot_description.errors import PlanError, RegistrationError, UnknownName
from robot_description.kinematics import IKSolution, forward_kinematics, rpy_matrix
from robot_description.parameters import ARM_NAMES, load_parameters
from robot_description.plan_file import (
    SurgicalPlan,
    load_plan,
    parse_plan,
    plan_ik,
    read_plan_json,
)
from robot_description.registration import RegistrationLimits

PARAMS = load_parameters()
ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "plans" / "mandible_reconstruction.json"

# A known image -> robot motion and a noise-free plan built with it.
T_REG = np.eye(4)
T_REG[:3, :3] = Rotation.from_euler("zyx", [-30.0, 12.0, 170.0], degrees=True).as_matrix()
T_REG[:3, 3] = [0.4, -0.1, 0.8]
FID_IMAGE_MM = [(0.0, 0.0, 0.0), (60.0, 5.0, 0.0), (10.0, 70.0, 5.0), (-20.0, 30.0, 40.0)]


def _to_robot_mm(p_mm: tuple[float, float, float]) -> list[float]:
    return [float(v) * 1e3 for v in T_REG[:3, :3] @ (np.array(p_mm) * 1e-3) + T_REG[:3, 3]]


def _doc() -> dict[str, Any]:
    return {
        "format": "mandible-surgical-plan", "version": 1, "name": "t",
        "fiducials": [{"name": f"F{k}", "image_mm": list(p), "robot_mm": _to_robot_mm(p)}
                      for k, p in enumerate(FID_IMAGE_MM, 1)],
        "steps": [
            {"name": "one", "targets": {
                "right": {"position_mm": [10.0, 20.0, 30.0], "rpy_deg": [10.0, -20.0, 30.0]},
                "middle": {"position_mm": [1, 2, 3], "rpy_deg": [0, 0, 0]}}},
            {"name": "two", "description": "d", "targets": {
                "left": {"position_mm": [0.0, 0.0, 0.0], "rpy_deg": [0.0, 90.0, 0.0]}}},
        ],
    }


def test_targets_are_registered_into_robot_coordinates_in_si() -> None:
    plan = parse_plan(_doc())
    assert isinstance(plan, SurgicalPlan) and plan.name == "t"
    np.testing.assert_allclose(plan.registration.transform, T_REG, atol=1e-12)
    assert plan.registration.fre_rms_mm < 1e-9
    one = plan.step("one")
    assert one.arms == ("middle", "right")  # ARM_NAMES order
    t = one.target("right")
    image = np.eye(4)
    image[:3, :3] = rpy_matrix((math.radians(10), math.radians(-20), math.radians(30)))
    image[:3, 3] = [0.01, 0.02, 0.03]
    np.testing.assert_allclose(t.image_pose, image, atol=1e-15)
    np.testing.assert_allclose(t.pose, T_REG @ image, atol=1e-12)
    assert not t.pose.flags.writeable and not t.image_pose.flags.writeable
    assert plan.fiducials[1].image_m == pytest.approx((0.06, 0.005, 0.0))
    assert plan.step("two").description == "d"
    with pytest.raises(UnknownName, match=r"no step 'three'; steps: \('one', 'two'\)"):
        plan.step("three")
    with pytest.raises(UnknownName, match="has no target for arm 'left'"):
        one.target("left")


def _set(doc: dict, path: tuple, value: Any) -> dict:
    d = copy.deepcopy(doc)
    node = d
    for key in path[:-1]:
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


_DELETE = object()


@pytest.mark.parametrize(("path", "value", "match"), [
    (("format",), "other", r"format: Input should be 'mandible-surgical-plan'"),
    (("version",), 2, r"version: Input should be 1"),
    (("name",), _DELETE, r"name: Field required"),
    (("extra",), 1, r"extra: Extra inputs are not permitted"),
    (("steps",), [], r"steps: List should have at least 1 item"),
    (("steps", 0, "targets"), {}, r"steps\[0\]\.targets: Dictionary should have at least 1"),
    (("steps", 0, "targets", "centre"), {"position_mm": [0, 0, 0], "rpy_deg": [0, 0, 0]},
     r"steps\[0\]\.targets: unknown arm\(s\) \['centre'\]; valid: \('middle', 'left', "),
    (("steps", 1, "name"), "one", r"duplicate step names \['one'\]"),
    (("steps", 0, "targets", "right", "rpy_deg"), [1, 2],
     r"steps\[0\]\.targets\.right\.rpy_deg: List should have at least 3 items"),
    (("steps", 0, "targets", "right", "position_mm", 1), "2",
     r"steps\[0\]\.targets\.right\.position_mm\[1\]: Input should be a valid number"),
    (("steps", 0, "targets", "right", "position_mm", 1), True, r"valid number"),
    (("steps", 0, "targets", "right", "position_m"), [0, 0, 0], r"Extra inputs"),
    (("fiducials", 2, "robot_mm"), _DELETE, r"fiducials\[2\]\.robot_mm: Field required"),
    (("fiducials", 0, "name"), "", r"fiducials\[0\]\.name: String should have at least 1"),
])
def test_schema_violations_name_the_field(path: tuple, value: Any, match: str) -> None:
    with pytest.raises(PlanError, match=match):
        parse_plan(_set(_doc(), path, value))


def test_json_level_errors(tmp_path: Path) -> None:
    with pytest.raises(PlanError, match="duplicate key 'middle'"):
        read_plan_json('{"a": {"middle": 1, "middle": 2}}')
    with pytest.raises(PlanError, match="NaN is not a number"):
        read_plan_json('{"a": NaN}')
    with pytest.raises(PlanError, match="not valid JSON"):
        read_plan_json('{"a": ')
    with pytest.raises(PlanError, match="must be a JSON object"):
        read_plan_json("[1, 2]")
    with pytest.raises(PlanError, match="cannot read surgical plan"):
        load_plan(tmp_path / "missing.json")
    bad = json.dumps(_doc()).replace('"name": "t"', '"name": "t", "name": "u"')
    (tmp_path / "dup.json").write_text(bad)
    with pytest.raises(PlanError, match="duplicate key 'name'"):
        load_plan(tmp_path / "dup.json")
    with pytest.raises(PlanError, match="finite number"):
        parse_plan(_set(_doc(), ("steps", 0, "targets", "right", "position_mm", 0), math.inf))


def test_bad_fiducials_refuse_the_plan() -> None:
    moved = _doc()
    moved["fiducials"][2]["robot_mm"][1] += 10.0  # F3 off by 10 mm
    with pytest.raises(RegistrationError,
                       match=r"registration refused.*and F3 above.*check fiducial F3"):
        parse_plan(moved)
    plan = parse_plan(moved, RegistrationLimits(max_rms_mm=10.0, max_fiducial_mm=10.0))
    assert plan.registration.worst == "F3" and plan.registration.fre_rms_mm > 2.0
    two = _doc()
    two["fiducials"] = two["fiducials"][:2]
    with pytest.raises(RegistrationError, match="at least 3 fiducials"):
        parse_plan(two)
    line = _doc()
    for k, f in enumerate(line["fiducials"]):
        f["image_mm"] = [20.0 * k, 0.0, 0.0]
    with pytest.raises(RegistrationError, match="collinear in image coordinates"):
        parse_plan(line)


def test_example_plan_loads_and_every_target_has_an_ik_solution() -> None:
    plan = load_plan(EXAMPLE)
    assert plan.registration.fre_rms_mm < 0.5  # 0.2 mm simulated pointer error per axis
    assert len(plan.fiducials) == 6
    assert [s.name for s in plan.steps] == ["grasp_segments", "reduce_segments",
                                            "place_implant", "fix_left"]
    ik = plan_ik(PARAMS, plan)
    assert len(ik) == 6
    for (step, arm), res in ik.items():
        assert res.solutions, (step, arm, [f.message for f in res.failures])
        pose = plan.step(step).target(arm).pose
        for sol in res.solutions:
            assert isinstance(sol, IKSolution)
            got = forward_kinematics(PARAMS, sol.as_dict())[f"{arm}_tool"]
            np.testing.assert_allclose(got, pose, atol=1e-9)
    assert {arm for s in plan.steps for arm in s.arms} == set(ARM_NAMES)


def test_example_plan_is_what_its_script_writes() -> None:
    spec = importlib.util.spec_from_file_location(
        "make_mandible_plan", EXAMPLE.parent / "make_mandible_plan.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert EXAMPLE.read_text() == module.plan_text(), (
        "examples/plans/mandible_reconstruction.json is stale: run "
        "python examples/plans/make_mandible_plan.py")
    # The registered targets lie within a millimetre and half a degree of the chosen poses.
    plan = load_plan(EXAMPLE)
    for name, _, targets in module.STEPS:
        for arm, (pos, rpy) in targets.items():
            T = plan.step(name).target(arm).pose
            assert np.linalg.norm(T[:3, 3] - pos) < 1e-3
            R = rpy_matrix(tuple(math.radians(a) for a in rpy))
            assert Rotation.from_matrix(R.T @ T[:3, :3]).magnitude() < math.radians(0.5)
    # Step by step, with each moved arm on its first solution and the others parked or
    # holding, the robot does not collide with itself.
    state: dict[str, float] = {}
    for arm, (lift, *deg) in module.PARK_DEG.items():
        names = PARAMS.arm(arm).joint_names
        state |= {n: 0.0 for n in names} | {names[0]: lift}
        state |= {n: math.radians(d) for n, d in zip(names[1:6], deg, strict=True)}
    checker = RobotCollisionChecker(PARAMS)
    for (_, arm_step), res in plan_ik(PARAMS, plan).items():
        state |= res.solutions[0].as_dict()
        report = checker.check(state)
        assert not report.in_collision, (arm_step, report.pairs)
