"""Fuzzing every endpoint of the real server (uvicorn in a thread, see live_server.py).

Two generators:

* schemathesis reads the running server's ``/openapi.json`` and generates, for every operation
  it lists, requests that fit the schema (positive) and requests that break it (negative:
  wrong types, missing fields, out-of-range values, bad path/query parameters);
* hand-made hypothesis strategies send raw bodies to every command endpoint: malformed JSON,
  ``NaN`` / ``Infinity`` literals, huge numbers, deep nesting, wrong types, unknown arms and
  fields, and real plan ids with wrong hashes (so approve/execute reach the service).

Each request goes out with a valid, missing, wrong or non-Bearer token. The properties:

1. no response is 5xx;
2. every 4xx is a JSON object ``{"error": <code>, "detail": <non-empty text>}`` (no
   traceback), and an unauthenticated command is always 401/403 (never 400/422);
3. a rejected request changes nothing: the service state (state machine, every joint, plans,
   approval), the zones and the audit log are as before, except for at most one appended
   ``refused`` record; the records already in the log are never altered.

Accepted requests are fine (schema-valid plans, stops, e-stops, zones); the test updates its
reference snapshot after them and releases an e-stop so that fuzzing continues. The fuzzer
cannot execute a motion: execute needs an approved plan, which needs the plan's hash, which
only the hand-made strategies know and they never approve with the right one.
"""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import re
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import schemathesis
from fastapi.routing import APIRoute
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable
from live_server import Server
from schemathesis import GenerationMode
from schemathesis.checks import response_schema_conformance

import app.api.routes

TOKEN = "fuzz-token-0123456789"
AUTH_HEADERS: dict[str, dict[str, str]] = {
    "valid": {"Authorization": f"Bearer {TOKEN}", "X-Client": "fuzz"},
    "missing": {"X-Client": "fuzz-anon"},
    "wrong": {"Authorization": "Bearer not-the-token", "X-Client": "fuzz-anon"},
    "basic": {"Authorization": f"Basic {TOKEN}", "X-Client": "fuzz-anon"},
}
# Mostly authenticated, so that requests get past auth and reach validation and the service.
AUTH_KINDS = st.sampled_from(["valid", "valid", "valid", "missing", "wrong", "basic"])
# FUZZ_SCALE=10 (environment) multiplies the example counts for a deeper, slower run.
_SCALE = max(1, int(os.environ.get("FUZZ_SCALE", "1")))
EXAMPLES_PER_MODE = 12 * _SCALE  # schemathesis cases per operation and generation mode
RAW_EXAMPLES = 150 * _SCALE  # hand-made raw requests
PLAN_EXAMPLES = 12 * _SCALE  # valid-looking plan requests (each may run the planner)
SMALL_GOAL = {"kind": "joints", "j2_deg": -8.0, "j3_deg": 8.0}
_CODE = re.compile(r"^[a-z][a-z_]*$")
COMMAND_METHODS = {"POST", "PUT", "PATCH", "DELETE"}
FUZZ_SETTINGS = settings(deadline=None, database=None, derandomize=False,
                         suppress_health_check=list(HealthCheck), print_blob=True)


def _parts(r: httpx.Response | Any) -> tuple[int, dict[str, str], str, str]:
    """(status, lower-case headers, body text, URL) of an httpx or a schemathesis response."""
    if isinstance(r, httpx.Response):
        return (r.status_code, {k.lower(): v for k, v in r.headers.items()}, r.text,
                str(r.request.url))
    headers = {k.lower(): ", ".join(v) for k, v in r.headers.items()}
    return r.status_code, headers, r.content.decode("utf-8", "replace"), str(r.request.url)


