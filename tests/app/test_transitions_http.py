"""Every command in every reachable state, over HTTP against the real server.

The legal/illegal table is the state machine's own (``TRANSITIONS``): each HTTP command maps to
one state-machine event, and a command is legal in a state exactly when (state, event) is in
the table. Two commands are not state-machine events, so their rule is written out here from
the service's semantics: a lease renewal is legal only while EXECUTING (with the running
execution's lease), and zone add/delete are accepted in every state (they never change it;
they only make earlier plans stale).

For each state the test checks that every illegal command answers 409 with a reason naming the
state, changes neither the state nor the joints, and is audit-logged as ``refused``; then that
every legal command succeeds and leads where the table says.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from test_service_http import AUTH, Server

from app.motion.state_machine import TRANSITIONS, Event, State

GOAL_A = {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0}
GOAL_B = {"kind": "joints", "j2_deg": -4.0, "j3_deg": 4.0}
FAR_ZONE = {"shape": "sphere", "label": "far", "center_m": [-2.0, -2.0, 0.3], "radius_m": 0.05}

# HTTP command -> the state-machine event it drives (lease/zones are handled separately).
COMMAND_EVENT: dict[str, Event] = {
    "plan": Event.PLAN,
    "approve": Event.APPROVE,
    "execute": Event.EXECUTE,
    "stop": Event.STOP,
    "estop": Event.ESTOP,
    "estop_reset": Event.RESET_ESTOP,
    "fault_reset": Event.RESET_FAULT,
    "acknowledge": Event.ACKNOWLEDGE,
}
ALL_COMMANDS = (*COMMAND_EVENT, "renew", "zone_add", "zone_delete")
NEVER_ISSUED = "0" * 32

# RECOVERY is only ever the state the service starts in after an unclean end (a restart), so a
# running server cannot be driven into it; ACKNOWLEDGE (POST /api/recovery/acknowledge) is
# legal only there, so here it is refused in every state. RECOVERY itself is covered by
# tests/app/test_state_machine.py, tests/app/test_recovery.py and tests/app/test_restart.py.
NOT_OVER_HTTP: frozenset[State] = frozenset({State.RECOVERY})
HTTP_STATES = [s for s in State if s not in NOT_OVER_HTTP]


def is_legal(state: State, command: str) -> bool:
    """Whether ``command`` is legal in ``state`` (the state machine's table, plus the rules
    for the commands that are not events)."""
    if command == "renew":
        return state is State.EXECUTING
    if command in ("zone_add", "zone_delete"):
        return True
    return (state, COMMAND_EVENT[command]) in TRANSITIONS


def test_only_recovery_and_acknowledge_are_left_out() -> None:
    # The skip above must stay exactly that: a new state or event is driven here, or fails.
    assert set(SETUP) == set(HTTP_STATES)
    assert set(Event) - set(COMMAND_EVENT.values()) <= {
        Event.FINISHED, Event.FAULT, Event.RESUME_RECOVERY}  # bridge/internal
    assert {s for (s, e) in TRANSITIONS if e is Event.ACKNOWLEDGE} <= NOT_OVER_HTTP


def test_the_table_has_the_issue_semantics() -> None:
    # A sanity check of the derived table itself: stop and e-stop always accepted, resets only
    # in their latched state, execution only from APPROVED.
    for s in State:
        assert is_legal(s, "stop") and is_legal(s, "estop")
        assert is_legal(s, "estop_reset") == (s is State.ESTOP)
        assert is_legal(s, "fault_reset") == (s is State.FAULT)
        assert is_legal(s, "execute") == (s is State.APPROVED)
        assert is_legal(s, "approve") == (s is State.PLANNED)
    assert {s for s in State if is_legal(s, "plan")} == {
        State.IDLE, State.PLANNED, State.APPROVED, State.DONE, State.STOPPED}


@dataclass
class Ctx:
    """The live server and the ids the commands refer to."""

    srv: Server
    plan: dict = field(default_factory=dict)  # the plan the state refers to (or the last one)
    lease_id: str = NEVER_ISSUED  # the running or last execution's lease
    zone_id: str = ""

    @property
    def c(self) -> httpx.Client:
        return self.srv.client

    def state(self) -> dict:
        r = self.c.get("/api/state")
        assert r.status_code == 200, r.text
        return r.json()

    def wait(self, wanted: set[str], timeout: float = 60.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            st = self.state()
            if st["state"] in wanted or time.monotonic() > deadline:
                return st
            time.sleep(0.05)

    def next_goal(self) -> dict:
        """GOAL_A or GOAL_B, whichever is farther from the middle arm now (never a
        zero-length move)."""
        q = self.state()["positions"]
        now = (math.degrees(q["middle_j2_shoulder"]), math.degrees(q["middle_j3_elbow"]))
        return max((GOAL_A, GOAL_B), key=lambda g: math.dist(now, (g["j2_deg"], g["j3_deg"])))

    def make_plan(self, goal: dict, scale: float = 1.0) -> dict:
        r = self.c.post("/api/plans", json={"arm": "middle", "goal": goal,
                                            "velocity_scale": scale}, headers=AUTH)
        assert r.status_code == 201, r.text
        self.plan = r.json()
        return self.plan

    def approve(self) -> None:
        r = self.c.post(f"/api/plans/{self.plan['id']}/approve",
                        json={"hash": self.plan["hash"]}, headers=AUTH)
        assert r.status_code == 200, r.text

    def execute(self) -> dict:
        r = self.c.post(f"/api/plans/{self.plan['id']}/execute", headers=AUTH)
        assert r.status_code == 202, r.text
        self.lease_id = r.json()["lease_id"]
        return r.json()

    def send(self, command: str) -> httpx.Response:
        """Issue one command with the context's ids (a fresh goal for plan)."""
        c, pid = self.c, self.plan.get("id", "0" * 32)
        if command == "plan":
            return c.post("/api/plans", json={"arm": "middle", "goal": self.next_goal(),
                                              "velocity_scale": 1.0}, headers=AUTH)
        if command == "approve":
            return c.post(f"/api/plans/{pid}/approve",
                          json={"hash": self.plan.get("hash", "0" * 64)}, headers=AUTH)
        if command == "execute":
            return c.post(f"/api/plans/{pid}/execute", headers=AUTH)
        if command == "renew":
            return c.post(f"/api/lease/{self.lease_id}/renew", headers=AUTH)
        if command == "zone_add":
            return c.post("/api/zones", json=FAR_ZONE, headers=AUTH)
        if command == "zone_delete":
            return c.delete(f"/api/zones/{self.zone_id}", headers=AUTH)
        path = {"stop": "/api/stop", "estop": "/api/estop", "estop_reset": "/api/estop/reset",
                "fault_reset": "/api/fault/reset",
                "acknowledge": "/api/recovery/acknowledge"}[command]
        return c.post(path, headers=AUTH)

    def refused_count(self) -> int:
        recs = self.c.get("/api/log", params={"limit": 500}).json()["records"]
        return sum(r["kind"] == "refused" for r in recs)


