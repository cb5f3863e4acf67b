"""The tracking-envelope decision of a plan rests on the 3D check's certified lower bound, not on
its sampled minimum (an attained value, up to verify_min_tol_m above the true minimum).

The paper target (preset paper_v_a) is planned once for real; then the check's report is moved
so that the envelope lies between its bound and its sampled minimum (the sampled figure alone
would pass): the plan must be refused, and accepted when the bound clears the envelope too.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

import app.service.planning as planning
from app.bridge.base import TrackingLimits
from app.service import errors as err
from app.service.models import JointGoal
from app.service.options import ServiceOptions
from app.service.planning import PlanComputer, PlanInputs
from robot_description.parameters import load_parameters
from robot_description.presets import preset_state

PARAMS = load_parameters()
ARM = "middle"


def _inputs() -> PlanInputs:
    state = preset_state(PARAMS, "paper_v_a")
    joints = [j for a in PARAMS.arms.values() for j in a.joints]
    active = {j.name: state.get(j.name, 0.0) for j in joints if not j.passive}
    passive = {j.name: state.get(j.name, 0.0) for j in joints if j.passive}
    win = {n: (2e-4 if "lift" in n else math.radians(0.1)) for n in active}
    return PlanInputs(ARM, JointGoal(j2_deg=-32.13, j3_deg=130.18), 0.25, None, active,
                      passive, (), TrackingLimits(win, 0.005, {n: math.inf for n in active}),
                      ServiceOptions().calibration_margin_m)


@pytest.fixture(scope="module")
def computer() -> PlanComputer:
    return PlanComputer(PARAMS, ServiceOptions())


def _with_report(monkeypatch: pytest.MonkeyPatch, change: dict[str, float]) -> None:
    """Make the service's check_path return its real report with ``change`` applied."""
    real = planning.check_path

    def fake(*args: Any, **kwargs: Any) -> Any:
        rep = real(*args, **kwargs)
        return dataclasses.replace(rep, **change) if rep.certified and len(args[3]) > 1 else rep

    monkeypatch.setattr(planning, "check_path", fake)


def test_envelope_between_bound_and_sampled_minimum_is_refused(
        computer: PlanComputer, monkeypatch: pytest.MonkeyPatch) -> None:
    inputs = _inputs()
    ok = computer.compute(inputs)
    env = ok.plan.envelope.total
    assert ok.plan.verification.min_cross_arm_clearance_m > env  # the real plan passes
    # Sampled minimum above the envelope, certified bound below it.
    _with_report(monkeypatch, {"min_cross_arm_distance": env + 4e-4,
                               "min_cross_arm_bound": env - 1e-4})
    with pytest.raises(err.VerificationFailed, match="certified clearance"):
        computer.compute(inputs)


def test_bound_above_the_envelope_is_accepted(computer: PlanComputer,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    inputs = _inputs()
    env = computer.compute(inputs).plan.envelope.total
    _with_report(monkeypatch, {"min_cross_arm_distance": env + 4e-4,
                               "min_cross_arm_bound": env + 1e-4})
    assert computer.compute(inputs).plan.verification.certified
