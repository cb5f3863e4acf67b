"""One exception tree: every exception class of the project derives from
``planner.errors.MandibleError``, and the domain error modules carry no HTTP status codes
(app/api/errors.py alone maps exceptions to HTTP).

Read from the source (AST), so a module that is not imported by any test is checked too.
"""

from __future__ import annotations

import ast
import builtins
import re
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
_PACKAGES = ("planner", "robot_description", "app")

_BUILTIN_EXCEPTIONS = frozenset(
    name for name, obj in vars(builtins).items()
    if isinstance(obj, type) and issubclass(obj, BaseException))

_OUTSIDE_THE_TREE = {
    # Not an error: the body limit raises it into the app from its wrapped ``receive`` and
    # catches it again around the app; no exception handler may ever answer it.
    ("app/api/limits.py", "_BodyTooLarge"),
}
def _sources() -> list[Path]:
    return [p for pkg in _PACKAGES for p in sorted((_ROOT / pkg).rglob("*.py"))]


def _base_name(node: ast.expr) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return ""


def _roots() -> list[tuple[str, str]]:
    """(file, class) of every class whose bases are builtin exceptions only: a tree root."""
    out = []
    for path in _sources():
        rel = str(path.relative_to(_ROOT))
        for node in ast.walk(ast.parse(path.read_text(), filename=rel)):
            if isinstance(node, ast.ClassDef) and node.bases and all(
                    _base_name(b) in _BUILTIN_EXCEPTIONS for b in node.bases):
                out.append((rel, node.name))
    return out


def test_the_project_has_one_exception_root() -> None:
    roots = [r for r in _roots() if r not in _OUTSIDE_THE_TREE]
    assert roots == [("planner/errors.py", "MandibleError")]


def test_the_root_check_sees_a_second_root(tmp_path: Path) -> None:
    # The check itself can fail: a class deriving from a builtin exception only is a root.
    tree = ast.parse("class Oops(ValueError):\n    pass\nclass Fine(Oops, KeyError):\n    pass\n")
    found = [n.name for n in ast.walk(tree) if isinstance(n, ast.ClassDef)
             and all(_base_name(b) in _BUILTIN_EXCEPTIONS for b in n.bases)]
    assert found == ["Oops"]


def _error_modules() -> list[Path]:
    return [p for p in _sources() if p.name == "errors.py"
            and p.relative_to(_ROOT).as_posix() != "app/api/errors.py"]


_HTTP_STATUS = re.compile(r"\b[1-5][0-9]{2}\b|status_code|retry_after|Retry-After", re.IGNORECASE)
"""A status number (404, 503, ...) or an HTTP header/attribute, in code, docstring or comment."""


def test_domain_error_modules_carry_no_http_status() -> None:
    modules = _error_modules()
    assert {p.relative_to(_ROOT).as_posix() for p in modules} >= {
        "planner/errors.py", "robot_description/errors.py", "app/errors.py",
        "app/service/errors.py", "app/bridge/errors.py", "app/control/errors.py"}
    found = []
    for path in modules:
        rel = path.relative_to(_ROOT).as_posix()
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            if _HTTP_STATUS.search(line):
                found.append(f"{rel}:{lineno}: {line.strip()}")
    assert found == []