# -- reaching each state -------------------------------------------------------------------
def _done(ctx: Ctx) -> None:
    """A short motion to DONE."""
    ctx.make_plan(ctx.next_goal())
    ctx.approve()
    ctx.execute()
    assert ctx.wait({"DONE", "FAULT", "STOPPED", "ESTOP"})["state"] == "DONE"


def _idle(ctx: Ctx) -> None:
    # The latch round trip discards the plan: IDLE, with a plan id and an ended lease known.
    assert ctx.send("estop").status_code == 200
    r = ctx.send("estop_reset")
    assert r.status_code == 200, r.text
    if r.json()["state"] == "FAULT":  # a fault latched before the e-stop outlives it
        assert ctx.send("fault_reset").status_code == 200


def _planned(ctx: Ctx) -> None:
    ctx.make_plan(ctx.next_goal())


def _approved(ctx: Ctx) -> None:
    _planned(ctx)
    ctx.approve()


def _executing(ctx: Ctx) -> None:
    # A short move at 1 % of the limits (quick to plan, lasts about 20 s), so it is still
    # running after the whole batch of refused commands; the tests stop it themselves.
    ctx.make_plan(ctx.next_goal(), scale=0.01)
    ctx.approve()
    assert ctx.execute()["duration_s"] > 10


