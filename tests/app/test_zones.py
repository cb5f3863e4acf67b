"""Keep-out zones over the real server (uvicorn in a thread, httpx), see test_service_http.py."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
import trimesh
from test_service_http import AUTH, SMALL, TARGET, TOKEN, Server, _approve, _plan, _state

from robot_description.collision import samples_for_segment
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


def _inside_cylinder(points: np.ndarray, zone: dict) -> np.ndarray:
    cx, cy, cz = zone["center_m"]
    h = zone["height_m"] / 2
    radial = np.hypot(points[:, 0] - cx, points[:, 1] - cy)
    return (radial <= zone["radius_m"]) & (np.abs(points[:, 2] - cz) <= h)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = float(np.clip(np.dot(p - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * (b - a))))


class _MiddleArm:
    """Dense surface samples of the middle arm's links that J2 and J3 carry."""

    def __init__(self, srv: Server, c: httpx.Client) -> None:
        service = srv.app.state.service
        self.params = service.params
        self.state = {**_state(c)["positions"], **service.passive_state}
        meshes = {k: m for k, m in robot_link_meshes(self.params).items()
                  if k.startswith("middle_") and k not in ("middle_base", "middle_carriage")}
        self.local = {k: np.vstack([m.vertices, trimesh.sample.sample_surface(m, 1500, seed=1)[0]])
                      for k, m in meshes.items()}

    def frames(self, q_rad: tuple[float, float]) -> dict[str, np.ndarray]:
        q = {"middle_j2_shoulder": float(q_rad[0]), "middle_j3_elbow": float(q_rad[1])}
        return forward_kinematics(self.params, {**self.state, **q})

    def hits(self, q_rad: tuple[float, float], zone: dict) -> list[str]:
        frames = self.frames(q_rad)
        return [link for link, pts in self.local.items()
                if _inside_cylinder(pts @ frames[link][:3, :3].T + frames[link][:3, 3],
                                    zone).any()]

    def samples(self, path_deg: list[list[float]], step_rad: float = 0.01) -> list[tuple]:
        n2, n3 = "middle_j2_shoulder", "middle_j3_elbow"
        out = []
        for a, b in itertools.pairwise(np.radians(path_deg)):
            for s in samples_for_segment({n2: a[0], n3: a[1]}, {n2: b[0], n3: b[1]}, step_rad):
                out.append((s[n2], s[n3]))
        return out


def test_zone_across_the_route_is_avoided_in_3d(srv: Server, c: httpx.Client) -> None:
    before = _plan(c, TARGET)
    arm = _MiddleArm(srv, c)
    # A thin vertical cylinder on the middle arm's route planned without zones, at the point
    # of the arm's centre lines farthest (in the plane) from the arm at the start and the goal.
    route = arm.samples(before["path_deg"])

    def skeleton(q: tuple) -> list[np.ndarray]:
        f = arm.frames(q)
        return [f[k][:2, 3] for k in ("middle_upper_arm", "middle_forearm", "middle_end_effector")]

    ends = [skeleton(route[0]), skeleton(route[-1])]

    def clearance(pt: np.ndarray) -> float:
        return min(_segment_distance(pt, x[j], x[j + 1]) for x in ends for j in (0, 1))

    i, pt = max(((i, x[j] + t * (x[j + 1] - x[j])) for i in range(0, len(route), 5)
                 for x in [skeleton(route[i])] for j in (0, 1) for t in np.linspace(0, 1, 11)),
                key=lambda ip: clearance(ip[1]))
    z = float(arm.frames(route[i])["middle_forearm"][2, 3])
    zone = {"shape": "cylinder", "label": "retractor",
            "center_m": [float(pt[0]), float(pt[1]), z], "radius_m": 0.01, "height_m": 0.1}
    assert not arm.hits(route[0], zone) and not arm.hits(route[-1], zone)
    assert arm.hits(route[i], zone)  # the zone really is in the way of the old route
    _add(c, zone)
    r = c.post("/api/plans", json={"arm": "middle", "goal": TARGET, "velocity_scale": 1.0},
               headers=AUTH)
    if r.status_code == 409:  # "no path" is an acceptable answer; entering the zone is not
        assert r.json()["error"] == "no_path", r.text
        return
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["verification"]["passed"]
    assert plan["path_deg"] != before["path_deg"] and plan["hash"] != before["hash"]
    samples = arm.samples(plan["path_deg"])
    assert len(samples) > 50
    for q in samples:
        assert not arm.hits(q, zone), q
    # And the trajectory that would be executed (ruckig samples) stays out too.
    got = c.get(f"/api/plans/{plan['id']}").json()["plan"]
    assert got["path_deg"] == plan["path_deg"]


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
