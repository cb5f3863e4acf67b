"""Command line: ``python -m planner plan SCENE.json [--out RESULT.json] [--grid]``.

Exit codes: 0 a path was found; 1 a well-formed scene without a plan (status says which:
start or goal in collision, or no path); 2 malformed input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

import numpy as np

from planner.errors import InvalidInput
from planner.planner import PlanResult, plan
from planner.scene import Scene, parse_scene
from planner.shortcut import path_length


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as exit code 2 with one line (its default too)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {message} (see --help)\n")


def result_json(scene: Scene, result: PlanResult, with_grid: bool) -> dict[str, Any]:
    """The result object of the CLI contract (degrees at the boundary)."""
    out: dict[str, Any] = {
        "status": result.status,
        "message": result.message,
        "path_deg": np.degrees(result.path).tolist(),
        "length_deg": 0.0,
        "expanded": result.expanded,
        "timing_ms": {
            "map": result.timing.map_ms,
            "search": result.timing.search_ms,
            "shortcut": result.timing.shortcut_ms,
            "total": result.timing.total_ms,
        },
    }
    if result.status == "ok":
        # Exactly the requested start and goal, not their round trip through radians.
        out["path_deg"][0] = list(scene.start_deg)
        out["path_deg"][-1] = list(scene.goal_deg)
        out["length_deg"] = path_length(np.array(out["path_deg"]))
    if with_grid and result.grid is not None:
        g = result.grid
        (lo1, _), (lo2, _) = scene.arm.limits
        r_deg = math.degrees(g.resolution)
        out["grid"] = {
            "resolution_deg": r_deg,
            "theta1_deg": [math.degrees(lo1), math.degrees(lo1) + g.shape[0] * r_deg],
            "theta2_deg": [math.degrees(lo2), math.degrees(lo2) + g.shape[1] * r_deg],
            "shape": list(g.shape),
            "occupied_b64": base64.b64encode(np.packbits(g.occupied.ravel()).tobytes()).decode(),
        }
    return out


def _cmd_plan(args: argparse.Namespace) -> int:
    try:
        with open(args.scene, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        print(f"error: cannot read scene {args.scene}: {exc.strerror}", file=sys.stderr)
        return 2
    except UnicodeDecodeError:
        print(f"error: scene {args.scene} is not UTF-8 text", file=sys.stderr)
        return 2
    try:
        scene = parse_scene(text)
        result = plan(scene.arm, scene.obstacles, scene.start, scene.goal, scene.options)
    except InvalidInput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    payload = json.dumps(result_json(scene, result, args.grid), indent=2)
    if args.out:
        try:
            with open(args.out, "w", encoding="utf-8") as fh:
                fh.write(payload + "\n")
        except OSError as exc:
            print(f"error: cannot write {args.out}: {exc.strerror}", file=sys.stderr)
            return 2
    else:
        print(payload)
    return 0 if result.ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code."""
    parser = _Parser(prog="python -m planner", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plan", help="plan a path for a scene file")
    p.add_argument("scene", help="scene JSON file")
    p.add_argument("--out", help="write the result JSON here instead of stdout")
    p.add_argument("--grid", action="store_true", help="include the occupancy grid")
    args = parser.parse_args(argv)
    return _cmd_plan(args)