def _stopped(ctx: Ctx) -> None:
    ctx.make_plan(ctx.next_goal(), scale=0.01)
    ctx.approve()
    ctx.execute()
    assert ctx.send("stop").status_code == 200
    assert ctx.wait({"STOPPED", "DONE"})["state"] == "STOPPED"


def _fault(ctx: Ctx) -> None:
    ctx.make_plan(ctx.next_goal())
    ctx.approve()
    ctx.srv.app.state.bridge.inject_fault("joint_stuck", "middle_j2_shoulder")
    ctx.execute()
    st = ctx.wait({"FAULT", "DONE"})
    assert st["state"] == "FAULT" and "middle_j2_shoulder" in st["fault"]
    ctx.srv.app.state.bridge.clear_injected_faults()  # the cause is gone; the latch stays


def _estop(ctx: Ctx) -> None:
    _approved(ctx)
    assert ctx.send("estop").status_code == 200


SETUP: dict[State, Callable[[Ctx], None]] = {
    State.IDLE: _idle, State.PLANNED: _planned, State.APPROVED: _approved,
    State.EXECUTING: _executing, State.DONE: _done, State.STOPPED: _stopped,
    State.FAULT: _fault, State.ESTOP: _estop,
}


@pytest.fixture
def ctx(tmp_path: Path) -> Iterator[Ctx]:
    s = Server(tmp_path)
    yield Ctx(s)
    s.stop()


def _reach(ctx: Ctx, state: State) -> dict:
    """Bring the server to ``state`` (from wherever it is) with a zone to delete."""
    if ctx.lease_id == NEVER_ISSUED:
        _done(ctx)  # history: a plan id and an ended lease exist from now on
    else:  # back to IDLE through the e-stop latch, which every state accepts
        _idle(ctx)
    # The zone comes before the plans: a zone change makes earlier plans stale.
    r = ctx.c.post("/api/zones", json=FAR_ZONE, headers=AUTH)
    assert r.status_code == 201, r.text
    ctx.zone_id = r.json()["id"]
    SETUP[state](ctx)
    st = ctx.state()
    assert st["state"] == state.value, st
    return st


@pytest.mark.parametrize("state", HTTP_STATES, ids=lambda s: s.value)
def test_illegal_commands_are_409_naming_the_state_and_change_nothing(ctx: Ctx,
                                                                      state: State) -> None:
    before = _reach(ctx, state)
    illegal = [cmd for cmd in ALL_COMMANDS if not is_legal(state, cmd)]
    assert illegal, "every state has illegal commands"
    refused0 = ctx.refused_count()
    for cmd in illegal:
        r = ctx.send(cmd)
        assert r.status_code == 409, (state, cmd, r.status_code, r.text)
        body = r.json()
        assert set(body) == {"error", "detail"}
        assert state.value in body["detail"], (state, cmd, body)
        if cmd in COMMAND_EVENT:
            assert body["error"] == "illegal_transition", (state, cmd, body)
        else:
            assert body["error"] == "lease_ended", (state, cmd, body)
        after = ctx.state()
        assert after["state"] == state.value, (cmd, after)
        assert after["latest_plans"] == before["latest_plans"], cmd
        assert after["approved_plan"] == before["approved_plan"], cmd
        assert after["executing_plan"] == before["executing_plan"], cmd
        if state is not State.EXECUTING:  # at rest: not a single joint may have moved
            assert after["positions"] == before["positions"], cmd
            assert not after["moving"]
    # Every refusal is in the audit log (before it was answered).
    assert ctx.refused_count() == refused0 + len(illegal)
    if state is State.EXECUTING:
        assert ctx.send("stop").status_code == 200
        assert ctx.wait({"STOPPED", "DONE", "FAULT"})["state"] == "STOPPED"


def _expected_after(state: State, command: str) -> set[str]:
    if command == "renew" or command.startswith("zone_"):
        return {state.value}
    nxt = TRANSITIONS[(state, COMMAND_EVENT[command])]
    if command == "stop" and state is State.EXECUTING:
        return {State.STOPPED.value}  # after the controlled deceleration
    if command == "execute":
        return {State.EXECUTING.value, State.DONE.value}  # a short move may finish at once
    return {nxt.value}


