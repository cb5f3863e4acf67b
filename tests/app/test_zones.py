"""Keep-out zones over the real server (uvicorn in a thread, httpx), see test_service_http.py."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import trimesh
from test_service_http import AUTH, SMALL, TOKEN, Server, _approve, _plan, _state

from robot_description.kinematics import forward_kinematics
from robot_description.meshes import robot_link_meshes

FAR = {"shape": "sphere", "label": "far away", "center_m": [-2.0, -2.0, 0.3], "radius_m": 0.05}


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("zones"))
    yield s
    s.stop()


@pytest.fixture
def c(srv: Server) -> Iterator[httpx.Client]:
    yield srv.client
    for z in srv.client.get("/api/zones").json()["zones"]:  # leave no zone behind
        assert srv.client.delete(f"/api/zones/{z['id']}", headers=AUTH).status_code == 200


def _zones(c: httpx.Client) -> list[dict]:
    r = c.get("/api/zones")
    assert r.status_code == 200
    return r.json()["zones"]


def _add(c: httpx.Client, zone: dict) -> dict:
    r = c.post("/api/zones", json=zone, headers=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


def _zone_log(c: httpx.Client) -> list[dict]:
    recs = c.get("/api/log", params={"limit": 500}).json()["records"]
    return [r for r in reversed(recs) if r["kind"] == "zone"]


def test_add_list_delete_are_audit_logged(c: httpx.Client) -> None:
    before = len(_zone_log(c))
    box = _add(c, {"shape": "box", "label": "table", "center_m": [0.6, 0.0, 0.4],
                   "size_m": [0.8, 0.5, 0.05], "yaw_deg": 15.0})
    sphere = _add(c, FAR)
    assert len(box["id"]) == 32 and box["zone"]["shape"] == "box"
    assert box["zone"]["size_m"] == [0.8, 0.5, 0.05] and box["zone"]["yaw_deg"] == 15.0
    assert [z["id"] for z in _zones(c)] == [box["id"], sphere["id"]]
    r = c.delete(f"/api/zones/{box['id']}", headers=AUTH)
    assert r.status_code == 200 and r.json() == box
    assert [z["id"] for z in _zones(c)] == [sphere["id"]]
    r = c.delete(f"/api/zones/{box['id']}", headers=AUTH)
    assert r.status_code == 404 and r.json()["error"] == "zone_not_found"
    log = _zone_log(c)[before:]
    assert [(r["detail"]["action"], r["detail"]["id"]) for r in log] == [
        ("add", box["id"]), ("add", sphere["id"]), ("delete", box["id"])]
    assert log[0]["client"] == "pytest" and log[0]["detail"]["zone"]["label"] == "table"


@pytest.mark.parametrize("body", [
    {"shape": "box", "center_m": [0, 0, 0], "size_m": [0.1, -0.1, 0.1]},
    {"shape": "box", "center_m": [0, 0, 0], "size_m": [0.1, 0.0, 0.1]},
    {"shape": "box", "center_m": [0, 0, 0], "size_m": [3.5, 0.1, 0.1]},
    {"shape": "box", "center_m": [0, 0, 4.0], "size_m": [0.1, 0.1, 0.1]},
    {"shape": "box", "center_m": [0, 0], "size_m": [0.1, 0.1, 0.1]},
    {"shape": "cylinder", "center_m": [0, 0, 0], "radius_m": 0.1},
    {"shape": "cylinder", "center_m": [0, 0, 0], "radius_m": -0.1, "height_m": 0.1},
    {"shape": "sphere", "center_m": [0, 0, 0], "radius_m": 2.0},
    {"shape": "sphere", "center_m": [0, 0, 0], "radius_m": 0.1, "colour": "red"},
    {"shape": "cone", "center_m": [0, 0, 0], "radius_m": 0.1},
    {"center_m": [0, 0, 0], "radius_m": 0.1},
    '{"shape": "sphere", "center_m": [0, 0, NaN], "radius_m": 0.1}',
    '{"shape": "sphere", "center_m": [0, 0, 0], "radius_m": Infinity}',
    "not json",
])
def test_bad_zone_is_422_and_adds_nothing(c: httpx.Client, body: dict | str) -> None:
    if isinstance(body, str):
        r = c.post("/api/zones", content=body,
                   headers={**AUTH, "Content-Type": "application/json"})
    else:
        r = c.post("/api/zones", json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    assert r.json()["error"] == "invalid_input"
    assert _zones(c) == []


def test_zone_changes_need_the_token(c: httpx.Client) -> None:
    kept = _add(c, FAR)
    n_log = len(_zone_log(c))
    r = c.post("/api/zones", json=FAR)
    assert r.status_code == 401 and r.json()["error"] == "unauthorized"
    r = c.post("/api/zones", json=FAR, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 403
    r = c.delete(f"/api/zones/{kept['id']}")
    assert r.status_code == 401
    r = c.delete(f"/api/zones/{kept['id']}", headers={"Authorization": f"Basic {TOKEN}"})
    assert r.status_code in (401, 403)
    assert [z["id"] for z in _zones(c)] == [kept["id"]]  # reads are open, nothing changed
    assert len(_zone_log(c)) == n_log


# -- a keep-out zone across the route: the detour, checked independently in 3D --------------
DETOUR_GOAL = {"kind": "joints", "j2_deg": -40.0, "j3_deg": 40.0}
"""A goal the middle arm reaches from the start on a straight joint-space segment (no zone)."""
ZONE_RADIUS = 0.02  # [m] a retractor; small enough that bending the elbow passes it
ZONE_HEIGHT = 0.10  # [m] centred on the tool's height: it spans the arm's links
MAX_STEP_DEG = 0.1  # densify the trajectory to at most this joint step between checks
N2, N3 = "middle_j2_shoulder", "middle_j3_elbow"


class _ArmVsCylinder:
    """The middle arm's links that J2 and J3 carry against a vertical cylinder, in 3D.

    Independent of the planner and of the service's zone code: robot_description's forward
    kinematics and link meshes, a CollisionManager of its own, and the cylinder as a polygon
    prism that circumscribes it (so "no contact" with the prism means none with the cylinder).
    """

    def __init__(self, srv: Server, c: httpx.Client) -> None:
        service = srv.app.state.service
        self.params = service.params
        self.base = {**_state(c)["positions"], **service.passive_state}
        self.meshes = {k: m for k, m in robot_link_meshes(self.params).items()
                       if k.startswith("middle_") and k not in ("middle_base", "middle_carriage")}
        self.manager = trimesh.collision.CollisionManager()
        for name, mesh in self.meshes.items():
            self.manager.add_object(name, mesh)
        self.zone: dict | None = None
        self.prism: trimesh.Trimesh | None = None

    def set_cylinder(self, zone: dict) -> None:
        sides = 64
        T = np.eye(4)
        T[:3, 3] = zone["center_m"]
        self.zone = zone
        self.prism = trimesh.creation.cylinder(
            radius=zone["radius_m"] / math.cos(math.pi / sides), height=zone["height_m"],
            sections=sides, transform=T)

    def frames(self, joints: dict[str, float]) -> dict[str, np.ndarray]:
        return forward_kinematics(self.params, {**self.base, **joints})

    def tool(self, joints: dict[str, float]) -> np.ndarray:
        return self.frames(joints)["middle_tool"][:3, 3]

    def distance(self, joints: dict[str, float]) -> float:
        """Smallest distance [m] from the moving links to the cylinder; <= 0 when touching."""
        assert self.prism is not None
        frames = self.frames(joints)
        for name in self.meshes:
            self.manager.set_transform(name, frames[name])
        if self.manager.in_collision_single(self.prism):
            return 0.0
        return float(self.manager.min_distance_single(self.prism))


def _rows(traj: dict) -> list[dict[str, float]]:
    """The trajectory's samples as joint dicts [rad, m], densified linearly (the trajectory is
    straight in joint space between samples) to steps of at most MAX_STEP_DEG."""
    names, units = traj["joint_names"], traj["units"]
    rows = np.array(traj["positions"], dtype=float)
    rad = np.where(np.array(units) == "deg", math.pi / 180, 1.0)
    out: list[dict[str, float]] = []
    for a, b in itertools.pairwise(rows):
        n = max(1, math.ceil(float(np.max(np.abs(b - a)[np.array(units) == "deg"])) /
                             MAX_STEP_DEG))
        for t in np.arange(n) / n:
            out.append(dict(zip(names, (a + t * (b - a)) * rad, strict=True)))
    out.append(dict(zip(names, rows[-1] * rad, strict=True)))
    return out


def _trajectory(c: httpx.Client, plan: dict) -> dict:
    r = c.get(f"/api/plans/{plan['id']}/trajectory", params={"max_samples": 5000})
    assert r.status_code == 200, r.text
    traj = r.json()
    # Every sample came back (none decimated away): dense in time, first and last at rest.
    assert len(traj["times_s"]) == plan["trajectory"]["n_samples"]
    assert traj["times_s"][0] == 0.0
    assert traj["times_s"][-1] == pytest.approx(plan["trajectory"]["duration_s"])
    return traj


def _midpoint_of_tool_path(arm: _ArmVsCylinder, rows: list[dict[str, float]]) -> np.ndarray:
    """The point halfway (by arc length) along the tool's path in 3D."""
    pts = np.array([arm.tool(q) for q in rows[::5]] + [arm.tool(rows[-1])])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return pts[int(np.searchsorted(cum, cum[-1] / 2))]


