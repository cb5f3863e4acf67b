"""Benchmark the service's plan time for the paper target over HTTP, against the bare planner,
for this tree and a baseline tree (default: git revision ``main``) in one run.

Usage::

    python bench/bench_plan_time.py [--rev REV | --repo PATH] [--requests N] [--quick]
                                    [--save out.json]

The run starts the motion service twice as subprocesses (``python3 -m app --no-console --port
<free> --data-dir <tmp>``, the same token, the simulated robot at its start preset
``paper_v_a``, as ``bench/bench_safety.py`` does): once from this tree ("this") and once from
the baseline ("base": ``git archive REV`` exported read-only into a temporary directory, or
``--repo PATH``). In every round, in an order that rotates from round to round (so that a
drift of the machine's load hits all three alike), it times:

* ``POST /api/plans`` on this tree's service: the middle arm to the paper's target (J2, J3) =
  (-32.13, 130.18) deg with the clearance ladder and 25 % speed; the client's wall time from
  request to parsed answer, which includes the front door, the hand-off to a planning worker,
  the IK/scene/ladder, the planner, the trajectory, the certified 3D check, the hash, the
  audit record (fsync) and the JSON answer;
* the same request on the baseline's service;
* the bare planner in this process: ``planner.plan`` on the same planning scene
  (``robot_description.planning_scene`` at the preset) at the margin both services chose, the
  planner alone (no 3D check, no trajectory, no HTTP).

The robot never moves, so every request sees the same scene. Printed: median, p95 and worst
of each, the ratios (service / bare planner for each tree, base / this), what each service
reports of its own (``planning_ms``, the planner's ``total_ms``, the 3D check's sample count,
the certified minimum clearance), this tree's planning stages timed in-process in CPU time
(``--stages``: the whole computation, the planning scene, the motion bounds, the planner, the
time parameterisation, the certified 3D check) and issue 15's target: this tree's service
median under 30 ms. Times are wall clock (``time.perf_counter``) in ms but for the stages;
compare runs only at similar load averages (printed at the start and the end). It is a
measurement, not a test: the exit code is 0 whatever the figures; non-zero only when the
benchmark itself broke.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # runnable as a plain script from anywhere
    sys.path.insert(0, str(_ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

import planner  # noqa: E402
from bench.bench_safety import BenchBroke, ServiceProcess, free_port, tree_version  # noqa: E402
from bench.machine import load_average  # noqa: E402
from bench.tables import print_table  # noqa: E402
from robot_description.parameters import load_parameters  # noqa: E402
from robot_description.planning_scene import planning_scene  # noqa: E402
from robot_description.presets import preset_state  # noqa: E402

TOKEN = "bench-plan-time-0123456789abcdef"
ARM = "middle"
TARGET_DEG = (-32.13, 130.18)
"""The paper's V.A target of the middle arm (J2, J3) [deg]."""
PRESET = "paper_v_a"
"""Where the simulated robot starts."""
TARGET_MS = 30.0
"""Issue 15: the service's plan time for the paper target, median [ms]."""
BODY = {"arm": ARM, "goal": {"kind": "joints", "j2_deg": TARGET_DEG[0],
                             "j3_deg": TARGET_DEG[1]}}


def pct(values: Sequence[float], q: float) -> float:
    """The q-th percentile (nan for an empty sequence)."""
    return float(np.percentile(values, q)) if len(values) else math.nan


def export_tree(rev: str, into: Path) -> Path:
    """``git archive rev`` of this repository, extracted into ``into`` (read only: no checkout,
    no worktree)."""
    arch = subprocess.run(["git", "-C", str(_ROOT), "archive", rev], capture_output=True,
                          check=False, timeout=120)
    if arch.returncode != 0:
        raise BenchBroke(f"git archive {rev} failed: {arch.stderr.decode(errors='replace')}")
    subprocess.run(["tar", "-x", "-C", str(into)], input=arch.stdout, check=True, timeout=120)
    return into


class Service:
    """One service subprocess and its HTTP client."""

    def __init__(self, name: str, repo: Path, data_dir: Path) -> None:
        self.name, self.repo = name, repo
        self.proc = ServiceProcess(repo, data_dir, TOKEN, free_port())
        self.client: httpx.Client | None = None

    def start(self) -> None:
        self.proc.wait_ready()
        self.client = httpx.Client(base_url=f"http://127.0.0.1:{self.proc.port}", timeout=120,
                                   trust_env=False)

    def plan(self) -> tuple[float, dict[str, Any]]:
        """One plan request: (client wall time [ms], the answer)."""
        assert self.client is not None
        headers = {"Authorization": f"Bearer {TOKEN}", "X-Client": "bench-plan-time"}
        t0 = time.perf_counter()
        r = self.client.post("/api/plans", json=BODY, headers=headers)
        body = r.json()
        ms = (time.perf_counter() - t0) * 1e3
        if r.status_code != 201:
            raise BenchBroke(f"{self.name}: plan failed {r.status_code}: {r.text[:400]}\n"
                             + self.proc.log_tail())
        return ms, body

    def stop(self) -> None:
        if self.client is not None:
            self.client.close()
        self.proc.stop()


