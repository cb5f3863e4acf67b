"""The motion service's state machine: plan -> approve -> execute -> done, with stop and e-stop.

Every (state, event) pair is either in TRANSITIONS (legal, with its next state) or illegal:
``transition()`` then raises IllegalTransition whose message names the state, the event and
what has to happen first. STOP and ESTOP are legal in every state (they are always accepted);
a STOP that has nothing to stop leaves the state as it is, except that it withdraws an approval
(APPROVED -> PLANNED), so a plan is never left armed after the operator pressed stop.

RECOVERY is only ever an initial state: the service starts in it when the previous run ended
uncleanly (app/service/recovery.py). Nothing can be planned, approved or executed until the
operator acknowledges it (ACKNOWLEDGE -> IDLE); stop, e-stop and faults are accepted as in
every other state.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from app.errors import AppError


class State(StrEnum):
    """Motion states."""

    IDLE = "IDLE"
    PLANNED = "PLANNED"
    APPROVED = "APPROVED"
    EXECUTING = "EXECUTING"
    DONE = "DONE"
    STOPPED = "STOPPED"
    FAULT = "FAULT"
    ESTOP = "ESTOP"
    RECOVERY = "RECOVERY"  # started after an unclean end; waits for the operator's acknowledgement


class Event(StrEnum):
    """Events that drive the state machine.

    PLAN, APPROVE, EXECUTE, STOP, ESTOP, RESET_ESTOP, RESET_FAULT and ACKNOWLEDGE come
    from the operator; FINISHED and FAULT come from the robot bridge.
    """

    PLAN = "plan"  # a new plan was made (it replaces any earlier plan or approval)
    APPROVE = "approve"  # the operator approved the current plan
    EXECUTE = "execute"  # the approved plan started moving
    FINISHED = "finished"  # the bridge reached the trajectory's goal
    STOP = "stop"  # controlled stop (operator, or the presence lease ran out)
    ESTOP = "estop"  # emergency stop, latched
    FAULT = "fault"  # the bridge reported a fault, latched
    RESET_ESTOP = "reset_estop"  # the operator released the e-stop latch
    RESET_FAULT = "reset_fault"  # the operator cleared the fault
    ACKNOWLEDGE = "acknowledge"  # the operator checked the robot after an unclean end
    RESUME_RECOVERY = "resume_recovery"  # a reset ended an e-stop/fault that interrupted it


class IllegalTransition(AppError, RuntimeError):
    """An event that is not allowed in the current state.

    Attributes:
        state: The state the machine was in (unchanged).
        event: The refused event.
        reason: Why, and what has to happen first.
    """

    def __init__(self, state: State, event: Event, reason: str) -> None:
        self.state = state
        self.event = event
        self.reason = reason
        super().__init__(f"event {event.value!r} is illegal in state {state.value}: {reason}")


S, E = State, Event
_log = logging.getLogger(__name__)

TRANSITIONS: dict[tuple[State, Event], State] = {
    # plan: from any state in which nothing moves and nothing is latched
    **{(s, E.PLAN): S.PLANNED for s in (S.IDLE, S.PLANNED, S.APPROVED, S.DONE, S.STOPPED)},
    (S.PLANNED, E.APPROVE): S.APPROVED,
    (S.APPROVED, E.EXECUTE): S.EXECUTING,
    (S.EXECUTING, E.FINISHED): S.DONE,
    # stop: always accepted
    (S.EXECUTING, E.STOP): S.STOPPED,
    (S.APPROVED, E.STOP): S.PLANNED,
    **{(s, E.STOP): s
       for s in (S.IDLE, S.PLANNED, S.DONE, S.STOPPED, S.FAULT, S.ESTOP, S.RECOVERY)},
    # e-stop: always accepted, from everywhere
    **{(s, E.ESTOP): S.ESTOP for s in State},
    # faults latch from everywhere; during an e-stop the e-stop latch dominates
    **{(s, E.FAULT): S.FAULT for s in State if s is not S.ESTOP},
    (S.ESTOP, E.FAULT): S.ESTOP,
    (S.ESTOP, E.RESET_ESTOP): S.IDLE,
    (S.FAULT, E.RESET_FAULT): S.IDLE,
    # after an unclean end: nothing moves until the operator acknowledged it
    (S.RECOVERY, E.ACKNOWLEDGE): S.IDLE,
    # the service only: an e-stop or fault that interrupted a pending recovery was reset, and
    # the unclean end still waits for its acknowledgement
    (S.IDLE, E.RESUME_RECOVERY): S.RECOVERY,
}
"""(state, event) -> next state, for every legal pair; every other pair is illegal."""

_NEEDS: dict[Event, str] = {
    E.PLAN: "planning needs a robot at rest with no latched fault or e-stop and no pending "
            "recovery",
    E.APPROVE: "only a PLANNED plan can be approved",
    E.EXECUTE: "only an APPROVED plan can be executed",
    E.FINISHED: "only an EXECUTING motion can finish",
    E.RESET_ESTOP: "there is no latched e-stop to reset",
    E.RESET_FAULT: "there is no latched fault to reset",
    E.ACKNOWLEDGE: "there is no recovery to acknowledge",
    E.RESUME_RECOVERY: "only a reset back to IDLE can resume a pending recovery",
}

_HINT: dict[State, str] = {
    S.IDLE: "there is no plan; plan first",
    S.PLANNED: "the plan is not approved yet; approve it first",
    S.APPROVED: "the plan is approved but not executing",
    S.EXECUTING: "a motion is running; stop it or wait until it is DONE",
    S.DONE: "the last motion is DONE; plan again",
    S.STOPPED: "the last motion was STOPPED; plan again",
    S.FAULT: "a fault is latched; clear its cause and reset the fault first",
    S.ESTOP: "the e-stop is latched; reset the e-stop first",
    S.RECOVERY: "the previous run ended uncleanly; check the robot and acknowledge the "
                "recovery first",
}


def illegal_reason(state: State, event: Event) -> str:
    """The reason an illegal (state, event) pair is refused; it names both."""
    return f"{_NEEDS[event]}, but the state is {state.value} ({_HINT[state]})"


@dataclass(frozen=True)
class Snapshot:
    """The machine's state with the event and reason that led to it.

    Attributes:
        state: The current state.
        event: The event that entered it, or None for the initial state.
        reason: Why (e.g. "presence lease expired", or for an initial RECOVERY what the
            previous run left behind), or "".
        since: time.monotonic() [s] at which the state was entered.
    """

    state: State
    event: Event | None
    reason: str
    since: float


class MotionStateMachine:
    """Thread-safe state machine over TRANSITIONS (one lock around read-check-write)."""

    def __init__(self, initial: State = State.IDLE, reason: str = "") -> None:
        """Start in ``initial`` (RECOVERY after an unclean end, with ``reason`` saying why)."""
        self._lock = threading.Lock()
        self._snap = Snapshot(State(initial), None, reason, time.monotonic())
        self._observers: list[Callable[[Snapshot, Snapshot], None]] = []

    def add_observer(self, observer: Callable[[Snapshot, Snapshot], None]) -> None:
        """Call ``observer(old, new)`` after every transition (on the caller's thread, outside
        the machine's lock; keep it short). An observer that raises is logged and ignored."""
        self._observers.append(observer)

    @property
    def state(self) -> State:
        """The current state."""
        with self._lock:
            return self._snap.state

    def snapshot(self) -> Snapshot:
        """The current state with the event and reason that entered it."""
        with self._lock:
            return self._snap

    def can(self, event: Event | str) -> bool:
        """True when ``event`` is legal in the current state."""
        with self._lock:
            return (self._snap.state, Event(event)) in TRANSITIONS

    def transition(self, event: Event | str, reason: str = "") -> State:
        """Apply ``event``; returns the new state.

        Args:
            event: An Event (or its string value).
            reason: Why, recorded in the snapshot (e.g. the fault's reason).

        Raises:
            IllegalTransition: the event is not allowed in the current state; the state is
                unchanged.
            ValueError: ``event`` is not an Event value.
        """
        ev = Event(event)
        with self._lock:
            cur = self._snap.state
            try:
                new = TRANSITIONS[(cur, ev)]
            except KeyError:
                raise IllegalTransition(cur, ev, illegal_reason(cur, ev)) from None
            old = self._snap
            self._snap = snap = Snapshot(new, ev, reason, time.monotonic())
        for observer in list(self._observers):
            try:
                observer(old, snap)
            except Exception:  # an observer (e.g. telemetry) must never break a transition
                _log.exception("state observer %r failed", observer)
        return new