class Watch:
    """The server's observable state, and the checks every response must pass."""

    def __init__(self, srv: Server) -> None:
        self.srv = srv
        self.c: httpx.Client = srv.client
        self.records: dict[int, dict] = {}  # every audit record seen so far, by id
        self.snapshot()

    def _get(self, path: str, **params: Any) -> Any:
        r = self.c.get(path, params=params)
        assert r.status_code == 200, (path, r.text)
        return r.json()

    def _new_records(self) -> list[dict]:
        """Audit records appended since the last look (paging back as far as needed); checks
        that the newest records already seen are unaltered."""
        last = max(self.records, default=0)
        page = self._get("/api/log", limit=100)["records"]
        for r in page:
            if r["id"] <= last:
                assert self.records.get(r["id"]) == r, f"audit record {r['id']} was altered"
        new = [r for r in page if r["id"] > last]
        while len(page) == 100 and page[-1]["id"] > last + 1:
            page = self._get("/api/log", limit=100, before_id=page[-1]["id"])["records"]
            new += [r for r in page if r["id"] > last]
        ids = [r["id"] for r in new]
        assert len(set(ids)) == len(ids), "the log paged a record twice"
        for r in new:
            self.records[r["id"]] = r
        return sorted(new, key=lambda r: r["id"])

    def snapshot(self) -> None:
        """Take the current state as the reference."""
        self.state = self._get("/api/state")
        self.zones = self._get("/api/zones")
        self._new_records()

    def check(self, method: str, r: httpx.Response | Any, auth: str) -> None:
        """The three properties for one response (``r`` from httpx or schemathesis)."""
        status, headers, text, url = _parts(r)
        where = f"{method} {url} -> {status}: {text[:300]}"
        assert status < 500, where
        if method.upper() in COMMAND_METHODS and auth != "valid" and status != 405:
            assert status in (401, 403), where
        if 400 <= status < 500:
            assert "application/json" in headers.get("content-type", ""), where
            body = json.loads(text)
            assert isinstance(body, dict) and set(body) == {"error", "detail"}, where
            assert isinstance(body["error"], str) and _CODE.match(body["error"]), where
            assert isinstance(body["detail"], str) and body["detail"].strip(), where
            assert "Traceback" not in text, where
            if status == 401:
                assert headers.get("www-authenticate") == "Bearer", where
            self.unchanged(where)
        else:
            self.accepted()

    def unchanged(self, where: str) -> None:
        """A rejected request: nothing but a 'refused' record may have changed."""
        st_now = self._get("/api/state")
        assert st_now == self.state, f"state changed by a rejected request: {where}"
        assert self._get("/api/zones") == self.zones, f"zones changed: {where}"
        # The service's summary of refused renewals (written a second later, not by this
        # request) may land in between.
        new = [x for x in self._new_records() if not x["detail"].get("summary")]
        assert len(new) <= 1 and all(x["kind"] == "refused" for x in new), (where, new)
        for x in new:
            assert x["client"] == "fuzz", (where, x)  # only authenticated refusals are logged

    def accepted(self) -> None:
        """An accepted request: keep fuzzing from a usable state, then take a new reference."""
        st_now = self._get("/api/state")
        if st_now["state"] == "ESTOP":  # release the latch, or every later command is 409
            r = self.c.post("/api/estop/reset", headers=AUTH_HEADERS["valid"])
            assert r.status_code == 200, r.text
        if len(self._get("/api/zones")["zones"]) > 8:  # stay away from the zone limit
            clear_zones(self.c)
        self.snapshot()


def clear_zones(c: httpx.Client) -> None:
    """Delete every keep-out zone (fuzzed zones may cover the arms)."""
    for z in c.get("/api/zones").json()["zones"]:
        r = c.delete(f"/api/zones/{z['id']}", headers=AUTH_HEADERS["valid"])
        assert r.status_code == 200, r.text


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    # A long lease: nothing here should stop a motion for lack of renewals (none can start).
    s = Server(tmp_path_factory.mktemp("fuzz"), TOKEN, lease_timeout_s=60.0)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def schema(srv: Server) -> Any:
    """The running server's own OpenAPI schema."""
    return schemathesis.openapi.from_url(f"{srv.url}/openapi.json")