def bare_planner(margin_mm: float) -> tuple[Any, Any]:
    """(a callable timing one bare planner.plan [ms] -> its result, the scene) for the preset's
    planning scene at ``margin_mm``."""
    params = load_parameters()
    state = preset_state(params, PRESET)
    scene = planning_scene(params, state, ARM, ())
    goal = np.radians(TARGET_DEG)
    opts = planner.PlannerOptions(resolution=math.radians(1.0), clearance=margin_mm / 1e3)

    def run() -> tuple[float, planner.PlanResult]:
        t0 = time.perf_counter()
        res = planner.plan(scene.arm, scene.obstacles, scene.start, goal, opts)
        return (time.perf_counter() - t0) * 1e3, res

    return run, scene


def stages(rounds: int) -> dict[str, list[float]]:
    """This tree's planning stages in this process, CPU time [ms] (``time.process_time``: the
    machine's other load does not count), ``rounds`` each, interleaved: the whole
    ``PlanComputer.compute`` of the paper target, and on their own the planning scene, the
    three arms' motion bounds, the planner at the margin compute chose, the time
    parameterisation and the certified 3D check of the planned path."""
    from app.bridge.base import TrackingLimits
    from app.motion.trajectory import parameterise
    from app.service.models import JointGoal
    from app.service.options import ServiceOptions
    from app.service.planning import PlanComputer, PlanInputs
    from robot_description.path_check import check_path

    params = load_parameters()
    state = preset_state(params, PRESET)
    joints = [j for a in params.arms.values() for j in a.joints]
    active = {j.name: state.get(j.name, 0.0) for j in joints if not j.passive}
    passive = {j.name: state.get(j.name, 0.0) for j in joints if j.passive}
    # The simulated bridge's windows (0.1 deg, 0.2 mm for the lifts) and trip delay (5 ms).
    win = {n: (2e-4 if "lift" in n else math.radians(0.1)) for n in active}
    tracking = TrackingLimits(win, 0.005, {n: math.inf for n in active})
    opts = ServiceOptions()
    pc = PlanComputer(params, opts)
    inputs = PlanInputs(ARM, JointGoal(j2_deg=TARGET_DEG[0], j3_deg=TARGET_DEG[1]), 0.25,
                        None, active, passive, (), tracking, opts.calibration_margin_m)
    out = pc.compute(inputs)
    full_state = {**active, **passive}
    start6 = out.plan.joint_path[0]
    margin = out.plan.clearance_margin_m
    res: dict[str, list[float]] = {k: [] for k in (
        "compute", "scene", "bounds", "planner", "parameterise", "check")}

    def cpu(key: str, f: Any) -> Any:
        t0 = time.process_time()
        r = f()
        res[key].append((time.process_time() - t0) * 1e3)
        return r

    for _ in range(rounds):
        cpu("compute", lambda: pc.compute(inputs))
        scene = cpu("scene", lambda: planning_scene(params, full_state, ARM, ()))
        cpu("bounds", lambda: pc.bounds(full_state))
        po = planner.PlannerOptions(resolution=math.radians(opts.resolution_deg),
                                    clearance=margin)
        r = cpu("planner", lambda po=po, scene=scene: planner.plan(
            scene.arm, scene.obstacles, scene.start, np.radians(TARGET_DEG), po))
        path = pc.joint_path(start6, out.plan.joint_path[-1], r.path)
        cpu("parameterise", lambda path=path: parameterise(params, ARM, path, {}, 0.25,
                                                           opts.dt))
        cpu("check", lambda path=path: check_path(
            pc._checker, ARM, full_state, path, max_step_rad=opts.verify_step_rad,
            min_distance_m=opts.verify_min_distance_m, min_tol_m=opts.verify_min_tol_m))
    return res


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="main", help="baseline git revision (default main)")
    ap.add_argument("--repo", type=Path, default=None,
                    help="baseline tree instead of --rev (a checkout of the service)")
    ap.add_argument("--requests", type=int, default=None, help="rounds (default 60)")
    ap.add_argument("--quick", action="store_true", help="20 rounds")
    ap.add_argument("--save", type=Path, default=None, help="write every sample as JSON")
    ap.add_argument("--stages", type=int, default=20,
                    help="rounds of this tree's in-process stage timing (0: none)")
    args = ap.parse_args(argv)
    n = args.requests or (20 if args.quick else 60)

    print(f"bench_plan_time: python {platform.python_version()}, {os.cpu_count()} cpus, "
          f"load average {load_average()}")
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        if args.repo is not None:
            base_repo, base_what = args.repo.resolve(), f"--repo {args.repo}"
        else:
            (t / "base").mkdir()
            base_repo = export_tree(args.rev, t / "base")
            rev = subprocess.run(["git", "-C", str(_ROOT), "log", "-1", "--format=%h %s",
                                  args.rev], capture_output=True, text=True, check=False)
            base_what = f"git archive {args.rev} ({rev.stdout.strip()[:70]})"
        print(f"  this: {_ROOT} ({tree_version(_ROOT)})")
        print(f"  base: {base_what}")
        print(f"  {n} rounds: POST /api/plans {BODY['goal']} on each service, and the bare "
              "planner in-process, order rotating per round")
        (t / "d_this").mkdir()
        (t / "d_base").mkdir()
        this = Service("this", _ROOT, t / "d_this")
        base = Service("base", base_repo, t / "d_base")
        try:
            this.start()
            base.start()
            for _ in range(3):  # warm-up: imports, worker caches, first planning scene
                _, b_this = this.plan()
                _, b_base = base.plan()
            margin = b_this["clearance_margin_mm"]
            if b_base["clearance_margin_mm"] != margin:
                print(f"  NOTE: the margins differ: this {margin} mm, base "
                      f"{b_base['clearance_margin_mm']} mm; the bare planner uses this tree's")
            run_bare, _ = bare_planner(margin)
            for _ in range(3):
                run_bare()
            out: dict[str, list[float]] = {k: [] for k in (
                "this_http", "base_http", "bare", "this_reported", "base_reported",
                "this_planner", "base_planner", "this_samples", "base_samples")}
            mins: dict[str, list[float]] = {"this": [], "base": []}
            same_path = True
            bare_path = None
            jobs = ("this", "base", "bare")
            for i in range(n):
                for job in jobs[i % 3:] + jobs[:i % 3]:
                    if job == "bare":
                        ms, res = run_bare()
                        if not res.ok:
                            raise BenchBroke(f"bare planner failed: {res.message}")
                        out["bare"].append(ms)
                        bare_path = np.degrees(res.path)
                        continue
                    svc = this if job == "this" else base
                    ms, body = svc.plan()
                    out[f"{job}_http"].append(ms)
                    out[f"{job}_reported"].append(body["planning_ms"])
                    out[f"{job}_planner"].append(body["planner"]["total_ms"])
                    out[f"{job}_samples"].append(body["verification"]["n_samples"])
                    mins[job].append(body["verification"]["min_cross_arm_clearance_mm"])
                    if not body["verification"]["certified"]:
                        raise BenchBroke(f"{job}: plan not certified: {body['verification']}")
                    if job == "this":
                        b_this = body
                    else:
                        b_base = body
                same_path &= bool(np.allclose(b_this["path_deg"], b_base["path_deg"],
                                              atol=1e-9))
        finally:
            this.stop()
            base.stop()

    print(f"\nPlan time for the paper target [ms] ({n} samples each; margin {margin} mm)")
    rows = []
    for key, label in (("this_http", "this tree: HTTP POST /api/plans"),
                       ("base_http", "base: HTTP POST /api/plans"),
                       ("bare", "bare planner.plan (this process)"),
                       ("this_reported", "  this: planning_ms it reports"),
                       ("base_reported", "  base: planning_ms it reports"),
                       ("this_planner", "  this: its planner's total_ms"),
                       ("base_planner", "  base: its planner's total_ms")):
        v = out[key]
        rows.append([label, f"{pct(v, 50):.2f}", f"{pct(v, 95):.2f}", f"{max(v):.2f}"])
    print_table(["", "median", "p95", "worst"], rows)
    med = {k: pct(v, 50) for k, v in out.items()}
    worst = {k: max(v) for k, v in out.items() if v}
    print("\n  ratios (median / worst):")
    for a, b, what in (("this_http", "bare", "this service / bare planner"),
                       ("base_http", "bare", "base service / bare planner"),
                       ("base_http", "this_http", "base / this (speed-up)")):
        print(f"    {what}: {med[a] / med[b]:.2f}x / {worst[a] / worst[b]:.2f}x")
    print(f"  3D check samples per plan: this {med['this_samples']:.0f}, base "
          f"{med['base_samples']:.0f}; certified minimum clearance to the other arms: this "
          f"{np.median(mins['this']):.2f} mm, base {np.median(mins['base']):.2f} mm")
    print(f"  same (J2, J3) path from both services in every round: {same_path}; bare planner "
          f"path {None if bare_path is None else np.round(bare_path, 2).tolist()} deg")
    st: dict[str, list[float]] = {}
    if args.stages > 0:
        st = stages(args.stages)
        print(f"\nThis tree's stages in-process, CPU time [ms] ({args.stages} rounds each, "
              "interleaved; the parts are timed on their own)")
        print_table(["", "median", "min"],
                    [[k, f"{pct(v, 50):.2f}", f"{min(v):.2f}"] for k, v in st.items()])
    ok = med["this_http"] < TARGET_MS
    print(f"\nTarget (issue 15 item 4): this tree's service median < {TARGET_MS:g} ms over "
          f"HTTP: {med['this_http']:.1f} ms -> {'PASS' if ok else 'FAIL'}")
    print(f"load average at the end {load_average()}")
    if args.save is not None:
        args.save.write_text(json.dumps({"samples": out, "min_clearance_mm": mins,
                                         "margin_mm": margin, "same_path": same_path,
                                         "stages_cpu_ms": st}, indent=1))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BenchBroke as exc:
        print(f"BENCH BROKE: {exc}", file=sys.stderr)
        sys.exit(2)
