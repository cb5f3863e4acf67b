"""Tests for cli.py: the scene/result contract and exit codes, run as a real subprocess."""

from __future__ import annotations

import base64
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner import build_grid
from planner.scene import parse_scene

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "examples" / "scenes" / "paper_left_arm.json"


def _run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "planner", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _scene(**changes) -> dict:
    scene = json.loads(PAPER.read_text())
    scene.update(changes)
    return scene


def _write(tmp_path: Path, scene) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(scene if isinstance(scene, str) else json.dumps(scene))
    return path


def test_paper_scene_plans_with_exact_ends_and_grid(tmp_path: Path) -> None:
    out = tmp_path / "result.json"
    proc = _run("plan", str(PAPER), "--out", str(out), "--grid")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert result["status"] == "ok"
    path = np.array(result["path_deg"])
    assert path[0].tolist() == [0.0, 0.0] and path[-1].tolist() == [-32.13, 130.18]
    assert result["length_deg"] == pytest.approx(np.sum(np.hypot(*np.diff(path, axis=0).T)))
    assert result["expanded"] > 0 and result["timing_ms"]["total"] > 0
    grid = result["grid"]
    assert grid["shape"] == [340, 340] and grid["resolution_deg"] == 1.0
    assert grid["theta1_deg"] == [-170.0, 170.0] and grid["theta2_deg"] == [-170.0, 170.0]
    bits = np.unpackbits(np.frombuffer(base64.b64decode(grid["occupied_b64"]), dtype=np.uint8))
    occupied = bits[: 340 * 340].reshape(340, 340).astype(bool)
    scene = parse_scene(PAPER.read_text())
    expected = build_grid(scene.arm, scene.obstacles, scene.options.resolution).occupied
    assert np.array_equal(occupied, expected)


def test_result_goes_to_stdout_without_out() -> None:
    proc = _run("plan", str(PAPER))
    assert proc.returncode == 0
    assert json.loads(proc.stdout)["status"] == "ok" and "grid" not in json.loads(proc.stdout)


@pytest.mark.parametrize(
    ("changes", "status"),
    [
        (
            {"start_deg": [0.0, 0.0], "obstacles": [{"kind": "point", "p": [0.5, 0.0]}]},
            "invalid_start",
        ),
        (
            {
                "goal_deg": [0.0, 0.0],
                "start_deg": [90, 0],
                "obstacles": [{"kind": "point", "p": [0.5, 0.0], "radius": 0.01}],
            },
            "invalid_goal",
        ),
        (
            {
                "start_deg": [-60, 0],
                "goal_deg": [-120, 0],
                "obstacles": [{"kind": "segment", "a": [0, -0.12], "b": [0, -0.3], "radius": 0.01}],
            },
            "no_path",
        ),
    ],
)
def test_well_formed_scene_without_plan_exits_1(tmp_path: Path, changes, status: str) -> None:
    proc = _run("plan", str(_write(tmp_path, _scene(**changes))))
    assert proc.returncode == 1, proc.stderr
    result = json.loads(proc.stdout)
    assert result["status"] == status and result["message"] and result["path_deg"] == []


ARM = {"l1": 0.32, "w1": 0.07, "l2": 0.28, "w2": 0.06, "limits_deg": [[-170, 170], [-170, 170]]}


@pytest.mark.parametrize(
    ("scene", "needle"),
    [
        ("{not json", "not valid JSON"),
        ('{"arm": NaN}', "NaN"),
        (_scene(arm={**ARM, "l1": -0.3}), "arm.l1"),
        (_scene(arm={**ARM, "w2": float("inf")}), "Infinity"),
        (_scene(arm={k: v for k, v in ARM.items() if k != "l2"}), "missing l2"),
        (_scene(arm={**ARM, "limits_deg": [[170, -170], [-170, 170]]}), "reversed"),
        (_scene(obstacles=[{"kind": "circle", "p": [0, 0]}]), "kind"),
        (_scene(obstacles=[{"kind": "point", "p": [0, "x"]}]), "obstacles[0].p[1]"),
        (_scene(obstacles=[{"kind": "point", "p": [0.1, 0.1], "radius": -1}]), "radius"),
        (_scene(start_deg=[175, 0]), "outside the joint limits"),
        (_scene(goal_deg=[0, -171]), "outside the joint limits"),
        (_scene(weight=0.95), "weight"),
        (_scene(weight=0.3), "weight"),
        (_scene(resolution_deg=0), "resolution_deg"),
        (_scene(resolution_deg=-1), "resolution_deg"),
        (_scene(clearance=-0.01), "clearance"),
        (_scene(start_deg=[0, True]), "start_deg[1]"),
        ("[]", "scene must be an object"),
    ],
)
def test_malformed_input_exits_2_with_one_line(tmp_path: Path, scene, needle: str) -> None:
    text = scene if isinstance(scene, str) else json.dumps(scene)
    proc = _run("plan", str(_write(tmp_path, text)))
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert needle in lines[0], lines[0]


def test_missing_file_and_bad_arguments_exit_2(tmp_path: Path) -> None:
    proc = _run("plan", str(tmp_path / "nope.json"))
    assert proc.returncode == 2 and "cannot read" in proc.stderr
    proc = _run("fly")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


@pytest.mark.parametrize("scene", sorted((ROOT / "examples" / "scenes").glob("*.json")), ids=str)
def test_every_example_scene_honours_the_contract(scene: Path) -> None:
    proc = _run("plan", str(scene))
    result = json.loads(proc.stdout)
    expect_path = not scene.name.startswith("no_path")
    assert proc.returncode == (0 if expect_path else 1), result["message"]
    assert result["status"] == ("ok" if expect_path else "no_path")
    if expect_path:
        given = json.loads(scene.read_text())
        assert result["path_deg"][0] == given["start_deg"]
        assert result["path_deg"][-1] == given["goal_deg"]
