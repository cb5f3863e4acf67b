"""Benchmark corner blending: each motion's duration stopping at every waypoint against blended.

Usage::

    python bench/bench_blending.py [--velocity-scale 0.25] [--no-execute]

One run starts the real service in-process (``app.testing.live_server.Server``, the simulated
robot) and plans, at the given speed: the paper target (-32.13, 130.18) deg for the middle arm
from the start, then every motion of the example procedure
(``examples/plans/mandible_reconstruction.json``) in order, each executed on the simulator
(so the next one starts where it ended, as in the operating room; ``--no-execute`` plans them
all from the start instead). For each: the path's waypoints, the rest-to-rest duration the
service reports for the same path and limits (``trajectory.rest_to_rest_duration_s``: what
the motion took before blending), the blended duration it will run, the saving, the largest
blend deviation bound, the certified clearance and the tracking envelope it keeps, and, when
executed, how the execution ended. Prints the medians and the total too. Exit code 0 whatever
the figures are.

The floor column is what no timing of the same path can beat: each joint has to cover its
travel along the path, sum_k |dq_i,k| over the segments, at no more than its (scaled) speed
limit, so the motion takes at least max_i sum_k |dq_i,k| / v_i, with unlimited acceleration
and jerk. A blend shortens a joint's travel only where that joint turns back at a corner, and
by no more than the corner's cut, so the floor holds for blended motions up to that. Against
it the saving any blending can reach is 1 - floor / rest-to-rest.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from app.console.surgical_procedure import load_procedure  # noqa: E402
from app.testing.live_server import Server  # noqa: E402
from bench.machine import load_average  # noqa: E402
from bench.tables import print_table  # noqa: E402
from robot_description.presets import PAPER_TARGET_DEG  # noqa: E402

TOKEN = "bench-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}", "X-Client": "bench"}
PLAN_FILE = _ROOT / "examples" / "plans" / "mandible_reconstruction.json"


def _floor_s(plan: dict[str, Any]) -> float:
    """max over joints of the joint's travel along the path over its scaled speed limit [s]
    (``joint_path`` in rad and m, ``speed_limits`` in deg/s and m/s)."""
    names = plan["joint_names"]
    path = np.asarray(plan["joint_path"], dtype=float)  # (waypoints, joints)
    travel = np.abs(np.diff(path, axis=0)).sum(axis=0)
    limits = plan["trajectory"]["speed_limits"]
    floor = 0.0
    for i, name in enumerate(names):
        v = float(limits[name]) if "lift" in name else math.radians(float(limits[name]))
        if travel[i] > 0 and v > 0:
            floor = max(floor, float(travel[i]) / v)
    return floor


def _run(srv: Server, label: str, arm: str, goal: dict[str, Any], scale: float,
         execute: bool) -> list[str]:
    c = srv.client
    r = c.post("/api/plans", json={"arm": arm, "goal": goal, "velocity_scale": scale},
               headers=AUTH)
    if r.status_code != 201:
        return [label, arm, "-", "-", "-", "-", "-", "-", "-", "-", "-",
                f"refused {r.status_code} {r.json().get('error')}"]
    plan = r.json()
    tr = plan["trajectory"]
    before, after = tr["rest_to_rest_duration_s"], tr["duration_s"]
    ended = "planned"
    if execute:
        c.post(f"/api/plans/{plan['id']}/approve", json={"hash": plan["hash"]}, headers=AUTH)
        r = c.post(f"/api/plans/{plan['id']}/execute", headers=AUTH)
        if r.status_code != 202:
            ended = f"execute {r.status_code}"
        else:
            deadline = time.monotonic() + after + 30
            while (st := c.get("/api/state").json())["state"] == "EXECUTING" \
                    and time.monotonic() < deadline:
                time.sleep(0.05)
            ended = st["state"]
    floor = _floor_s(plan)
    env = plan.get("envelope", {}).get("total_mm", float("nan"))
    clear = plan["verification"].get("min_cross_arm_clearance_mm", float("nan"))
    return [label, arm, str(len(plan["path_deg"])),
            f"{before:.2f}", f"{after:.2f}", f"{100 * (1 - after / before):.1f} %",
            f"{floor:.2f}", f"{100 * (1 - floor / before):.1f} %",
            f"{tr['blend_deviation_mm']:.1f}", f"{clear:.1f}", f"{env:.1f}", ended]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--velocity-scale", type=float, default=0.25)
    ap.add_argument("--no-execute", action="store_true")
    args = ap.parse_args()
    print(f"bench_blending: velocity_scale {args.velocity_scale}, load average "
          f"{load_average()}")
    rows: list[list[str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        srv = Server(Path(tmp), TOKEN, lease_timeout_s=60.0)
        try:
            paper = {"kind": "joints", "j2_deg": PAPER_TARGET_DEG[0],
                     "j3_deg": PAPER_TARGET_DEG[1]}
            rows.append(_run(srv, "paper target", "middle", paper, args.velocity_scale,
                             execute=False))
            procedure = load_procedure(PLAN_FILE)
            for k, m in enumerate(procedure.motions, 1):
                rows.append(_run(srv, f"{k}. {m.label}"[:48], m.arm, m.target.goal(),
                                 args.velocity_scale, execute=not args.no_execute))
        finally:
            srv.stop()
    print()
    print_table(["motion", "arm", "waypoints", "rest-to-rest s", "blended s", "saved",
                 "floor s", "most any blend saves", "deviation bound mm", "clearance mm",
                 "envelope mm", "ended"], rows)
    pairs = [(float(r[3]), float(r[4])) for r in rows if r[3] != "-"]
    multi = [(b, a) for (b, a), r in zip(pairs, [r for r in rows if r[3] != "-"],
                                         strict=True) if r[2] not in ("-", "2")]
    if pairs:
        savings = [1 - a / b for b, a in pairs if b > 0]
        print(f"\n  median saving {100 * statistics.median(savings):.1f} %, total "
              f"{sum(b for b, _ in pairs):.1f} s -> {sum(a for _, a in pairs):.1f} s")
    if multi:
        ms = [1 - a / b for b, a in multi if b > 0]
        print(f"  multi-waypoint motions: {len(multi)}, median saving "
              f"{100 * statistics.median(ms):.1f} %, worst {100 * min(ms):.1f} %")
        floors = [float(r[6]) for r in rows if r[3] != "-" and r[2] not in ("-", "2")]
        reach = [1 - f / b for f, (b, _) in zip(floors, multi, strict=True) if b > 0]
        print(f"  their floor (see the docstring): the most any blend of the same paths and "
              f"limits could save, median {100 * statistics.median(reach):.1f} %, best "
              f"{100 * max(reach):.1f} %")
    print(f"  load average at the end {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