def test_the_schema_lists_every_http_route(srv: Server, schema: Any) -> None:
    # Fuzzing "every endpoint" relies on the schema listing them all (the WebSocket aside).
    # The routes come from the routers themselves (app/api/routes/*.py), not from the schema.
    listed = {(op.ok().method.upper(), op.ok().path) for op in schema.get_all_operations()}
    routes = set()
    for info in pkgutil.iter_modules(app.api.routes.__path__):
        module = importlib.import_module(f"app.api.routes.{info.name}")
        routers = [getattr(module, name) for name in ("router", "stop_router")
                   if hasattr(module, name)]
        for r in (route for router in routers for route in router.routes):
            if isinstance(r, APIRoute):
                routes |= {(m, f"/api{r.path}") for m in r.methods}
    assert len(routes) >= 14 and routes == listed


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE],
                         ids=lambda m: m.value)
def test_schemathesis_every_operation(srv: Server, schema: Any, mode: GenerationMode) -> None:
    watch = Watch(srv)
    fuzzed = []
    for result in schema.get_all_operations():
        op = result.ok()

        @settings(FUZZ_SETTINGS, max_examples=EXAMPLES_PER_MODE)
        @given(case=op.as_strategy(generation_mode=mode), auth=AUTH_KINDS)
        def one(case: Any, auth: str) -> None:
            headers = dict(AUTH_HEADERS[auth])
            if auth != "valid" and case.headers:  # generated headers must not re-add a token
                case.headers = {k: v for k, v in case.headers.items()
                                if k.lower() != "authorization"}
            response = case.call(base_url=srv.url, headers=headers, timeout=60)
            watch.check(case.method, response, auth)
            if 200 <= response.status_code < 300:  # what is accepted answers as documented
                case.validate_response(response, checks=[response_schema_conformance])

        try:
            one()
        except Unsatisfiable:
            # Negative mode has nothing to break in an operation without parameters or body.
            assert mode is GenerationMode.NEGATIVE and not op.path_parameters \
                and not op.query and not op.body, op.label
            continue
        fuzzed.append(op.label)
    assert len(fuzzed) >= 10, fuzzed
    st_now = srv.client.get("/api/state").json()
    assert st_now["state"] in ("IDLE", "PLANNED") and not st_now["moving"]


# -- hand-made raw requests ----------------------------------------------------------------
JSON_LEAF = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=20), st.sampled_from(["middle", "left", "right", "top", "", "MIDDLE"]))
JSON_ANY = st.recursive(JSON_LEAF, lambda kids: st.one_of(
    st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=10), kids, max_size=4)),
    max_leaves=12)
# Literals Python's json accepts but the API must refuse, and numbers beyond any limit.
BAD_NUMBER = st.sampled_from([
    "NaN", "-NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e308", "-1e308",
    "9" * 400, "9" * 5000, "1e-400", "0.000000000000000000000001", "170.0000000001",
    "-0", "1E+2", "true", '"12"', "null", "[]", "{}"])
