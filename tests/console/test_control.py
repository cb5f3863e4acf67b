"""Tests for app/console/control.py's ControlArbiter: take, release, request, grant, refuse,
and the hand-over once the holder has been gone for the set time (a fake clock: no waiting)."""

from __future__ import annotations

import math
import threading

import pytest

from app.console.control import ControlArbiter, ControlRequest, NotInControl


def _arbiter() -> tuple[ControlArbiter, list[tuple[int | None, int | None]]]:
    changes: list[tuple[int | None, int | None]] = []
    return ControlArbiter(on_change=lambda a, b: changes.append((a, b)),
                          describe=lambda c: f"person {c}"), changes


def test_take_only_when_free_and_release_only_by_the_holder() -> None:
    a, changes = _arbiter()
    assert a.take(1) and a.take(1)
    assert not a.take(2)
    assert not a.release(2)
    assert a.release(1) and a.holder is None
    assert changes == [(None, 1), (1, None)]


def test_a_request_when_nobody_holds_control_takes_it() -> None:
    a, changes = _arbiter()
    assert a.request(4) == "taken" and a.holder == 4
    assert a.request(4) == "holder"
    assert changes == [(None, 4)]


def test_a_request_waits_for_the_holder_who_grants_it() -> None:
    a, changes = _arbiter()
    a.take(1)
    assert a.request(2, now=10.0) == "asked"
    assert a.pending == ControlRequest(2, 10.0)
    assert a.request(2) == "waiting"
    assert a.request(3) == "busy"  # one request at a time
    assert a.grant(2) is None  # only the holder grants
    assert a.grant(1) == 2
    assert a.holder == 2 and a.pending is None
    assert changes == [(None, 1), (1, 2)]


def test_a_refused_request_leaves_control_where_it_was() -> None:
    a, changes = _arbiter()
    a.take(1)
    a.request(2)
    assert a.refuse(2) is None  # not the holder
    assert a.refuse(1) == 2
    assert a.holder == 1 and a.pending is None
    assert a.refuse(1) is None and a.grant(1) is None  # nothing left to answer
    assert changes == [(None, 1)]


def test_release_drops_the_request_and_a_leaving_requester_withdraws() -> None:
    a, _ = _arbiter()
    a.take(1)
    a.request(2)
    assert a.release(1) and a.pending is None and a.holder is None
    a.take(1)
    a.request(3)
    assert not a.withdraw(2)
    assert a.withdraw(3) and a.pending is None


def test_control_passes_only_after_the_holder_has_been_gone_for_the_set_time() -> None:
    a, changes = _arbiter()
    silent = {1: 0.0}
    a.take(1)
    assert a.pass_if_absent(silent.get, 10.0) is None  # nobody asked
    a.request(2)
    for s in (0.0, 0.5, 9.99):
        silent[1] = s
        assert a.pass_if_absent(silent.get, 10.0) is None
        assert a.holder == 1
    silent[1] = 10.0
    assert a.pass_if_absent(silent.get, 10.0) == 2
    assert a.holder == 2 and a.pending is None
    silent[2] = math.inf  # the new holder vanishes at once: nothing waits, nothing passes
    assert a.pass_if_absent(silent.get, 10.0) is None
    assert changes == [(None, 1), (1, 2)]


def test_check_names_the_holder() -> None:
    a, _ = _arbiter()
    with pytest.raises(NotInControl, match="nobody holds control"):
        a.check(1)
    a.take(7)
    a.check(7)
    with pytest.raises(NotInControl, match="person 7 holds control"):
        a.check(3)
    with pytest.raises(NotInControl):
        a.check(None)


def test_racing_requests_leave_one_holder_and_one_request() -> None:
    a, _ = _arbiter()
    outcomes: list[str] = []
    lock = threading.Lock()
    start = threading.Barrier(16)

    def ask(cid: int) -> None:
        start.wait()
        r = a.request(cid)
        with lock:
            outcomes.append(r)

    threads = [threading.Thread(target=ask, args=(c,)) for c in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(outcomes).count("taken") == 1 and outcomes.count("asked") == 1
    assert outcomes.count("busy") == 14
    assert a.pending is not None and a.pending.requester != a.holder
