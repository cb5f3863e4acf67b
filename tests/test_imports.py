"""The planner package stays free of service, console and robot-model dependencies."""

from __future__ import annotations

import subprocess
import sys


def test_planner_imports_only_numpy_and_scipy() -> None:
    code = (
        "import sys, planner; "
        "bad = [m for m in ('fastapi', 'pydantic', 'viser', 'app', 'robot_description', "
        "'uvicorn', 'trimesh', 'yourdfpy') if m in sys.modules]; print(','.join(bad))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == ""