@pytest.mark.parametrize("state", HTTP_STATES, ids=lambda s: s.value)
def test_every_legal_command_succeeds(ctx: Ctx, state: State) -> None:
    legal = [cmd for cmd in ALL_COMMANDS if is_legal(state, cmd)]
    codes = {"plan": 201, "execute": 202, "zone_add": 201}
    for cmd in legal:  # each command starts from exactly ``state``
        _reach(ctx, state)
        r = ctx.send(cmd)
        assert r.status_code == codes.get(cmd, 200), (state, cmd, r.text)
        wanted = _expected_after(state, cmd)
        st = ctx.wait(wanted, timeout=30) if cmd in ("stop", "execute") else ctx.state()
        assert st["state"] in wanted, (state, cmd, st["state"])
        if cmd == "renew":
            assert r.json()["lease_id"] == ctx.lease_id and r.json()["renewals"] == 1
        if cmd == "zone_delete":
            assert r.json()["id"] == ctx.zone_id
        if cmd == "execute":  # let it finish before the next round
            assert ctx.wait({"DONE"}, timeout=30)["state"] == "DONE"


def test_fresh_idle_unknown_ids_are_404_not_409(ctx: Ctx) -> None:
    # At start-up nothing exists yet: references to plans and leases are "not found".
    assert ctx.state()["state"] == "IDLE"
    for cmd, code in (("approve", "plan_not_found"), ("execute", "plan_not_found"),
                      ("renew", "lease_not_found"), ("zone_delete", "zone_not_found")):
        ctx.zone_id = "f" * 32
        r = ctx.send(cmd)
        assert r.status_code == 404 and r.json()["error"] == code, (cmd, r.text)
    assert ctx.state()["state"] == "IDLE"


def test_fault_reset_is_refused_while_the_cause_persists(ctx: Ctx) -> None:
    bridge = ctx.srv.app.state.bridge
    bridge.inject_fault("drive_dropout", "left_j3_elbow")  # trips on the next control tick
    st = ctx.wait({"FAULT"}, timeout=10)
    assert st["state"] == "FAULT" and "left_j3_elbow" in st["fault"]
    r = ctx.send("fault_reset")
    assert r.status_code == 409 and r.json()["error"] == "bridge_refused"
    assert "left_j3_elbow" in r.json()["detail"]
    assert ctx.state()["state"] == "FAULT"
    bridge.clear_injected_faults()
    r = ctx.send("fault_reset")
    assert r.status_code == 200 and r.json()["state"] == "IDLE"


@pytest.mark.parametrize("order", ["fault_then_estop", "estop_then_fault"])
def test_a_fault_outlives_an_estop_reset(ctx: Ctx, order: str) -> None:
    # The e-stop latch dominates a fault while it is set, but releasing it must not hide the
    # fault: the service goes back to FAULT (not IDLE) and refuses to plan until fault reset.
    bridge = ctx.srv.app.state.bridge
    if order == "estop_then_fault":
        assert ctx.send("estop").status_code == 200
    bridge.inject_fault("drive_dropout", "right_j2_shoulder")
    deadline = time.monotonic() + 10
    while not bridge.faults():
        assert time.monotonic() < deadline, "the injected fault never latched"
        time.sleep(0.02)
    if order == "fault_then_estop":
        assert ctx.wait({"FAULT"}, timeout=10)["state"] == "FAULT"
        assert ctx.send("estop").status_code == 200
    bridge.clear_injected_faults()  # the cause is gone; the fault stays latched
    assert ctx.state()["state"] == "ESTOP"
    r = ctx.send("estop_reset")
    assert r.status_code == 200 and r.json()["state"] == "FAULT", r.text
    st = ctx.state()
    assert st["state"] == "FAULT" and "right_j2_shoulder" in st["fault"]
    r = ctx.send("plan")
    assert r.status_code == 409 and "FAULT" in r.json()["detail"], r.text
    r = ctx.send("fault_reset")
    assert r.status_code == 200 and r.json()["state"] == "IDLE"
    assert ctx.send("plan").status_code == 201
