"""Execution recordings (issue 17): every execution an MCAP file in the data directory,
named by its audit record, read back here with the ``mcap`` package's own reader and checked
against what the bridge ran and what telemetry showed; ``python -m app.recordings``."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from live_server import Server
from mcap.reader import make_reader

from app.recordings import store
from robot_description.generate import URDF_DIR
from robot_description.parameters import load_parameters

yourdfpy = pytest.importorskip("yourdfpy")

TOKEN = "recordings-token-0123"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "pytest"}
ARM = "middle"
PARAMS = load_parameters()
NAMES = tuple(j.name for j in PARAMS.arm(ARM).joints if not j.passive)
_REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("rec"), TOKEN)
    yield s
    s.stop()


def _wait(c: httpx.Client, wanted: set[str], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        st = c.get("/api/state").json()
        if (st["state"] in wanted and not st["moving"]) or time.monotonic() > deadline:
            return st
        time.sleep(0.05)


def _run(srv: Server, goal_deg: tuple[float, float], stop_after_s: float | None) -> tuple[
        dict, dict, Path]:
    """Plan, approve, execute (and stop part-way); (plan, final state, recording file)."""
    c = srv.client
    goal = {"kind": "joints", "j2_deg": goal_deg[0], "j3_deg": goal_deg[1]}
    r = c.post("/api/plans", headers=AUTH, json={"arm": ARM, "goal": goal,
                                                  "velocity_scale": 0.5})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert c.post(f"/api/plans/{plan['id']}/approve", headers=AUTH,
                  json={"hash": plan["hash"]}).status_code == 200
    assert c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH).status_code == 202
    if stop_after_s is not None:
        time.sleep(stop_after_s)
        assert c.post("/api/stop", headers=AUTH).status_code == 200
    st = _wait(c, {"DONE", "STOPPED"}, plan["trajectory"]["duration_s"] + 15)
    starts = [x for x in c.get("/api/log", params={"limit": 500}).json()["records"]
              if x["plan_id"] == plan["id"] and x["kind"] == "execute_start"]
    assert len(starts) == 1
    name = starts[0]["detail"]["recording"]  # the audit record points to the file
    path = srv.settings.data_dir / "recordings" / name
    deadline = time.monotonic() + 15
    while not _complete(path):
        assert time.monotonic() < deadline, f"{name} not complete"
        time.sleep(0.1)
    return plan, st, path


def _complete(path: Path) -> bool:
    try:
        return store.read(path).complete
    except store.RecordingError:  # not there yet, or nothing flushed yet
        return False


def _messages(path: Path) -> dict[str, list[dict]]:
    """Topic -> decoded messages, read with mcap's reader (not app.recordings.store)."""
    out: dict[str, list[dict]] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema" and json.loads(schema.data)["type"] == "object"
        assert {ch.message_encoding for ch in summary.channels.values()} == {"json"}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def test_a_completed_motion_is_recorded_as_the_bridge_ran_it(srv: Server) -> None:
    plan, st, path = _run(srv, (-20.0, 40.0), None)
    assert st["state"] == "DONE"
    m = _messages(path)
    assert m["/plan"][0]["body"]["hash"] == plan["hash"]
    assert m["/plan"][0]["body"]["id"] == plan["id"]
    scene = m["/scene"][0]["body"]
    assert scene["moving_arm"] == ARM and "left_j2_shoulder" in scene["joints"]
    planned, executed = m["/joints/planned"], m["/joints/executed"]
    assert len(planned) == plan["trajectory"]["n_samples"]
    assert all(tuple(x["name"]) == NAMES for x in planned + executed)
    assert len(executed) > 10
    ticks = [x["tick"] for x in executed]
    assert ticks == sorted(set(ticks))  # every sample a new tick, in order
    # The executed joints follow the planned trajectory at their own time (the simulated
    # drives' following error is 0.1 deg / 0.2 mm; allow for the sampling instant too).
    tp = np.array([x["t_s"] for x in planned])
    qp = np.array([x["position"] for x in planned])
    for x in executed:
        want = np.array([np.interp(x["t_s"], tp, qp[:, k]) for k in range(len(NAMES))])
        assert np.allclose(x["position"], want, atol=math.radians(1.0)), (x["t_s"], want)
    # It ends where the robot is.
    final = np.array([st["positions"][n] for n in NAMES])
    assert np.allclose(executed[-1]["position"], final, atol=1e-9)
    # Tool poses: the URDF FK (yourdfpy) of the executed joints.
    robot = yourdfpy.URDF.load(str(URDF_DIR / "robot.urdf"), load_meshes=False)
    poses = m["/tool_pose"]
    duration = executed[-1]["t_s"] - executed[0]["t_s"]
    assert 0.8 * 20 * duration <= len(poses) <= 20 * duration + 2  # at 20 Hz, and the last
    cfg = {**st["positions"], **st["passive"]}
    robot.update_cfg({j: cfg[j] for j in robot.actuated_joint_names})
    T = robot.get_transform(f"{ARM}_tool", robot.base_link)
    p = poses[-1]["pose"]["position"]
    assert np.allclose([p["x"], p["y"], p["z"]], T[:3, 3], atol=1e-6)
    kinds = [e["name"] for e in m["/events"]]
    assert kinds[0] == "start" and kinds[-1] == "end"
    assert m["/events"][-1]["detail"]["outcome"] == "done"


