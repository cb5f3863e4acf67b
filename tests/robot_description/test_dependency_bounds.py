"""The private trimesh API robot_description.path_check uses is there, in the bounded range."""

from __future__ import annotations

import tomllib
from importlib.metadata import version
from pathlib import Path

from packaging.requirements import Requirement
from trimesh.collision import CollisionManager

_PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"


def test_installed_trimesh_is_inside_the_bounded_range() -> None:
    deps = tomllib.loads(_PYPROJECT.read_text())["project"]["dependencies"]
    spec = next(Requirement(d).specifier for d in deps if Requirement(d).name == "trimesh")
    assert spec.contains(version("trimesh")), (
        f"trimesh {version('trimesh')} is outside {spec}: re-read trimesh.collision's "
        "CollisionManager (_manager, _extract_name) before widening the bound")
    assert "<" in str(spec)  # private API: an upper bound


def test_the_private_collision_manager_api_exists() -> None:
    m = CollisionManager()
    assert hasattr(m, "_manager") and hasattr(m._manager, "distance")
    assert callable(m._extract_name)
