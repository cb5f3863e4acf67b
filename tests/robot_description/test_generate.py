"""Tests for generate.py and the committed URDF: up to date, deterministic, loads cleanly."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import pytest

from robot_description.__main__ import main
from robot_description.generate import URDF_DIR, render_files
from robot_description.parameters import load_parameters
from robot_description.structure import robot_links

yourdfpy = pytest.importorskip("yourdfpy")


def test_committed_urdf_is_up_to_date(tmp_path: Path) -> None:
    assert main(["generate", "--out", str(tmp_path)]) == 0
    fresh = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    committed = sorted(p.relative_to(URDF_DIR) for p in URDF_DIR.rglob("*") if p.is_file())
    assert fresh == committed, "run `python -m robot_description generate` and commit"
    for rel in fresh:
        assert (tmp_path / rel).read_bytes() == (URDF_DIR / rel).read_bytes(), (
            f"{rel} is stale: run `python -m robot_description generate` and commit"
        )


def test_generation_is_deterministic() -> None:
    p = load_parameters()
    assert render_files(p) == render_files(p)


def test_cli_reports_bad_parameters(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "robot.toml"
    bad.write_text('[robot]\nname = "x"\n')
    assert main(["generate", "--params", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "missing key arms" in capsys.readouterr().err


def test_urdf_loads_with_yourdfpy_without_warnings(caplog: pytest.LogCaptureFixture) -> None:
    with warnings.catch_warnings(record=True) as caught, caplog.at_level(logging.WARNING):
        warnings.simplefilter("always")
        urdf = yourdfpy.URDF.load(
            str(URDF_DIR / "robot.urdf"),
            build_collision_scene_graph=True,
            load_collision_meshes=True,
            # yourdfpy's default (True) merges each link's meshes through a trimesh call that
            # is deprecated in trimesh 5 and warns; every link has one mesh anyway.
            force_collision_mesh=False,
        )
        assert urdf.validate()
    assert [str(w.message) for w in caught] == []
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING] == []
    params = load_parameters()
    assert set(urdf.link_map) == set(robot_links(params))
    assert len(urdf.actuated_joint_names) == 3 * 6 + 1 + 2 * 3
    # Every link with geometry has its mesh in both scenes.
    assert len(urdf.scene.geometry) == len(urdf.collision_scene.geometry) == 25
