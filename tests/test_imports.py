"""Import layers: what each package may import of the project (read from the source, so a
lazy import inside a function counts too), and that importing the planner pulls in nothing
heavy at run time.

- ``planner``: nothing of the project (numpy and scipy only).
- ``robot_description``: the planner only.
- ``app.console``: reaches the service over HTTP only, never its code: no ``app.service``,
  ``app.control``, ``app.bridge``, ``app.gateway``, ``app.api``, ``app.main``,
  ``app.launcher``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

_ROOT = Path(__file__).resolve().parents[1]
_PROJECT = ("planner", "robot_description", "app", "bench", "examples", "tests")


def _imports(package: Path) -> list[tuple[str, str]]:
    """(file, imported module) of every project import under ``package``."""
    out: list[tuple[str, str]] = []
    for path in sorted(package.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            rel = str(path.relative_to(_ROOT))
            out += [(rel, n) for n in names if n.split(".")[0] in _PROJECT]
    return out


def _outside(imported: str, allowed: tuple[str, ...]) -> bool:
    return not any(imported == a or imported.startswith(a + ".") for a in allowed)


@pytest.mark.parametrize(("package", "allowed"), [
    ("planner", ("planner",)),
    ("robot_description", ("robot_description", "planner")),
])
def test_package_imports_only_its_layers(package: str, allowed: tuple[str, ...]) -> None:
    bad = [(f, m) for f, m in _imports(_ROOT / package) if _outside(m, allowed)]
    assert bad == [], f"{package} may import only {allowed} of the project: {bad}"


def test_console_reaches_the_service_over_http_only() -> None:
    forbidden = ("app.service", "app.control", "app.bridge", "app.gateway", "app.api",
                 "app.main", "app.launcher")
    bad = [(f, m) for f, m in _imports(_ROOT / "app" / "console")
           if not _outside(m, forbidden)]
    assert bad == [], f"the console imports the service's code: {bad}"


def test_the_guard_sees_a_forbidden_import(tmp_path: Path) -> None:
    # The check itself can fail: a lazy import in a function is found.
    pkg = _ROOT / "tests" / "_guard_probe"
    pkg.mkdir()
    try:
        (pkg / "m.py").write_text("def f():\n    from app.service.motion import X\n")
        assert _imports(pkg) == [("tests/_guard_probe/m.py", "app.service.motion")]
    finally:
        (pkg / "m.py").unlink()
        pkg.rmdir()


def test_planner_imports_only_numpy_and_scipy() -> None:
    code = (
        "import sys, planner; "
        "bad = [m for m in ('fastapi', 'pydantic', 'viser', 'app', 'robot_description', "
        "'uvicorn', 'trimesh', 'yourdfpy') if m in sys.modules]; print(','.join(bad))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == ""


def test_benchmarks_and_examples_do_not_reach_into_the_tests() -> None:
    # They share the in-process service and the chromium helpers through app.testing; a path
    # into tests/ would make them break whenever a test helper moves.
    helpers = {p.stem for p in (_ROOT / "tests").rglob("*.py") if not p.stem.startswith("test_")}
    bad: list[tuple[str, str]] = []
    for folder in ("bench", "examples"):
        for path in sorted((_ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            rel = str(path.relative_to(_ROOT))
            for node in ast.walk(tree):
                if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                        and "tests" in node.value.replace("\\\\", "/").split("/"):
                    bad.append((rel, node.value))
                elif isinstance(node, ast.Import):
                    bad += [(rel, a.name) for a in node.names
                            if a.name.split(".")[0] in helpers | {"tests"}]
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                        and node.module.split(".")[0] in helpers | {"tests"}:
                    bad.append((rel, node.module))
    assert bad == [], f"bench/ or examples/ reach into tests/: {bad}"