GOAL_TEMPLATES = [
    '{{"arm": "middle", "goal": {{"kind": "joints", "j2_deg": {x}, "j3_deg": 1}}}}',
    '{{"arm": "middle", "goal": {{"kind": "joints", "j2_deg": 1, "j3_deg": {x}}}}}',
    '{{"arm": "middle", "goal": {{"kind": "joints", "j2_deg": 1, "j3_deg": 1}}, '
    '"velocity_scale": {x}}}',
    '{{"arm": "middle", "goal": {{"kind": "joints", "j2_deg": 1, "j3_deg": 1}}, '
    '"clearance_mm": {x}}}',
    '{{"arm": "left", "goal": {{"kind": "pose", "position_m": [{x}, 0, 0.5], '
    '"rpy_deg": [0, 0, 0]}}}}',
    '{{"arm": "right", "goal": {{"kind": "position", "position_m": [0.3, {x}, 0.5]}}}}',
    '{{"shape": "sphere", "center_m": [0, 0, {x}], "radius_m": 0.1}}',
    '{{"shape": "cylinder", "center_m": [0, 0, 0], "radius_m": {x}, "height_m": 0.1}}',
    '{{"shape": "box", "center_m": [0, 0, 0], "size_m": [0.1, 0.1, 0.1], "yaw_deg": {x}}}',
    '{{"hash": {x}}}',
]
MALFORMED = st.sampled_from([
    b"", b"{", b"}", b"[", b"{not json", b'{"arm": "middle",}', b"\x00\x01\x02",
    b"\xff\xfe\xfd", b'{"arm": "mid\xc3\x28dle"}', b"[" * 3000 + b"]" * 3000,
    b'{"a":' * 2000 + b"1" + b"}" * 2000, b'"just a string"', b"12", b"null", b"true",
    b'{"arm": "middle", "arm": "left"}', b'{"arm": "middle", "goal": {"kind": "joints"}}',
    b'{"arm": "top", "goal": {"kind": "joints", "j2_deg": 1, "j3_deg": 1}}',
    b'{"arm": 1, "goal": {"kind": "joints", "j2_deg": 1, "j3_deg": 1}}',
    b'{"arm": "middle", "goal": {"kind": "teleport", "j2_deg": 1, "j3_deg": 1}}',
    b'{"arm": "middle", "goal": {"kind": "joints", "j2_deg": 1, "j3_deg": 1}, "go": true}',
])
BODIES = st.one_of(
    MALFORMED,
    st.builds(lambda t, x: t.format(x=x).encode(), st.sampled_from(GOAL_TEMPLATES), BAD_NUMBER),
    JSON_ANY.map(lambda v: json.dumps(v).encode()),
    st.binary(max_size=64),
)
CONTENT_TYPES = st.sampled_from(["application/json", "application/json", "text/plain",
                                 "application/x-www-form-urlencoded", None])


@pytest.fixture(scope="module")
def known(srv: Server) -> dict[str, str]:
    """A real plan (never approved by the fuzzer) and a real zone, for ids in paths."""
    c = srv.client
    clear_zones(c)
    r = c.post("/api/plans", json={"arm": "middle", "goal": SMALL_GOAL},
               headers=AUTH_HEADERS["valid"])
    assert r.status_code == 201, r.text
    plan = r.json()
    z = c.post("/api/zones", json={"shape": "sphere", "center_m": [-2.0, -2.0, 0.3],
                                   "radius_m": 0.05}, headers=AUTH_HEADERS["valid"])
    assert z.status_code == 201, z.text
    return {"plan_id": plan["id"], "hash": plan["hash"], "zone_id": z.json()["id"]}


def _targets(k: dict[str, str]) -> list[tuple[str, str]]:
    pid = k["plan_id"]
    return [("POST", "/api/plans"), ("POST", f"/api/plans/{pid}/approve"),
            ("POST", f"/api/plans/{pid}/execute"), ("POST", "/api/plans/ffff/approve"),
            ("POST", "/api/estop/reset"), ("POST", "/api/fault/reset"),
            ("POST", f"/api/lease/{'a' * 32}/renew"), ("POST", "/api/zones"),
            ("DELETE", f"/api/zones/{'b' * 32}"), ("POST", "/api/plans/not-hex!/execute"),
            ("GET", f"/api/plans/{pid}/trajectory?max_samples=NaN"),
            ("GET", "/api/log?limit=1e400"), ("GET", "/api/log?before_id=99999999999999999999"),
            ("POST", "/api/stop"), ("POST", "/api/estop")]


