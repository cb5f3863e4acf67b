"""Tests for app/motion/state_machine.py: every (state, event) pair, legal or not."""

from __future__ import annotations

import itertools
import threading

import pytest

from app.motion.state_machine import (
    TRANSITIONS,
    Event,
    IllegalTransition,
    MotionStateMachine,
    State,
)

S, E = State, Event

# The expected table, written out by hand (independently of TRANSITIONS).
EXPECTED: dict[tuple[State, Event], State] = {
    (S.IDLE, E.PLAN): S.PLANNED,
    (S.PLANNED, E.PLAN): S.PLANNED,
    (S.APPROVED, E.PLAN): S.PLANNED,
    (S.DONE, E.PLAN): S.PLANNED,
    (S.STOPPED, E.PLAN): S.PLANNED,
    (S.PLANNED, E.APPROVE): S.APPROVED,
    (S.APPROVED, E.EXECUTE): S.EXECUTING,
    (S.EXECUTING, E.FINISHED): S.DONE,
    (S.EXECUTING, E.STOP): S.STOPPED,
    (S.APPROVED, E.STOP): S.PLANNED,
    (S.IDLE, E.STOP): S.IDLE,
    (S.PLANNED, E.STOP): S.PLANNED,
    (S.DONE, E.STOP): S.DONE,
    (S.STOPPED, E.STOP): S.STOPPED,
    (S.FAULT, E.STOP): S.FAULT,
    (S.ESTOP, E.STOP): S.ESTOP,
    (S.RECOVERY, E.STOP): S.RECOVERY,
    **{(s, E.ESTOP): S.ESTOP for s in State},
    (S.IDLE, E.FAULT): S.FAULT,
    (S.PLANNED, E.FAULT): S.FAULT,
    (S.APPROVED, E.FAULT): S.FAULT,
    (S.EXECUTING, E.FAULT): S.FAULT,
    (S.DONE, E.FAULT): S.FAULT,
    (S.STOPPED, E.FAULT): S.FAULT,
    (S.FAULT, E.FAULT): S.FAULT,
    (S.RECOVERY, E.FAULT): S.FAULT,
    (S.ESTOP, E.FAULT): S.ESTOP,
    (S.ESTOP, E.RESET_ESTOP): S.IDLE,
    (S.FAULT, E.RESET_FAULT): S.IDLE,
    (S.RECOVERY, E.ACKNOWLEDGE): S.IDLE,
    (S.IDLE, E.RESUME_RECOVERY): S.RECOVERY,
}

ALL_PAIRS = list(itertools.product(State, Event))


def test_table_matches_the_hand_written_one() -> None:
    assert TRANSITIONS == EXPECTED
    assert len(ALL_PAIRS) == 9 * 11


@pytest.mark.parametrize(("state", "event"), ALL_PAIRS, ids=lambda x: x.value)
def test_every_pair(state: State, event: Event) -> None:
    sm = MotionStateMachine(initial=state)
    if (state, event) in EXPECTED:
        assert sm.can(event)
        assert sm.transition(event, reason="why") is EXPECTED[(state, event)]
        snap = sm.snapshot()
        assert (snap.state, snap.event, snap.reason) == (EXPECTED[(state, event)], event, "why")
    else:
        assert not sm.can(event)
        with pytest.raises(IllegalTransition) as info:
            sm.transition(event)
        err = info.value
        assert err.state is state and err.event is event
        msg = str(err)
        assert f"'{event.value}'" in msg and state.value in msg
        assert err.reason and err.reason in msg
        assert sm.state is state  # unchanged


def test_stop_and_estop_always_accepted() -> None:
    for state in State:
        assert (state, E.STOP) in TRANSITIONS and (state, E.ESTOP) in TRANSITIONS


def test_exact_message() -> None:
    sm = MotionStateMachine()
    with pytest.raises(IllegalTransition) as info:
        sm.transition("approve")
    assert str(info.value) == (
        "event 'approve' is illegal in state IDLE: only a PLANNED plan can be approved, "
        "but the state is IDLE (there is no plan; plan first)"
    )


def test_recovery_refuses_plan_approve_execute_until_acknowledged() -> None:
    sm = MotionStateMachine(initial=S.RECOVERY, reason="the previous run ended uncleanly")
    snap = sm.snapshot()
    assert (snap.state, snap.event, snap.reason) == (
        S.RECOVERY, None, "the previous run ended uncleanly")
    for ev in (E.PLAN, E.APPROVE, E.EXECUTE, E.RESET_ESTOP, E.RESET_FAULT):
        with pytest.raises(IllegalTransition) as info:
            sm.transition(ev)
        assert "RECOVERY" in info.value.reason
        assert "acknowledge the recovery first" in info.value.reason
    assert sm.transition(E.STOP) is S.RECOVERY  # a stop is accepted and changes nothing
    assert sm.transition(E.ACKNOWLEDGE, reason="checked by op") is S.IDLE
    assert sm.transition(E.PLAN) is S.PLANNED


def test_exact_recovery_message() -> None:
    with pytest.raises(IllegalTransition) as info:
        MotionStateMachine(initial=S.RECOVERY).transition("plan")
    assert str(info.value) == (
        "event 'plan' is illegal in state RECOVERY: planning needs a robot at rest with no "
        "latched fault or e-stop and no pending recovery, but the state is RECOVERY (the "
        "previous run ended uncleanly; check the robot and acknowledge the recovery first)"
    )


def test_acknowledge_only_in_recovery() -> None:
    assert {s for (s, e) in TRANSITIONS if e is E.ACKNOWLEDGE} == {S.RECOVERY}
    # Into RECOVERY: only staying there on a stop, and the service's resume after a reset.
    assert {s for s, nxt in TRANSITIONS.items() if nxt is S.RECOVERY} == {
        (S.RECOVERY, E.STOP), (S.IDLE, E.RESUME_RECOVERY)}
    with pytest.raises(IllegalTransition, match="no recovery to acknowledge"):
        MotionStateMachine().transition(E.ACKNOWLEDGE)


def test_recovery_estop_and_fault_latch() -> None:
    sm = MotionStateMachine(initial=S.RECOVERY)
    assert sm.transition(E.ESTOP) is S.ESTOP
    sm = MotionStateMachine(initial=S.RECOVERY)
    assert sm.transition(E.FAULT, reason="drive dropout") is S.FAULT


def test_unknown_event_is_value_error() -> None:
    with pytest.raises(ValueError, match="jump"):
        MotionStateMachine().transition("jump")


def test_full_flow() -> None:
    sm = MotionStateMachine()
    for ev, st in [(E.PLAN, S.PLANNED), (E.APPROVE, S.APPROVED), (E.EXECUTE, S.EXECUTING),
                   (E.FINISHED, S.DONE)]:
        assert sm.transition(ev) is st
    assert sm.state is S.DONE


def test_racing_executes_exactly_one_wins() -> None:
    for _ in range(20):
        sm = MotionStateMachine(initial=S.APPROVED)
        wins: list[bool] = []
        barrier = threading.Barrier(8)

        def go(sm: MotionStateMachine = sm, barrier: threading.Barrier = barrier,
               wins: list[bool] = wins) -> None:
            barrier.wait()
            try:
                sm.transition(E.EXECUTE)
                wins.append(True)
            except IllegalTransition:
                wins.append(False)

        threads = [threading.Thread(target=go) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert wins.count(True) == 1 and sm.state is S.EXECUTING
