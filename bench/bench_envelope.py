"""What each following-error window costs: the tracking envelope it implies, and how many of the
procedure's motions and of the planner's benchmark scenes still find a path with the envelope
as their clearance floor.

Usage::

    python bench/bench_envelope.py [--speeds 0.25,1.0] [--windows 0.05,0.1,0.2,0.5,1.0]

For each window (revolute joints; lifts at 2 um per 0.01 deg, i.e. 0.2 mm at 0.1 deg) and each
bridge (the simulator halts at once after one 5 ms tick; the CANopen bridge trips after 3
periods of 10 ms and quick-stops at the acceleration limits) it prints the middle arm's
envelope at the paper's preset (tracking, holding, stopping, calibration 2 mm, total), then:

* **procedure**: the separation-time procedure's 8 motions (app/console/procedure.py), each
  planned in sequence from the previous goal by the service's own planning pipeline
  (app.service.planning.PlanComputer) with that envelope, counted as planned or refused;
* **scenes**: the planner's 17 benchmark scenes (bench/scenes.py) planned with the envelope as
  the planar clearance, counted as path found (of those that have one at clearance 0).

The baseline is the window-free case (envelope = calibration only), in the same run.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

import planner  # noqa: E402
from app.bridge.base import TrackingLimits  # noqa: E402
from app.console.procedure import SEPARATION_TIME_PROCEDURE  # noqa: E402
from app.service import errors as err  # noqa: E402
from app.service.models import JointGoal  # noqa: E402
from app.service.options import ServiceOptions  # noqa: E402
from app.service.planning import PlanComputer, PlanInputs  # noqa: E402
from bench.scenes import NAMED as SCENES  # noqa: E402  (the 17 hand-made scenes)
from robot_description.parameters import ARM_NAMES, load_parameters  # noqa: E402
from robot_description.presets import preset_state  # noqa: E402

CALIBRATION_M = 0.002


def limits(names: list[str], window_deg: float, bridge: str, params: object) -> TrackingLimits:
    """The tracking limits of ``bridge`` ("sim" or "canopen") at ``window_deg``."""
    w = {n: (window_deg * 2e-3 if "lift" in n else math.radians(window_deg)) for n in names}
    if bridge == "sim":
        return TrackingLimits(w, 0.005, {n: math.inf for n in names})
    decel = {}
    for n in names:
        arm = n.split("_")[0]
        decel[n] = params.arm(arm).joint(n).acceleration  # type: ignore[attr-defined]
    return TrackingLimits(w, 3 * 0.010, decel)


def procedure(pc: PlanComputer, state: dict[str, float], passive: dict[str, float],
              lim: TrackingLimits, speed: float) -> tuple[int, int, list[str]]:
    """(planned, total, refusals) of the procedure's motions in sequence."""
    active = dict(state)
    ok, total, why = 0, 0, []
    for step in SEPARATION_TIME_PROCEDURE:
        for m in step.motions:
            total += 1
            try:
                out = pc.compute(PlanInputs(m.arm, JointGoal(j2_deg=m.j2_deg, j3_deg=m.j3_deg),
                                            speed, None, active, passive, (), lim,
                                            CALIBRATION_M))
            except err.ServiceError as exc:
                why.append(f"{m.arm} -> ({m.j2_deg:g}, {m.j3_deg:g}): {exc.code}")
                # The motion did not happen; the procedure goes on from where the arm is.
                continue
            ok += 1
            active[f"{m.arm}_j2_shoulder"] = math.radians(m.j2_deg)
            active[f"{m.arm}_j3_elbow"] = math.radians(m.j3_deg)
            del out
    return ok, total, why


def scenes(clearance_m: float) -> tuple[int, int]:
    """(found, solvable) over the benchmark scenes with ``clearance_m`` as the margin."""
    found = solvable = 0
    for sc in SCENES.values():
        if not sc.expect_path:
            continue
        solvable += 1
        res = planner.plan(sc.arm, list(sc.obstacles), sc.start, sc.goal,
                           planner.PlannerOptions(resolution=math.radians(1.0),
                                                  clearance=clearance_m))
        found += bool(res.ok)
    return found, solvable


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--windows", default="0.05,0.1,0.2,0.5,1.0",
                    help="following-error windows of the revolute joints [deg]")
    ap.add_argument("--speeds", default="0.25,1.0", help="velocity scales")
    args = ap.parse_args(argv)
    windows = [float(x) for x in args.windows.split(",")]
    speeds = [float(x) for x in args.speeds.split(",")]
    params = load_parameters()
    full = preset_state(params, "paper_v_a")
    active = {j.name: full.get(j.name, 0.0) for a in ARM_NAMES for j in params.arm(a).joints
              if not j.passive}
    passive = {j.name: full.get(j.name, 0.0) for a in ARM_NAMES for j in params.arm(a).joints
               if j.passive}
    names = list(active)
    pc = PlanComputer(params, ServiceOptions())
    t0 = time.perf_counter()
    print("Tracking envelope of the middle arm at the paper preset, and what it costs")
    print(f"  calibration margin {CALIBRATION_M * 1e3:g} mm; procedure = 8 motions in "
          f"sequence; scenes = bench/scenes.py with a path at clearance 0\n")
    header = (f"  {'bridge':7} {'speed':>5} {'window':>7} {'tracking':>8} {'holding':>7} "
              f"{'stopping':>8} {'total':>6}  {'procedure':>9}  {'scenes':>6}")
    print(header)
    print("  " + "-" * (len(header) - 2))
    base_scenes = scenes(CALIBRATION_M)
    for bridge in ("sim", "canopen"):
        for speed in speeds:
            zero = TrackingLimits({n: 0.0 for n in names}, 0.0, {n: math.inf for n in names})
            ok, total, _ = procedure(pc, active, passive, zero, speed)
            print(f"  {bridge:7} {speed:5.2f} {'none':>7} {0:8.2f} {0:7.2f} {0:8.2f} "
                  f"{CALIBRATION_M * 1e3:6.2f}  {ok:>4}/{total:<4}  "
                  f"{base_scenes[0]:>2}/{base_scenes[1]:<3} (baseline)")
            for wd in windows:
                lim = limits(names, wd, bridge, params)
                env = pc.envelope("middle", {**active, **passive}, lim, speed, CALIBRATION_M)
                ok, total, why = procedure(pc, active, passive, lim, speed)
                found, solvable = scenes(env.total)
                print(f"  {bridge:7} {speed:5.2f} {wd:6.2f}d {env.tracking * 1e3:8.2f} "
                      f"{env.holding * 1e3:7.2f} {env.stopping * 1e3:8.2f} "
                      f"{env.total * 1e3:6.2f}  {ok:>4}/{total:<4}  {found:>2}/{solvable:<3}"
                      + (f"  refused: {'; '.join(why)}" if why else ""))
    print(f"\n  ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