def test_raw_bodies_to_every_command(srv: Server, known: dict[str, str]) -> None:
    watch = Watch(srv)
    targets = _targets(known)
    seen: set[int] = set()

    @settings(FUZZ_SETTINGS, max_examples=RAW_EXAMPLES)
    @given(target=st.sampled_from(targets), body=BODIES, ctype=CONTENT_TYPES, auth=AUTH_KINDS)
    # Always tried, whatever the random draw: cases that once answered 500 or 4xx before auth.
    @example(target=targets[0], body=b"\xff\xfe", ctype="text/plain", auth="valid")
    @example(target=targets[7], body=b"\x80abc", ctype=None, auth="valid")
    @example(target=targets[0], body=b"{not json", ctype="application/json", auth="missing")
    @example(target=targets[1], body=b"[" * 3000 + b"]" * 3000, ctype="application/json",
             auth="wrong")
    @example(target=targets[0], body=GOAL_TEMPLATES[0].format(x="NaN").encode(),
             ctype="application/json", auth="valid")
    @example(target=targets[0], body=GOAL_TEMPLATES[1].format(x="9" * 5000).encode(),
             ctype="application/json", auth="valid")
    def one(target: tuple[str, str], body: bytes, ctype: str | None, auth: str) -> None:
        method, path = target
        headers = dict(AUTH_HEADERS[auth])
        if ctype:
            headers["Content-Type"] = ctype
        r = srv.client.request(method, path, content=body, headers=headers)
        seen.add(r.status_code)
        watch.check(method, r, auth)

    one()
    assert {401, 403, 409, 422} <= seen, seen  # the strategies reached auth, service, schema
    # The plan the fuzzer kept hitting is still there, unapproved, with its hash.
    got = srv.client.get(f"/api/plans/{known['plan_id']}").json()
    assert got["plan"]["hash"] == known["hash"] and got["approved"] is False


@settings(FUZZ_SETTINGS, max_examples=PLAN_EXAMPLES)
@given(j2=st.floats(-179.0, 179.0), j3=st.floats(-179.0, 179.0),
       scale=st.one_of(st.none(), st.floats(0.0, 1.5)),
       clearance=st.one_of(st.none(), st.floats(-5.0, 120.0)))
def _plan_property(watch: Watch, j2: float, j3: float, scale: float | None,
                   clearance: float | None) -> None:
    body: dict[str, Any] = {"arm": "middle", "goal": {"kind": "joints", "j2_deg": j2,
                                                      "j3_deg": j3}}
    if scale is not None:
        body["velocity_scale"] = scale
    if clearance is not None:
        body["clearance_mm"] = clearance
    r = watch.c.post("/api/plans", json=body, headers=AUTH_HEADERS["valid"])
    watch.check("POST", r, "valid")
    if r.status_code == 201:  # a plan that is made must be verified and within the limits
        plan = r.json()
        assert plan["verification"]["passed"]
        assert plan["goal_deg"] == pytest.approx((j2, j3), abs=1e-6)
        traj = plan["trajectory"]
        for name, peak in traj["peak_speeds"].items():
            assert peak <= traj["speed_limits"][name] * (1 + 1e-9)
    else:
        assert r.status_code in (409, 422), r.text


def test_plan_goals_anywhere_in_and_around_the_limits(srv: Server) -> None:
    # Goals and options drawn over (and past) the whole joint range: every answer is a
    # verified plan, or a 409/422 that changed nothing.
    _plan_property(Watch(srv))


def test_rejections_never_moved_the_robot(srv: Server) -> None:
    # Run last in this module: after all the fuzzing, the robot never moved (no motion can
    # have started) and the audit log holds no execution.
    st_now = srv.client.get("/api/state").json()
    assert all(v == 0.0 for v in st_now["velocities"].values()) and not st_now["moving"]
    kinds = [r["kind"] for r in srv.client.get("/api/log", params={"limit": 500})
             .json()["records"]]
    assert "execute_start" not in kinds and "approve" not in kinds