def test_zone_on_the_direct_route_forces_a_detour_that_never_enters_it(tmp_path: Path) -> None:
    srv = Server(tmp_path)  # its own server: this test moves the arm
    try:
        _detour(srv)
    finally:
        srv.stop()


def _detour(srv: Server) -> None:
    c = srv.client
    arm = _ArmVsCylinder(srv, c)
    # 1. The zone-free plan: a single straight segment (the direct route).
    direct = _plan(c, DETOUR_GOAL)
    assert len(direct["path_deg"]) == 2, direct["path_deg"]
    direct_rows = _rows(_trajectory(c, direct))
    # 2. A thin cylinder standing on the midpoint of the tool's zone-free path.
    mid = _midpoint_of_tool_path(arm, direct_rows)
    zone = {"shape": "cylinder", "label": "retractor", "center_m": [float(v) for v in mid],
            "radius_m": ZONE_RADIUS, "height_m": ZONE_HEIGHT}
    arm.set_cylinder(zone)
    d_direct = [arm.distance(q) for q in direct_rows[::4]]
    assert min(d_direct) == 0.0, "the zone must block the direct route"
    # Start and goal well clear of the zone, so that a detour can exist.
    assert arm.distance(direct_rows[0]) > 0.01 and arm.distance(direct_rows[-1]) > 0.01
    zone_id = _add(c, zone)["id"]
    # 3. With the zone: the plan succeeds (a detour exists), differs, and passes its 3D check.
    r = c.post("/api/plans", json={"arm": "middle", "goal": DETOUR_GOAL, "velocity_scale": 1.0},
               headers=AUTH)
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["verification"]["passed"]
    assert plan["hash"] != direct["hash"]
    assert len(plan["path_deg"]) > 2 and plan["path_deg"] != direct["path_deg"]
    assert plan["path_deg"][0] == pytest.approx([0.0, 0.0], abs=1e-9)
    assert plan["path_deg"][-1] == pytest.approx([-40.0, 40.0], abs=1e-9)
    # 4. Every sample of the time-parameterised trajectory, densified, stays out of the zone.
    rows = _rows(_trajectory(c, plan))
    assert len(rows) > 500
    dists = [arm.distance(q) for q in rows]
    worst = int(np.argmin(dists))
    assert dists[worst] > 0.0, f"sample {worst} enters the zone: {rows[worst]}"
    tool_gap = [float(np.hypot(*(arm.tool(q)[:2] - mid[:2]))) for q in rows[::10]]
    assert min(tool_gap) > ZONE_RADIUS  # and the tool point itself is never inside
    # The held joints really are held (the 3D check assumed it).
    for name in ("middle_j1_lift", "middle_j4_wrist_yaw", "middle_j5_wrist_pitch",
                 "middle_j6_wrist_roll"):
        assert {q[name] for q in rows} == {arm.base[name]}, name
    # 5. Execute it; the robot follows it, stays out of the zone, and ends at the goal.
    assert _approve(c, plan).status_code == 200
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 202, r.text
    bridge = srv.app.state.bridge
    seen: list[dict[str, float]] = []
    deadline = time.monotonic() + plan["trajectory"]["duration_s"] + 30
    while (st := _state(c))["state"] == "EXECUTING" and time.monotonic() < deadline:
        seen.append(dict(bridge.read_state().positions))
        time.sleep(0.01)
    assert st["state"] == "DONE", st
    assert len(seen) > 10
    assert all(arm.distance({N2: q[N2], N3: q[N3]}) > 0.0 for q in seen)
    q = st["positions"]
    assert math.degrees(q[N2]) == pytest.approx(-40.0, abs=0.05)
    assert math.degrees(q[N3]) == pytest.approx(40.0, abs=0.05)
    log = [x for x in c.get("/api/log").json()["records"] if x["kind"] == "execute_end"]
    assert log[0]["plan_id"] == plan["id"] and log[0]["detail"]["outcome"] == "done"
    assert [z["id"] for z in _zones(c)] == [zone_id]


