"""Stop and e-stop without the service: the front door's stand-in for MotionService.

The stop routes (app.api.routes.safety ``stop_router``) call ``act_*`` on the event loop and
``record_*`` on a safety thread, on whatever ``app.state.service`` is. In the front door that
is a :class:`FrontDoorDesk`:

* ``act_stop`` / ``act_estop``: one tagged request on the front door's own pipe to the control
  process (app.control.core ``_serve_front_door``), answered by a thread there that does
  nothing else: (a motion was running, its execution id).
* ``record_stop`` / ``record_estop``: the ``stop`` / ``estop`` record in the audit log through
  the front door's own connection to it (SQLite serialises the writers of the two processes),
  durable before the answer; then a notice to the service, which settles its state machine
  and withdraws approvals (``MotionService.settle_stop``) on its own time. Safety never
  waits for that: the control process refuses any execute approved before a stop (its stop
  count).

The answer's ``state`` is the state the service's machine reaches with that stop, computed
from the last state the service reported (a notice on every transition) with the same
transition table (app.motion.state_machine).
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from app.audit import AuditLog
from app.motion.state_machine import TRANSITIONS, Event, State
from app.service import errors as err
from app.service.results import CommandOutcome as CommandResult

log = logging.getLogger(__name__)

REPLY_TIMEOUT_S = 1.0
"""Longest wait for the control process's answer to a stop [s] (as the service's)."""


class FrontDoorDesk:
    """Stop and e-stop for the front door's routes.

    Args:
        link: The front door's pipe end to the control process (tagged requests).
        audit: The front door's own AuditLog on the service's file.
        notify: Sends a notice to the service (False when it could not be sent).
    """

    def __init__(self, link: Connection, audit: AuditLog,
                 notify: Callable[[dict[str, Any]], bool]) -> None:
        self._link = link
        self.audit = audit
        self._notify = notify
        self._lock = threading.Lock()
        self._tags = itertools.count(1)
        self._state = State.IDLE
        self._drain()

    # -- the service's state, as it reports it ----------------------------------------------
    def note_state(self, value: str) -> None:
        """The service's state machine entered ``value``."""
        try:
            self._state = State(value)
        except ValueError:
            log.error("front door: unknown state %r from the service", value)

    @property
    def service_state(self) -> State:
        """The last state the service reported."""
        return self._state

    # -- act -------------------------------------------------------------------------------
    def act_stop(self) -> tuple[bool, int]:
        """The controlled stop itself: (a motion was running, its execution id or 0)."""
        return self._call("stop", "the stop")

    def act_estop(self) -> tuple[bool, int]:
        """The e-stop itself: (a motion was running, its execution id or 0)."""
        return self._call("estop", "the e-stop")

    def _drain(self) -> None:
        """Drop replies a front door that died before us left in the pipe."""
        try:
            while self._link.poll(0):
                self._link.recv()
        except (EOFError, OSError):
            pass

    def _call(self, op: str, what: str) -> tuple[bool, int]:
        with self._lock:
            tag = next(self._tags)
            try:
                self._link.send((tag, op))
                while True:
                    if not self._link.poll(REPLY_TIMEOUT_S):
                        raise err.ControlUnavailable(
                            f"{what} could not reach the robot: the control process did not "
                            f"answer within {REPLY_TIMEOUT_S:g} s")
                    got_tag, reply = self._link.recv()
                    if got_tag == tag:
                        break
            except (EOFError, OSError) as exc:
                raise err.ControlUnavailable(f"{what} could not reach the robot: the control "
                                             f"process is gone ({type(exc).__name__})") from None
        if reply[0] != "ok":
            raise err.ControlUnavailable(f"{what} could not reach the robot: {reply[2]}")
        running, execution_id = reply[1]
        return bool(running), int(execution_id)

    # -- record ----------------------------------------------------------------------------
    def record_stop(self, client: str, acted: tuple[bool, int]) -> CommandResult:
        """Log the stop ``act_stop`` made, tell the service; the answer."""
        moving = acted[0]
        self.audit.append("stop", client=client, detail={
            "during_execution": moving, "state": self._state.value, "via": "front_door"})
        self._tell("stop", client, acted)
        # While a motion runs the service stays EXECUTING until it has ended (at rest).
        state = self._state if moving else TRANSITIONS.get((self._state, Event.STOP),
                                                           self._state)
        return CommandResult(state=state.value,
                             detail="decelerating to rest" if moving else "nothing moving")

    def record_estop(self, client: str, acted: tuple[bool, int]) -> CommandResult:
        """Log the e-stop ``act_estop`` made, tell the service; the answer."""
        self.audit.append("estop", client=client, detail={
            "state": self._state.value, "during_execution": acted[0], "via": "front_door"})
        self._tell("estop", client, acted)
        return CommandResult(state=TRANSITIONS[(self._state, Event.ESTOP)].value,
                             detail="all arms halted, latched")

    def _tell(self, kind: str, client: str, acted: tuple[bool, int]) -> None:
        if not self._notify({"kind": kind, "client": client, "moving": acted[0],
                             "execution_id": acted[1]}):
            # The robot stopped and the record is written; the service catches up from the
            # control process's flags (the e-stop latch) when it reads the state.
            log.warning("front door: could not tell the service about the %s", kind)
