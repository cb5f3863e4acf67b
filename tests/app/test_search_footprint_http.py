"""GET /api/plans/{id}/search against the real server (uvicorn on a free port, over HTTP):
the footprint of the planner's search, decoded and checked against the plan itself."""

from __future__ import annotations

import base64
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from live_server import Server

from app.service.options import ServiceOptions
from robot_description.presets import PAPER_TARGET_DEG

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
TARGET = {"kind": "joints", "j2_deg": PAPER_TARGET_DEG[0], "j3_deg": PAPER_TARGET_DEG[1]}
SMALL = {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0}  # a short, direct move


@pytest.fixture
def srv(tmp_path: Path) -> Iterator[Server]:
    s = Server(tmp_path, TOKEN)
    yield s
    s.stop()


def _plan(srv: Server, goal: dict) -> dict:
    r = srv.client.post("/api/plans", json={"arm": "middle", "goal": goal,
                                            "velocity_scale": 1.0}, headers=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


def _expanded(body: dict) -> np.ndarray:
    n1, n2 = body["shape"]
    raw = np.frombuffer(base64.b64decode(body["expanded"]), dtype=np.uint8)
    assert raw.size == math.ceil(n1 * n2 / 8)
    return np.unpackbits(raw, count=n1 * n2).reshape(n1, n2).astype(bool)


def _cell_of(body: dict, q_deg: list[float]) -> tuple[int, int]:
    r = body["resolution_deg"]
    return (math.floor((q_deg[0] - body["theta1_range_deg"][0]) / r),
            math.floor((q_deg[1] - body["theta2_range_deg"][0]) / r))


def test_the_footprint_of_a_searched_plan(srv: Server) -> None:
    plan = _plan(srv, TARGET)
    assert plan["planner"]["expanded"] > 0  # the straight motion collides: a search ran
    r = srv.client.get(f"/api/plans/{plan['id']}/search")  # an open read: no token
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["plan_id"] == plan["id"] and body["arm"] == "middle"
    assert body["encoding"] == "packbits-msb-row-major-base64"
    assert body["resolution_deg"] == plan["planner"]["resolution_deg"]
    assert body["clearance_mm"] == plan["clearance_margin_mm"]
    n1, n2 = body["shape"]
    lo1, hi1 = body["theta1_range_deg"]
    lo2, hi2 = body["theta2_range_deg"]
    assert hi1 - lo1 == pytest.approx(n1 * body["resolution_deg"])
    assert hi2 - lo2 == pytest.approx(n2 * body["resolution_deg"])
    expanded = _expanded(body)
    assert int(expanded.sum()) == body["expanded_count"] > 0
    assert body["expanded_count"] <= body["expanded_total"] == plan["planner"]["expanded"]
    path = np.array(body["path_cells"])
    assert body["path_count"] == len(path) > 0
    assert expanded[path[:, 0], path[:, 1]].all()  # the path runs through expanded cells
    assert np.abs(np.diff(path, axis=0)).max() == 1  # 8-neighbour steps
    # The corridor joins the plan's own ends: the polyline starts in the start's cell and
    # ends in the goal's, and passes the cell of every waypoint of path_deg.
    poly = [tuple(c) for c in body["polyline_cells"]]
    assert body["polyline_count"] == len(poly) == len(set(poly)) > 0
    assert poly[0] == _cell_of(body, plan["path_deg"][0])
    assert poly[-1] == _cell_of(body, plan["path_deg"][-1])
    assert {_cell_of(body, q) for q in plan["path_deg"]} <= set(poly)
    # Near the start and goal the search path and the polyline meet.
    start, goal = np.array(poly[0]), np.array(poly[-1])
    assert np.abs(path[0] - start).max() <= 6 and np.abs(path[-1] - goal).max() <= 6


def test_a_direct_plan_has_a_corridor_and_no_expansions(srv: Server) -> None:
    plan = _plan(srv, SMALL)
    body = srv.client.get(f"/api/plans/{plan['id']}/search").json()
    if plan["planner"]["expanded"] == 0:  # the straight motion was free
        assert body["expanded_count"] == 0 and not _expanded(body).any()
        assert body["path_cells"] == [] and body["path_count"] == 0
    assert body["polyline_count"] >= 2


def test_unknown_plan_is_404_and_a_bad_id_422(srv: Server) -> None:
    r = srv.client.get("/api/plans/0123abcd/search")
    assert r.status_code == 404 and r.json()["error"] == "plan_not_found"
    r = srv.client.get("/api/plans/not-hex/search")
    assert r.status_code == 422


def test_only_the_latest_plans_keep_their_footprint(tmp_path: Path) -> None:
    s = Server(tmp_path, TOKEN, service_options=ServiceOptions(search_footprints=1))
    try:
        first = _plan(s, SMALL)
        assert s.client.get(f"/api/plans/{first['id']}/search").status_code == 200
        second = _plan(s, TARGET)
        r = s.client.get(f"/api/plans/{first['id']}/search")
        assert r.status_code == 409, r.text
        assert r.json()["error"] == "footprint_unavailable"
        assert "only the latest 1 plans" in r.json()["detail"]
        assert s.client.get(f"/api/plans/{first['id']}").status_code == 200  # the plan stays
        assert s.client.get(f"/api/plans/{second['id']}/search").status_code == 200
    finally:
        s.stop()


def test_a_service_that_records_none_says_so(tmp_path: Path) -> None:
    s = Server(tmp_path, TOKEN, service_options=ServiceOptions(search_footprints=0))
    try:
        plan = _plan(s, TARGET)
        r = s.client.get(f"/api/plans/{plan['id']}/search")
        assert r.status_code == 409 and r.json()["error"] == "footprint_unavailable"
        assert "records no search footprints" in r.json()["detail"]
    finally:
        s.stop()