def test_plan_made_before_a_zone_change_is_stale(c: httpx.Client) -> None:
    plan = _plan(c, SMALL)
    assert _approve(c, plan).status_code == 200
    zone = _add(c, FAR)  # far from everything: only the hash input changed
    r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
    assert r.status_code == 409
    assert r.json()["error"] == "stale_plan" and "zones" in r.json()["detail"]
    assert _state(c)["state"] == "APPROVED" and not _state(c)["moving"]
    # A plan made with the zone is refused at approve once the zone is removed.
    fresh = _plan(c, SMALL)
    assert fresh["hash"] != plan["hash"]
    assert c.delete(f"/api/zones/{zone['id']}", headers=AUTH).status_code == 200
    r = _approve(c, fresh)
    assert r.status_code == 409 and r.json()["error"] == "stale_plan"
    # Re-planning with the zones as they are now works.
    again = _plan(c, SMALL)
    assert _approve(c, again).status_code == 200
    assert _state(c)["state"] == "APPROVED"
    assert c.post("/api/stop", headers=AUTH).status_code == 200


def test_start_inside_a_box_footprint_is_start_in_collision(c: httpx.Client) -> None:
    # A flat box around the whole middle arm at its links' height: the footprint edges never
    # touch the arm, but the arm is inside the zone.
    _add(c, {"shape": "box", "label": "drape", "center_m": [0.3, 0.0, 1.0],
             "size_m": [1.6, 1.6, 0.02]})
    r = c.post("/api/plans", json={"arm": "middle", "goal": SMALL}, headers=AUTH)
    assert r.status_code == 409
    assert r.json()["error"] == "start_in_collision", r.text
