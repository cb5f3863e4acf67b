"""Tests for app/api/errors.py: the one table from exception class to HTTP answer."""

from __future__ import annotations

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

import app.control  # the control process's errors: BridgeErrors the service passes on
import app.main  # noqa: F401  # every module the service and its routes raise from
from app.api.deps import AuthInvalid, AuthMissing
from app.api.errors import HTTP_ANSWERS, HttpAnswer, answer_for, register_error_handlers
from app.audit import AuditError, AuditWriteError, InvalidAuditInput
from app.bridge.errors import BridgeError, MotionBusy
from app.motion.trajectory import TrajectoryError, TrajectoryInputError
from app.service import errors as err
from planner.errors import MandibleError, PlannerError
from robot_description.errors import ParameterError

# The answers before the table existed (each ServiceError carried its own status), kept as
# the API's contract: status, code and Retry-After of every refusal.
_CONTRACT: dict[type[err.ServiceError], tuple[int, str, int | None]] = {
    err.ServiceError: (409, "service_error", None),
    err.InvalidGoal: (422, "invalid_goal", None),
    err.GoalUnreachable: (422, "goal_unreachable", None),
    err.StartInCollision: (409, "start_in_collision", None),
    err.GoalInCollision: (409, "goal_in_collision", None),
    err.NoPathFound: (409, "no_path", None),
    err.VerificationFailed: (409, "verification_failed", None),
    err.PlanNotFound: (404, "plan_not_found", None),
    err.PlanSuperseded: (409, "plan_superseded", None),
    err.HashMismatch: (409, "hash_mismatch", None),
    err.NotApproved: (409, "not_approved", None),
    err.StalePlan: (409, "stale_plan", None),
    err.IllegalState: (409, "illegal_transition", None),
    err.BridgeRefused: (409, "bridge_refused", None),
    err.LeaseNotFound: (404, "lease_not_found", None),
    err.LeaseEnded: (409, "lease_ended", None),
    err.ZoneNotFound: (404, "zone_not_found", None),
    err.ZoneLimit: (409, "zone_limit", None),
    err.PlannerBusy: (503, "planner_busy", 1),
    err.ServiceBusy: (503, "service_busy", 1),
    err.PlannerFailed: (503, "planner_failed", 1),
    err.StopRequested: (409, "stop_requested", None),
    err.ControlUnavailable: (503, "control_unavailable", None),
    err.LeaseForbidden: (403, "lease_not_yours", None),
    err.ZoneStoreFailed: (503, "zone_store_failed", None),
    err.NoRegistration: (409, "no_registration", None),
    err.RegistrationRefused: (422, "registration_refused", None),
    AuthMissing: (401, "unauthorized", None),
    AuthInvalid: (403, "forbidden", None),
}


def _subclasses(root: type) -> list[type]:
    """Every subclass of ``root`` defined in the project (not in the tests), ``root`` too."""
    out, todo = [], [root]
    while todo:
        cls = todo.pop()
        if cls.__module__.split(".")[0] in ("app", "planner", "robot_description"):
            out.append(cls)
        todo += cls.__subclasses__()
    return out


def test_every_refusal_has_its_own_entry() -> None:
    # A new refusal must choose its status: the table, not a parent's entry, decides it.
    missing = [c.__qualname__ for c in _subclasses(err.ServiceError) if c not in HTTP_ANSWERS]
    assert missing == []


@pytest.mark.parametrize("root", [err.ServiceError, BridgeError, AuditError, TrajectoryError])
def test_every_error_the_service_passes_on_has_an_answer(root: type[MandibleError]) -> None:
    classes = _subclasses(root)
    assert len(classes) > 1 or root is TrajectoryError or root is AuditError
    unanswered = [c.__qualname__ for c in classes if answer_for(c) is None]
    assert unanswered == []


def test_refusals_keep_their_statuses_and_codes() -> None:
    for cls, (status, code, retry) in _CONTRACT.items():
        answer = HTTP_ANSWERS[cls]
        assert (answer.status, cls.code, answer.retry_after_s) == (status, code, retry), cls


def test_a_code_comes_from_one_place() -> None:
    # A refusal's code is its own (the audit log records it); the table names the others.
    for cls, answer in HTTP_ANSWERS.items():
        assert (answer.code is None) == issubclass(cls, err.ServiceError), cls


def test_lower_layers_errors_are_not_answered_as_refusals() -> None:
    # The service turns planner and robot-description errors into refusals (InvalidGoal, ...);
    # one that reaches a route as it is is a bug: 500, logged.
    assert answer_for(PlannerError) is None and answer_for(ParameterError) is None
    assert answer_for(MotionBusy) == HttpAnswer(409, "bridge_refused")


def _client(exc: Exception) -> TestClient:
    api = FastAPI()
    register_error_handlers(api)

    @api.get("/raise")
    def _raise() -> None:
        raise exc

    return TestClient(api, raise_server_exceptions=False)


@pytest.mark.parametrize(("exc", "status", "body", "headers"), [
    (err.PlannerBusy("all busy"), 503, {"error": "planner_busy", "detail": "all busy"},
     {"retry-after": "1"}),
    (AuthMissing("no token"), 401, {"error": "unauthorized", "detail": "no token"},
     {"www-authenticate": "Bearer"}),
    (err.StartInCollision("collides"), 409,
     {"error": "start_in_collision", "detail": "collides"}, {}),
    (InvalidAuditInput("bad limit"), 422, {"error": "invalid_input", "detail": "bad limit"}, {}),
    (AuditWriteError("disk full"), 503, {"error": "audit_unavailable", "detail": (
        "the audit log could not store the record; the command was not acknowledged")}, {}),
    (TrajectoryInputError("bad dt"), 422, {"error": "invalid_trajectory", "detail": "bad dt"},
     {}),
    (MotionBusy("still running"), 409, {"error": "bridge_refused", "detail": "still running"},
     {}),
    (ParameterError("arms.left"), 500, {"error": "internal_error",
                                        "detail": "internal error; it was logged on the server"},
     {}),
])
def test_the_handlers_answer_from_the_table(exc: Exception, status: int, body: dict[str, str],
                                            headers: dict[str, str]) -> None:
    with _client(exc) as client:
        r = client.get("/raise")
    assert (r.status_code, r.json()) == (status, body)
    for name, value in headers.items():
        assert r.headers[name] == value
    if "retry-after" not in headers:
        assert "retry-after" not in r.headers