def test_a_stopped_motion_ends_where_telemetry_ended_and_holds_the_stop(srv: Server) -> None:
    with srv.ws() as ws:
        plan, st, path = _run(srv, (5.0, -10.0), 0.4)
        last = None
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:  # the newest telemetry sample, the arm at rest
            try:
                msg = json.loads(ws.recv(timeout=0.5))
            except TimeoutError:
                break
            if msg.get("type") == "joints":
                last = msg
    assert st["state"] == "STOPPED"
    m = _messages(path)
    executed = m["/joints/executed"]
    end = np.array(executed[-1]["position"])
    assert np.allclose(end, [st["positions"][n] for n in NAMES], atol=1e-9)
    assert last is not None
    assert np.allclose(end, [last["positions"][n] for n in NAMES], atol=1e-6)
    assert executed[-1]["t_s"] < plan["trajectory"]["duration_s"]  # cut short
    names = [e["name"] for e in m["/events"]]
    assert "stop" in names and names.index("stop") < names.index("end")
    assert m["/events"][-1]["detail"]["outcome"] == "stopped"


def test_the_command_line_lists_and_exports(srv: Server, tmp_path: Path) -> None:
    plan, _, path = _run(srv, (-10.0, 20.0), None)
    data = str(srv.settings.data_dir)
    out = subprocess.run([sys.executable, "-m", "app.recordings", "--data-dir", data, "list"],
                         capture_output=True, text=True, cwd=_REPO, check=True).stdout
    line = next(x for x in out.splitlines() if x.startswith(path.stem))
    assert f"plan {plan['id']}" in line and "done" in line
    csv_path = tmp_path / "rec.csv"
    r = subprocess.run([sys.executable, "-m", "app.recordings", "--data-dir", data, "export",
                        path.stem, "--csv", "--out", str(csv_path)],
                       capture_output=True, text=True, cwd=_REPO)
    assert r.returncode == 0, r.stderr
    rows = csv_path.read_text().splitlines()
    assert rows[0] == "kind,t_s,tick," + ",".join(NAMES)
    m = _messages(path)
    assert len(rows) - 1 == len(m["/joints/planned"]) + len(m["/joints/executed"])
    r = subprocess.run([sys.executable, "-m", "app.recordings", "--data-dir", data, "export",
                        "nosuchrecording", "--csv"], capture_output=True, text=True, cwd=_REPO)
    assert r.returncode == 1 and "no recordings match 'nosuchrecording'" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_cut_off_file_is_read_up_to_its_last_chunk(srv: Server, tmp_path: Path) -> None:
    _, _, path = _run(srv, (-25.0, 45.0), None)
    whole = store.read(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: int(path.stat().st_size * 0.6)])
    part = store.read(cut)
    assert whole.complete and not part.complete
    assert part.plan["id"] == whole.plan["id"]
    assert 0 < len(part.topic("/joints/executed")) <= len(whole.topic("/joints/executed"))
