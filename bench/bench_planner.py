"""Benchmark the analytic planner against the brute-force baseline on the fixed scenes.

Usage::

    python bench/bench_planner.py [--quick] [--save out.json]

One run measures, after a warmup, every scene of :data:`bench.scenes.SCENES` at 1, 0.5 and
0.25 deg: the planner's map (:func:`planner.build_grid`), its whole :func:`planner.plan` and the
stages it reports, and the baseline's map and whole plan (:mod:`bench.baseline`). It then
prints the no-path answer times, peak memory, path length against a reference shortest path,
the effect of the A* weight, the free space the conservative grid gives up, the agreement of
planner and baseline on path existence, and the issue's targets next to the figures.

Times are wall clock (:func:`time.perf_counter`) in milliseconds, angles in radians unless a
column says deg, lengths of joint-space paths in radians.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # runnable as a plain script from anywhere
    sys.path.insert(0, str(_ROOT))
# A memory child measuring another tree's planner (today's main) imports it from there.
_PLANNER_ROOT = os.environ.get("BENCH_PLANNER_ROOT")
if _PLANNER_ROOT:
    sys.path.insert(0, _PLANNER_ROOT)

import numpy as np  # noqa: E402
import scipy  # noqa: E402

from bench import baseline  # noqa: E402
from bench.baseline import path_length  # noqa: E402
from bench.machine import load_average  # noqa: E402
from bench.scenes import SCENES, Scene, check_scene  # noqa: E402
from planner import PlannerOptions, build_grid, plan  # noqa: E402

WEIGHTS = (0.5, 0.6, 0.7, 0.8, 0.9)


@dataclass(frozen=True)
class RunConfig:
    """What one run measures.

    Attributes:
        resolutions_deg: Grid resolutions timed [deg].
        repeats: Timed repetitions per scene at each resolution.
        reference_deg: Resolution of the reference shortest-path computation [deg].
        free_space_deg: Resolutions of the free-space-cost table [deg].
        memory_scenes: Scenes whose peak memory is measured at 0.25 deg.
        trace_baseline: Also run the baseline under tracemalloc (scenes with a path only).
        weights: Run the A* weight sweep.
        baseline_no_path_below_deg: Below this resolution [deg] the baseline is not run on the
            no-path scenes (its A* floods a whole component: minutes at 0.25 deg; the speed
            targets are judged on the scenes with a path, the no-path answer at 1 deg).
    """

    resolutions_deg: tuple[float, ...]
    repeats: dict[float, int]
    reference_deg: float
    free_space_deg: tuple[float, ...]
    memory_scenes: tuple[str, ...]
    trace_baseline: bool
    weights: bool = True
    baseline_no_path_below_deg: float = 0.0


#: Default run: every figure at 1, 0.5 and 0.25 deg (~5-7 minutes on 2 cores).
DEFAULT = RunConfig(
    resolutions_deg=(1.0, 0.5, 0.25),
    repeats={1.0: 5, 0.5: 3, 0.25: 2},
    reference_deg=0.25,
    # The exact centre check behind this table is the slow exhaustive map (0.2-1 s a scene at
    # 1 deg, 16x that at 0.25 deg), so it runs at 1 deg only.
    free_space_deg=(1.0,),
    # 12 obstacles; widest detour; a three-arm layout; the widest no-path flood of the baseline
    memory_scenes=("segments_07", "side_arms_reach_in", "three_arm_06", "no_path_shoulder_bar"),
    trace_baseline=True,
)
#: --light: every resolution, fewer repeats, no weight sweep (a loaded machine).
LIGHT = RunConfig(
    resolutions_deg=(1.0, 0.5, 0.25),
    repeats={1.0: 2, 0.5: 1, 0.25: 1},
    reference_deg=1.0,
    free_space_deg=(),
    memory_scenes=("segments_07", "three_arm_06"),
    trace_baseline=True,
    weights=False,
    baseline_no_path_below_deg=0.5,
)
#: --quick: 1 and 0.5 deg only, fewer repeats, coarser reference (~1-1.5 minutes).
QUICK = RunConfig(
    resolutions_deg=(1.0, 0.5),
    repeats={1.0: 2, 0.5: 1},
    reference_deg=0.5,
    free_space_deg=(1.0,),
    memory_scenes=("segments_07",),
    trace_baseline=False,
)

# The targets of issue 15.
TARGET_MAP_MS = 1.0  # analytic map, median over the scenes, at 1 deg
TARGET_PLAN_SPEEDUP = 2.0  # whole plan vs the baseline, median and worst case, every resolution
TARGET_NO_PATH_MS = 5.0  # every no-path scene, its median
TARGET_EXCESS_MEDIAN = 1.0  # % over the best known length, median over the scenes
#: Peak memory at 0.25 deg is compared with this git revision's planner, in the same run.
COMPARE_REF = "main"


# --------------------------------------------------------------------------- records


@dataclass
class Sample:
    """One timed repetition of one scene at one resolution (times in ms)."""

    scene: str
    res_deg: float
    planner_grid_ms: float
    planner_grid_warm_ms: float
    planner_map_ms: float
    planner_search_ms: float
    planner_shortcut_ms: float
    planner_total_ms: float
    planner_status: str
    planner_length: float
    planner_raw_length: float
    planner_expanded: int
    baseline_map_ms: float
    baseline_search_ms: float
    baseline_shortcut_ms: float
    baseline_total_ms: float
    baseline_status: str
    baseline_length: float
    baseline_raw_length: float
    baseline_expanded: int
    ref_grid_warm_ms: float = math.nan
    ref_total_ms: float = math.nan
    ref_status: str = ""
    ref_length: float = math.nan


@dataclass
class Report:
    """Everything the run measured, for ``--save``."""

    meta: dict = field(default_factory=dict)
    samples: list[Sample] = field(default_factory=list)
    reference: dict = field(default_factory=dict)
    weights: list[dict] = field(default_factory=list)
    free_space: list[dict] = field(default_factory=list)
    memory: list[dict] = field(default_factory=list)
    speed: dict = field(default_factory=dict)
    targets: list[dict] = field(default_factory=list)


# --------------------------------------------------------------------------- helpers


def ms_since(t0: float) -> float:
    """Milliseconds elapsed since the perf_counter reading t0."""
    return (time.perf_counter() - t0) * 1e3


def median(values: Sequence[float]) -> float:
    """Median (nan for an empty sequence)."""
    return statistics.median(values) if values else math.nan


def fmt(x: float, digits: int = 1) -> str:
    """A number for a table cell ('-' for nan)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}f}"


def print_table(
    headers: Sequence[str], rows: Sequence[Sequence[str]], align: str = "", indent: str = "  "
) -> None:
    """Plain-text table.

    Args:
        align: One letter per column, "l" or "r"; missing letters mean: first column left,
            the others right.
    """
    cols = list(zip(headers, *rows, strict=True))
    widths = [max(len(str(c)) for c in col) for col in cols]

    def line(cells: Sequence[str]) -> str:
        parts = []
        for k, (c, w) in enumerate(zip(cells, widths, strict=True)):
            left = align[k] == "l" if k < len(align) else k == 0
            parts.append(str(c).ljust(w) if left else str(c).rjust(w))
        return (indent + "  ".join(parts)).rstrip()

    print(line(headers))
    print(indent + "  ".join("-" * w for w in widths))
    for row in rows:
        print(line(row))


def verdict(ok: bool) -> str:
    """PASS / FAIL."""
    return "PASS" if ok else "FAIL"


def timed(fn: Callable[[], object]) -> tuple[object, float]:
    """Call fn once after a garbage collection; return (result, elapsed ms)."""
    gc.collect()
    t0 = time.perf_counter()
    out = fn()
    return out, ms_since(t0)


def _json_safe(x: object) -> object:
    """Replace nan/inf by None and numpy scalars by Python numbers, recursively."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def rad(deg: float) -> float:
    """Degrees to radians."""
    return math.radians(deg)


# --------------------------------------------------------------------------- measurements


def load_ref_planner(ref: str, into: Path) -> object | None:
    """``ref``'s planner package (today's main), importable beside ours as ``planner_ref``.

    Exported with ``git archive`` (read only) into ``into``, its absolute ``planner``
    imports renamed, then imported. None when git cannot export it.
    """
    import importlib
    import re

    if export_planner(ref, into / "export") is None:
        return None
    src, dst = into / "export" / "planner", into / "planner_ref"
    dst.mkdir()
    for f in src.glob("*.py"):
        text = re.sub(r"\b(from|import) planner\b", r"\1 planner_ref", f.read_text())
        (dst / f.name).write_text(text)
    sys.path.insert(0, str(into))
    return importlib.import_module("planner_ref")


REF_PLANNER: object | None = None  # set by main() when the comparison tree is available


def _ref_inputs(scene: Scene) -> tuple[object, list]:
    """The scene's arm and obstacles as the reference planner's own classes."""
    mod = REF_PLANNER
    arm = mod.PlanarArm(scene.arm.l1, scene.arm.w1, scene.arm.l2, scene.arm.w2, scene.arm.limits)
    obstacles = [
        mod.PointObstacle(o.p, o.radius) if hasattr(o, "p") else mod.SegmentObstacle(o.a, o.b,
                                                                                     o.radius)
        for o in scene.obstacles
    ]
    return arm, obstacles


def run_once(scene: Scene, res_deg: float, run_baseline: bool = True) -> Sample:
    """Time the planner's map and plan, main's plan and the baseline's plan once each."""
    res = rad(res_deg)
    obstacles = list(scene.obstacles)
    _, grid_ms = timed(lambda: build_grid(scene.arm, obstacles, res))
    # Warm: the same map again, as the console rebuilds it while a target is dragged.
    warm_ms = median([timed(lambda: build_grid(scene.arm, obstacles, res))[1] for _ in range(3)])
    opts = PlannerOptions(resolution=res)
    p, _ = timed(lambda: plan(scene.arm, obstacles, scene.start, scene.goal, opts))
    ref: dict = {}
    if REF_PLANNER is not None:
        mod = REF_PLANNER
        r_arm, r_obs = _ref_inputs(scene)
        r_warm = median([timed(lambda: mod.build_grid(r_arm, r_obs, res))[1] for _ in range(3)])
        r, _ = timed(lambda: mod.plan(r_arm, r_obs, scene.start, scene.goal,
                                      mod.PlannerOptions(resolution=res)))
        ref = {"ref_grid_warm_ms": r_warm, "ref_total_ms": r.timing.total_ms,
               "ref_status": r.status, "ref_length": r.length if r.status == "ok" else math.nan}
    # The baseline as issue 15 timed it: its map and heapq A*, no shortcutting.
    if not run_baseline:
        nan = math.nan
        b = baseline.BaselineResult("skipped", "", np.empty((0, 2)), np.empty((0, 2)), nan, nan,
                                    0, baseline.BaselineTiming(nan, nan, nan, nan), None)
    else:
        b, _ = timed(lambda: baseline.plan(scene.arm, obstacles, scene.start, scene.goal, res,
                                           do_shortcut=False))
    return Sample(
        scene=scene.name,
        res_deg=res_deg,
        planner_grid_ms=grid_ms,
        planner_grid_warm_ms=warm_ms,
        planner_map_ms=p.timing.map_ms,
        planner_search_ms=p.timing.search_ms,
        planner_shortcut_ms=p.timing.shortcut_ms,
        planner_total_ms=p.timing.total_ms,
        planner_status=p.status,
        planner_length=p.length if p.status == "ok" else math.nan,
        planner_raw_length=path_length(p.grid_path) if p.status == "ok" else math.nan,
        planner_expanded=p.expanded,
        baseline_map_ms=b.timing.map_ms,
        baseline_search_ms=b.timing.search_ms,
        baseline_shortcut_ms=b.timing.shortcut_ms,
        baseline_total_ms=b.timing.total_ms,
        baseline_status=b.status,
        baseline_length=b.length,
        baseline_raw_length=b.raw_length,
        baseline_expanded=b.expanded,
        **ref,
    )


def warmup(scenes: Sequence[Scene]) -> float:
    """Untimed first calls (imports, caches, allocator): return seconds spent.

    The planner runs every scene once at 1 deg; the baseline runs one scene with a path and
    one without (its cost is steady numpy and heap work, not first-call overhead).
    """
    t0 = time.perf_counter()
    opts = PlannerOptions()
    for scene in scenes:
        plan(scene.arm, list(scene.obstacles), scene.start, scene.goal, opts)
        build_grid(scene.arm, list(scene.obstacles), opts.resolution)
        if REF_PLANNER is not None:
            r_arm, r_obs = _ref_inputs(scene)
            REF_PLANNER.plan(r_arm, r_obs, scene.start, scene.goal, REF_PLANNER.PlannerOptions())
    for ok in (True, False):
        scene = next(s for s in scenes if s.expect_path == ok and len(s.obstacles) > 1)
        baseline.plan(
            scene.arm, list(scene.obstacles), scene.start, scene.goal, opts.resolution,
            do_shortcut=False,
        )
    return time.perf_counter() - t0


def reference_lengths(
    scenes: Sequence[Scene],
    samples: Sequence[Sample],
    weight_runs: Sequence[dict],
    ref_deg: float,
    cached: dict[str, dict] | None = None,
) -> dict[str, dict]:
    """Best known path length per scene with a path [rad], and where it came from.

    Candidates: the planner at ``ref_deg`` with w = 0.5 and scipy's Dijkstra on the planner's
    ``ref_deg`` grid, both tightened by :func:`bench.reference.tighten`, and every planner and
    baseline path of the run. With ``cached`` (a previous run's result, ``--reference``), a
    scene's cached best replaces the two expensive candidates (it is a collision-free path's
    length, so still an upper bound on the shortest).
    """
    from bench import reference  # lazy: scipy.sparse stays out of the memory-measuring child

    out: dict[str, dict] = {}
    res = rad(ref_deg)
    for scene in scenes:
        if not scene.expect_path:
            continue
        t0 = time.perf_counter()
        obstacles = list(scene.obstacles)
        checks = reference.SegmentBatch(scene.arm, obstacles)
        cands: dict[str, float] = {}
        if cached and scene.name in cached:
            cands[f"cached: {cached[scene.name]['source']}"] = cached[scene.name]["length"]
        else:
            p = plan(scene.arm, obstacles, scene.start, scene.goal, PlannerOptions(res, weight=0.5))
            if p.status == "ok":
                cands[f"planner {ref_deg:g} deg w=0.5"] = p.length
                tight = reference.tighten(p.path, checks)
                cands[f"planner {ref_deg:g} deg w=0.5 +tighten"] = path_length(tight)
            grid = build_grid(scene.arm, obstacles, res)
            dj = reference.grid_path(scene, grid.occupied, grid.lo, res)
            if dj is not None:
                cands[f"dijkstra {ref_deg:g} deg +tighten"] = path_length(
                    reference.tighten(dj, checks)
                )
        for s in samples:
            if s.scene == scene.name and s.planner_status == "ok":
                cands[f"planner {s.res_deg:g} deg"] = s.planner_length
            if s.scene == scene.name and s.baseline_status == "ok":
                cands[f"baseline {s.res_deg:g} deg"] = s.baseline_length
            if s.scene == scene.name and s.ref_status == "ok":
                cands[f"{COMPARE_REF} {s.res_deg:g} deg"] = s.ref_length
        for w in weight_runs:
            if w["scene"] == scene.name and w["status"] == "ok":
                cands[f"planner 1 deg w={w['weight']:g}"] = w["length"]
        best = min(cands, key=cands.get) if cands else ""
        out[scene.name] = {
            "length": cands.get(best, math.nan),
            "source": best,
            "candidates": cands,
            "seconds": time.perf_counter() - t0,
        }
    return out


def weight_sweep(scenes: Sequence[Scene]) -> list[dict]:
    """Planner (and baseline search) at 1 deg for each A* weight, scenes with a path."""
    res = rad(1.0)
    runs: list[dict] = []
    for scene in scenes:
        if not scene.expect_path:
            continue
        obstacles = list(scene.obstacles)
        bgrid = baseline.build_grid(scene.arm, obstacles, res)
        top = np.array(bgrid.occupied.shape) - 1
        cells = [
            tuple(int(k) for k in np.clip(np.floor((q - bgrid.lo) / res), 0, top))
            for q in (scene.start, scene.goal)
        ]
        for w in WEIGHTS:
            gc.collect()
            p = plan(scene.arm, obstacles, scene.start, scene.goal, PlannerOptions(res, weight=w))
            _, b_exp = baseline.astar(bgrid.occupied, cells[0], cells[1], w)
            runs.append(
                {
                    "scene": scene.name,
                    "weight": w,
                    "status": p.status,
                    "expanded": p.expanded,
                    "raw_length": path_length(p.grid_path) if p.status == "ok" else math.nan,
                    "length": p.length if p.status == "ok" else math.nan,
                    "total_ms": p.timing.total_ms,
                    "baseline_expanded": b_exp,
                }
            )
    return runs


def free_space(scenes: Sequence[Scene], resolutions: Sequence[float]) -> list[dict]:
    """Blocked fractions: planner grid, baseline grid, and cell centres truly in collision."""
    rows: list[dict] = []
    for res_deg in resolutions:
        res = rad(res_deg)
        bound = baseline.displacement_bound(scenes[0].arm, res / 2.0, res / 2.0)
        for scene in scenes:
            obstacles = list(scene.obstacles)
            occ = build_grid(scene.arm, obstacles, res).occupied
            c = baseline.centre_clearance(scene.arm, obstacles, res)
            rows.append(
                {
                    "scene": scene.name,
                    "res_deg": res_deg,
                    "planner_blocked": float(occ.mean()),
                    "baseline_blocked": float((c <= bound).mean()),
                    "exact_centres": float((c <= 0.0).mean()),
                    # A conservative grid must block every cell whose centre collides.
                    "planner_misses": int(np.count_nonzero(~occ & (c <= 0.0))),
                }
            )
    return rows


def _vm_hwm_mb() -> float:
    """Peak resident set size of this process's address space [MB] (Linux VmHWM; else nan).

    Unlike ``ru_maxrss``, VmHWM starts afresh at exec: on Linux ``ru_maxrss`` of a spawned
    child (and so ``RUSAGE_CHILDREN`` in the parent) also carries the parent's peak RSS at the
    time of the fork, which would charge the benchmark's own arrays to the plan.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def child_memory(kind: str, scene_name: str, res_deg: float, trace: bool) -> None:
    """Subprocess entry: plan one scene once and print peak memory as one JSON line [MB]."""
    scene = SCENES[scene_name]
    res = rad(res_deg)
    obstacles = list(scene.obstacles)
    hwm0 = _vm_hwm_mb()
    if trace:
        import tracemalloc

        tracemalloc.start()
    if kind == "planner":
        status = plan(scene.arm, obstacles, scene.start, scene.goal, PlannerOptions(res)).status
    else:
        status = baseline.plan(
            scene.arm, obstacles, scene.start, scene.goal, res, do_shortcut=False
        ).status
    traced = math.nan
    if trace:
        traced = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    import planner as imported

    out = {
        "status": status,
        "planner": str(Path(imported.__file__).resolve().parent),
        "hwm_imports_mb": hwm0,
        "hwm_peak_mb": _vm_hwm_mb(),
        "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "traced_peak_mb": traced,
    }
    print(json.dumps(out))


def export_planner(ref: str, into: Path) -> Path | None:
    """Write ``ref``'s ``planner/`` package into the directory ``into`` (``git archive``, read
    only: no checkout or worktree changes); return ``into``, or None when git cannot."""
    import io
    import tarfile

    try:
        tar = subprocess.run(
            ["git", "-C", str(_ROOT), "archive", "--format=tar", ref, "planner"],
            capture_output=True, check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    with tarfile.open(fileobj=io.BytesIO(tar)) as archive:
        archive.extractall(into, filter="data")
    return into


def measure_memory(
    scene_names: Sequence[str], res_deg: float, trace_baseline: bool, compare_ref: str
) -> list[dict]:
    """Peak memory of one plan per (kind, scene), each in a fresh Python process [MB].

    Kinds: this tree's planner, ``compare_ref``'s planner (exported by :func:`export_planner`,
    imported in the child through ``BENCH_PLANNER_ROOT``) and the baseline. Each runs untraced
    for the resident-set peak, then under tracemalloc for the peak of the allocations made
    during the plan. The baseline is traced only on scenes with a path (and only when
    ``trace_baseline``): tracing every Python allocation of its heap A* flooding a no-path
    scene takes minutes.
    """
    rows: list[dict] = []
    script = str(Path(__file__).resolve())
    with tempfile.TemporaryDirectory() as tmp:
        other = export_planner(compare_ref, Path(tmp))
        kinds = [("planner", None)]
        if other is not None:
            kinds.append((f"planner@{compare_ref}", str(other)))
        kinds.append(("baseline", None))
        for name in scene_names:
            for kind, root in kinds:
                child = "baseline" if kind == "baseline" else "planner"
                cmd = [sys.executable, script, "--child-memory", child, name, str(res_deg)]
                env = dict(os.environ)
                env.pop("BENCH_PLANNER_ROOT", None)
                if root:
                    env["BENCH_PLANNER_ROOT"] = root
                row: dict = {"scene": name, "kind": kind, "traced_peak_mb": math.nan}
                trace = child == "planner" or (trace_baseline and SCENES[name].expect_path)
                for extra in ([], ["--trace"]) if trace else ([],):
                    out = subprocess.run(
                        cmd + extra, capture_output=True, text=True, check=True, env=env
                    )
                    data = json.loads(out.stdout.strip().splitlines()[-1])
                    if extra:
                        row["traced_peak_mb"] = data["traced_peak_mb"]
                    else:
                        row.update({k: v for k, v in data.items() if k != "traced_peak_mb"})
                rows.append(row)
    return rows


# --------------------------------------------------------------------------- printing


def _mm(samples: Sequence[Sample], attr: str) -> tuple[float, float]:
    """(median, max) of one Sample field."""
    vals = [getattr(s, attr) for s in samples]
    return median(vals), max(vals)


def print_scenes(scenes: Sequence[Scene]) -> list[str]:
    """The registry, with the exact clearances; return the problems found."""
    print(f"\n== Scenes ({len(scenes)}) ==")
    rows = []
    problems: list[str] = []
    for s in scenes:
        chk = check_scene(s)
        problems += [f"{s.name}: {p}" for p in chk.problems]
        rows.append(
            [
                s.name,
                str(len(s.obstacles)),
                "({:.2f}, {:.2f})".format(*np.degrees(s.start)),
                "({:.2f}, {:.2f})".format(*np.degrees(s.goal)),
                f"{chk.start_clearance * 1e3:.0f}/{chk.goal_clearance * 1e3:.0f}",
                "free" if chk.straight_clearance > 0 else "collides",
                "yes" if s.expect_path else "no",
                s.note,
            ]
        )
    print_table(
        ["scene", "M", "start deg", "goal deg", "clear. mm", "straight", "path?", "note"],
        rows,
        "lrrrrrrl",
    )
    detours = sum(1 for s, r in zip(scenes, rows, strict=True) if s.expect_path and r[5] != "free")
    print(
        f"  clear. = exact clearance of start/goal; straight = the straight joint-space segment "
        f"start -> goal. {detours} of {sum(s.expect_path for s in scenes)} scenes with a path "
        "need a detour."
    )
    for p in problems:
        print(f"  SCENE PROBLEM: {p}")
    return problems


def print_timing(report: Report, res_deg: float, repeats: int) -> None:
    """Per-scene timing table at one resolution, and the speedup summary."""
    ss = [s for s in report.samples if s.res_deg == res_deg]
    print(f"\n== Timing at {res_deg:g} deg ({repeats} repeats per scene; ms, median/max) ==")
    rows = []
    map_x, plan_x = [], []
    for name in dict.fromkeys(s.scene for s in ss):
        mine = [s for s in ss if s.scene == name]
        pg, pt = _mm(mine, "planner_grid_ms"), _mm(mine, "planner_total_ms")
        bm, bt = _mm(mine, "baseline_map_ms"), _mm(mine, "baseline_total_ms")
        map_x.append(bm[0] / pg[0])
        plan_x.append(bt[0] / pt[0])
        rows.append(
            [
                name,
                str(len(SCENES[name].obstacles)),
                f"{fmt(pg[0], 2)}/{fmt(pg[1], 2)}",
                f"{fmt(pt[0])}/{fmt(pt[1])}",
                fmt(_mm(mine, "planner_map_ms")[0], 2),
                fmt(_mm(mine, "planner_search_ms")[0]),
                fmt(_mm(mine, "planner_shortcut_ms")[0]),
                str(mine[0].planner_expanded),
                f"{fmt(bm[0])}/{fmt(bm[1])}",
                f"{fmt(bt[0])}/{fmt(bt[1])}",
                str(mine[0].baseline_expanded),
                fmt(map_x[-1]),
                fmt(plan_x[-1]),
            ]
        )
    print_table(
        [
            "scene",
            "M",
            "P grid",
            "P plan",
            "P.map",
            "P.search",
            "P.short",
            "P exp",
            "B map",
            "B plan",
            "B exp",
            "map x",
            "plan x",
        ],
        rows,
    )
    print(
        "  P grid: planner.build_grid alone, timed first (cold: the allocator has just served the"
    )
    print("  previous scene's baseline). P plan: planner.plan, total. P.map/.search/.short: its")
    print("  stages (PlanResult.timing, medians); P.map, the same build_grid a moment later plus")
    print("  the start/goal checks, is warm and often below P grid.")
    print("  B map / B plan: the baseline's map stage / whole plan. P exp / B exp: expansions.")
    print("  map x = median B map / median P grid; plan x = median B plan / median P plan.")
    pg = [s.planner_grid_ms for s in ss]
    pt = [s.planner_total_ms for s in ss]
    bm = [s.baseline_map_ms for s in ss]
    bt = [s.baseline_total_ms for s in ss]
    print(
        f"  all samples: P grid median {median(pg):.2f}, max {max(pg):.2f}; B map median "
        f"{median(bm):.1f}, max {max(bm):.1f}. Map speedup: {median(bm) / median(pg):.1f}x "
        f"(ratio of medians), {max(bm) / max(pg):.1f}x (ratio of maxima), worst scene "
        f"{min(map_x):.1f}x"
    )
    print(
        f"  all samples: P plan median {median(pt):.1f}, max {max(pt):.1f}; B plan median "
        f"{median(bt):.1f}, max {max(bt):.1f}. Plan speedup: {median(bt) / median(pt):.1f}x "
        f"(ratio of medians), {max(bt) / max(pt):.1f}x (ratio of maxima), worst scene "
        f"{min(plan_x):.1f}x"
    )


def print_agreement(report: Report, scenes: Sequence[Scene], cfg: RunConfig) -> list[str]:
    """Path existence per scene and resolution; return the disagreements."""
    print("\n== Path existence: expected / planner / baseline (ok = path, -- = none) ==")
    mismatches: list[str] = []
    rows = []
    for scene in scenes:
        row = [scene.name, "ok" if scene.expect_path else "--"]
        for res_deg in cfg.resolutions_deg:
            for s in report.samples:
                if s.scene != scene.name or s.res_deg != res_deg:
                    continue
                p_ok, b_ok = s.planner_status == "ok", s.baseline_status == "ok"
                if s.baseline_status == "skipped":
                    b_ok = p_ok
                if p_ok != b_ok or p_ok != scene.expect_path:
                    mismatches.append(
                        f"{scene.name} at {res_deg:g} deg: expected "
                        f"{'a path' if scene.expect_path else 'no path'}, planner "
                        f"{s.planner_status}, baseline {s.baseline_status}"
                    )
            s = next(x for x in report.samples if x.scene == scene.name and x.res_deg == res_deg)
            row.append(
                f"{'ok' if s.planner_status == 'ok' else '--'}/"
                f"{'ok' if s.baseline_status == 'ok' else '--'}"
            )
        rows.append(row)
    print_table(["scene", "expected"] + [f"{r:g} deg P/B" for r in cfg.resolutions_deg], rows)
    if mismatches:
        print("  DISAGREEMENT (a bug in one of them, or a passage narrower than a grid resolves):")
        for m in dict.fromkeys(mismatches):
            print("   ", m)
    else:
        print("  planner, baseline and registry agree on every scene, resolution and repeat")
    return list(dict.fromkeys(mismatches))


def print_no_path(report: Report, scenes: Sequence[Scene]) -> dict[str, tuple[float, float]]:
    """Time to answer 'no path' at 1 deg; return per-scene (planner, baseline) medians [ms]."""
    print("\n== No-path answer at 1 deg (ms, median/max) ==")
    rows = []
    out: dict[str, tuple[float, float]] = {}
    for scene in scenes:
        if scene.expect_path:
            continue
        ss = [s for s in report.samples if s.scene == scene.name and s.res_deg == 1.0]
        p, b = _mm(ss, "planner_total_ms"), _mm(ss, "baseline_total_ms")
        out[scene.name] = (p[0], b[0])
        rows.append(
            [
                scene.name,
                ss[0].planner_status,
                f"{fmt(p[0], 2)}/{fmt(p[1], 2)}",
                ss[0].baseline_status,
                f"{fmt(b[0])}/{fmt(b[1])}",
                f"{fmt(_mm(ss, 'baseline_search_ms')[0])}",
                str(ss[0].baseline_expanded),
                fmt(b[0] / p[0]),
            ]
        )
    print_table(
        ["scene", "P status", "P ms", "B status", "B ms", "B search ms", "B expanded", "B/P"],
        rows,
    )
    print("  The planner answers from a connected-component labelling of its free grid; the")
    print("  baseline (no pre-check) knows only once A* has flooded the start's free component.")
    return out


def print_weights(runs: Sequence[dict], refs: dict[str, dict]) -> None:
    """Expansions and path lengths against the A* weight at 1 deg."""
    print("\n== A* weight w at 1 deg, the scenes with a path (planner; baseline expansions) ==")
    rows = []
    for w in WEIGHTS:
        rs = [r for r in runs if r["weight"] == w]
        ok = [r for r in rs if r["status"] == "ok"]
        excess = [100.0 * (r["length"] / refs[r["scene"]]["length"] - 1.0) for r in ok]
        worst = max(ok, key=lambda r: r["length"] / refs[r["scene"]]["length"])["scene"]
        rows.append(
            [
                f"{w:g}",
                f"{len(ok)}/{len(rs)}",
                str(sum(r["expanded"] for r in rs)),
                str(int(median([r["expanded"] for r in rs]))),
                str(sum(r["baseline_expanded"] for r in rs)),
                fmt(sum(r["raw_length"] for r in ok), 2),
                fmt(sum(r["length"] for r in ok), 2),
                fmt(median(excess), 2),
                f"{fmt(max(excess), 2)} ({worst})",
                fmt(median([r["total_ms"] for r in rs])),
            ]
        )
    print_table(
        [
            "w",
            "ok",
            "P exp sum",
            "P exp median",
            "B exp sum",
            "raw len sum",
            "short len sum",
            "excess med %",
            "excess max % (scene)",
            "P ms med",
        ],
        rows,
    )
    print("  raw len: the grid path (start, cell centres, goal) before shortcutting; short len:")
    print("  after; both in rad, summed over the scenes. excess: short len vs the reference below.")


def print_lengths(
    report: Report, refs: dict[str, dict], cfg: RunConfig
) -> dict[float, list[float]]:
    """Path length after shortcutting vs the reference; return planner excess % per res."""
    print(
        f"\n== Path length after shortcutting vs the shortest found (rad; excess in %) ==\n"
        f"  reference = best of: planner at {cfg.reference_deg:g} deg with w = 0.5; scipy "
        f"Dijkstra on the planner's {cfg.reference_deg:g} deg grid; both then shortcut and\n"
        f"  relaxed (bench/reference.py: greedy shortcut, relax, 4 rounds of subdivide-and-relax,"
        f" segments certified to 0.5 mm); and every planner/baseline path of this run."
    )
    rows = []
    excess: dict[float, list[float]] = {r: [] for r in cfg.resolutions_deg}
    excess_base: list[float] = []
    for name, ref in refs.items():
        row = [name, fmt(ref["length"], 3), ref["source"]]
        for res_deg in cfg.resolutions_deg:
            s = next(x for x in report.samples if x.scene == name and x.res_deg == res_deg)
            e = 100.0 * (s.planner_length / ref["length"] - 1.0)
            excess[res_deg].append(e)
            row.append(f"{fmt(s.planner_length, 3)} {fmt(e, 1):>5}")
        s = next(x for x in report.samples if x.scene == name and x.res_deg == 1.0)
        e = 100.0 * (s.baseline_length / ref["length"] - 1.0)
        excess_base.append(e)
        row.append(f"{fmt(s.baseline_length, 3)} {fmt(e, 1):>5}")
        rows.append(row)
    print_table(
        ["scene", "reference", "found by"]
        + [f"P {r:g} deg  %" for r in cfg.resolutions_deg]
        + ["B 1 deg  %"],
        rows,
    )
    for res_deg, ex in excess.items():
        print(
            f"  planner at {res_deg:g} deg (w = 0.7): excess median {median(ex):.2f}%, "
            f"max {max(ex):.2f}%"
        )
        main_ex = [
            100.0 * (s.ref_length / refs[s.scene]["length"] - 1.0)
            for s in report.samples
            if s.res_deg == res_deg and s.scene in refs and s.ref_status == "ok"
        ]
        if main_ex:
            print(
                f"  {COMPARE_REF}'s planner at {res_deg:g} deg: excess median "
                f"{median(main_ex):.2f}%, max {max(main_ex):.2f}% (every repeat)"
            )
    print(
        f"  baseline at 1 deg (w = 0.7): excess median {median(excess_base):.2f}%, "
        f"max {max(excess_base):.2f}%"
    )
    return excess


def print_free_space(fs: Sequence[dict], scenes: Sequence[Scene], cfg: RunConfig) -> None:
    """Blocked fractions of the two conservative grids vs the exact centre check."""
    print("\n== Free-space cost of the conservative grids (% of cells blocked) ==")
    rows = []
    for scene in scenes:
        row = [scene.name]
        for res_deg in cfg.free_space_deg:
            f = next(x for x in fs if x["scene"] == scene.name and x["res_deg"] == res_deg)
            row.append(
                f"{100 * f['planner_blocked']:.2f} / {100 * f['baseline_blocked']:.2f} / "
                f"{100 * f['exact_centres']:.2f}"
            )
        rows.append(row)
    print_table(["scene"] + [f"{r:g} deg: P / B / exact" for r in cfg.free_space_deg], rows)
    print("  P: planner.build_grid; B: the baseline's grid; exact: cell centres in collision")
    print("  (planner.distance.clearance <= 0). Excess = blocked % minus exact %:")
    for res_deg in cfg.free_space_deg:
        fr = [f for f in fs if f["res_deg"] == res_deg]
        over_p = [100 * (f["planner_blocked"] - f["exact_centres"]) for f in fr]
        over_b = [100 * (f["baseline_blocked"] - f["exact_centres"]) for f in fr]
        print(
            f"  {res_deg:g} deg: planner excess median {median(over_p):.2f} points, max "
            f"{max(over_p):.2f}; baseline median {median(over_b):.2f}, max {max(over_b):.2f}"
        )
    misses = [f for f in fs if f["planner_misses"]]
    if misses:
        print("  NOT CONSERVATIVE: cells the planner marks free although their centre collides:")
        for f in misses:
            print(f"    {f['scene']} at {f['res_deg']:g} deg: {f['planner_misses']} cells")
    else:
        print("  every cell whose centre collides is blocked by the planner's grid (as it must be)")


def print_memory(mem: Sequence[dict]) -> None:
    """Peak memory table."""
    print("\n== Peak memory of one plan at 0.25 deg, each in a fresh subprocess (MB) ==")
    print_table(
        [
            "scene",
            "kind",
            "status",
            "VmHWM after imports",
            "VmHWM peak",
            "peak - imports",
            "tracemalloc peak",
        ],
        [
            [
                m["scene"],
                m["kind"],
                m["status"],
                fmt(m["hwm_imports_mb"]),
                fmt(m["hwm_peak_mb"]),
                fmt(m["hwm_peak_mb"] - m["hwm_imports_mb"]),
                fmt(m["traced_peak_mb"]),
            ]
            for m in mem
        ],
    )
    print("  VmHWM: the child's peak resident set (/proc/self/status), read when the plan has")
    print("  returned; it includes the interpreter, numpy and scipy. (ru_maxrss is not used: on")
    print("  Linux a spawned child inherits the parent's peak RSS in it.) tracemalloc peak: the")
    print("  allocations made during the plan alone, numpy arrays included, in a second child.")


def _pooled(report: Report, res_deg: float, field_name: str, with_path: bool) -> list[float]:
    """One Sample field over every sample at res_deg of the scenes with (or without) a path."""
    return [
        getattr(s, field_name)
        for s in report.samples
        if s.res_deg == res_deg and SCENES[s.scene].expect_path == with_path
    ]


def print_speed_summary(report: Report, cfg: RunConfig) -> dict[float, dict[str, float]]:
    """Medians, worst cases and ratios per resolution over the scenes with a path; return them.

    The ratios are baseline / planner: of the pooled medians, of the pooled maxima (the worst
    case), and the lowest per-scene ratio of medians.
    """
    n_path = sum(s.expect_path for s in SCENES.values())
    print(f"\n== Summary over the {n_path} scenes with a path (ms; ratio = baseline / planner) ==")
    rows, out = [], {}
    for res_deg in cfg.resolutions_deg:
        pt = _pooled(report, res_deg, "planner_total_ms", True)
        bt = _pooled(report, res_deg, "baseline_total_ms", True)
        pg = _pooled(report, res_deg, "planner_grid_warm_ms", True)
        bm = _pooled(report, res_deg, "baseline_map_ms", True)
        mt = _pooled(report, res_deg, "ref_total_ms", True)
        mg = _pooled(report, res_deg, "ref_grid_warm_ms", True)
        per_scene = []
        for name, scene in SCENES.items():
            mine = [s for s in report.samples if s.scene == name and s.res_deg == res_deg]
            if scene.expect_path and mine:
                per_scene.append(
                    median([s.baseline_total_ms for s in mine])
                    / median([s.planner_total_ms for s in mine])
                )
        fig = {
            "plan_median": median(pt), "plan_worst": max(pt),
            "base_median": median(bt), "base_worst": max(bt),
            "ratio_median": median(bt) / median(pt), "ratio_worst": max(bt) / max(pt),
            "ratio_lowest_scene": min(per_scene),
            "map_median": median(pg), "map_worst": max(pg),
            "base_map_median": median(bm), "map_ratio": median(bm) / median(pg),
            "main_median": median(mt), "main_worst": max(mt),
            "main_ratio_median": median(bt) / median(mt), "main_ratio_worst": max(bt) / max(mt),
            "main_map_median": median(mg),
        }
        out[res_deg] = fig
        rows.append(
            [
                f"{res_deg:g} deg",
                f"{fig['plan_median']:.2f}", f"{fig['plan_worst']:.1f}",
                f"{fig['base_median']:.1f}", f"{fig['base_worst']:.1f}",
                f"{fig['ratio_median']:.2f}x", f"{fig['ratio_worst']:.2f}x",
                f"{fig['ratio_lowest_scene']:.2f}x",
                f"{fig['map_median']:.2f}", f"{fig['base_map_median']:.1f}",
                f"{fig['map_ratio']:.1f}x",
                f"{fmt(fig['main_median'], 2)}", f"{fmt(fig['main_worst'])}",
                f"{fig['main_ratio_median']:.2f}x/{fig['main_ratio_worst']:.2f}x",
                f"{fmt(fig['main_map_median'], 2)}",
            ]
        )
    print_table(
        ["res", "P plan med", "P plan worst", "B plan med", "B plan worst", "ratio med",
         "ratio worst", "lowest scene", "P map med", "B map med", "map ratio",
         f"{COMPARE_REF} med", f"{COMPARE_REF} worst", f"B/{COMPARE_REF} med/worst",
         f"{COMPARE_REF} map"],
        rows,
    )
    print(f"  {COMPARE_REF}: the planner of git revision {COMPARE_REF} (today's), timed in the")
    print("  same repeats, right after this tree's plan (the figures before this branch).")
    print("  P plan: planner.plan total; B plan: the baseline's map + heapq A* (no shortcutting,")
    print("  as issue 15 timed it). med / worst: median / maximum of every sample at that")
    print("  resolution (scenes x repeats, interleaved per scene). P map: build_grid, warm.")
    return out


def check_targets(
    report: Report,
    cfg: RunConfig,
    mismatches: Sequence[str],
    no_path: dict[str, tuple[float, float]],
    excess: dict[float, list[float]],
    mem: Sequence[dict],
    speed: dict[float, dict[str, float]],
) -> None:
    """Compare the figures with issue 15's targets and print the verdicts."""
    print("\n== Targets (issue 15) ==")

    def add(name: str, goal: str, measured: str, ok: bool | None) -> None:
        report.targets.append({"target": name, "goal": goal, "measured": measured, "ok": ok})

    s1 = [s for s in report.samples if s.res_deg == 1.0]
    warm = [s.planner_grid_warm_ms for s in s1]
    cold = [s.planner_grid_ms for s in s1]
    add(
        "analytic map at 1 deg",
        f"< {TARGET_MAP_MS:g} ms median",
        f"warm median {median(warm):.3f} ms (max {max(warm):.2f}); cold median "
        f"{median(cold):.3f} ms (max {max(cold):.2f})",
        median(warm) < TARGET_MAP_MS,
    )
    for res_deg in DEFAULT.resolutions_deg:
        if res_deg not in speed:
            add(f"whole plan at {res_deg:g} deg", f">= {TARGET_PLAN_SPEEDUP:g}x", "not measured",
                None)
            continue
        f = speed[res_deg]
        add(
            f"whole plan at {res_deg:g} deg vs baseline",
            f">= {TARGET_PLAN_SPEEDUP:g}x median and worst case",
            f"median {f['ratio_median']:.2f}x ({f['plan_median']:.2f} vs "
            f"{f['base_median']:.1f} ms), worst {f['ratio_worst']:.2f}x ({f['plan_worst']:.1f} vs "
            f"{f['base_worst']:.1f} ms)",
            min(f["ratio_median"], f["ratio_worst"]) >= TARGET_PLAN_SPEEDUP,
        )
    slow = max(no_path, key=lambda n: no_path[n][0])
    add(
        "no-path answer at 1 deg",
        f"< {TARGET_NO_PATH_MS:g} ms (slowest scene's median)",
        f"slowest {no_path[slow][0]:.2f} ms ({slow}); baseline "
        f"{min(b for _, b in no_path.values()):.0f}-{max(b for _, b in no_path.values()):.0f} ms",
        no_path[slow][0] < TARGET_NO_PATH_MS,
    )
    for res_deg, ex in excess.items():
        add(
            f"path length at {res_deg:g} deg vs best known",
            f"median <= {TARGET_EXCESS_MEDIAN:g}%",
            f"median {median(ex):.2f}%, worst {max(ex):.2f}%",
            median(ex) <= TARGET_EXCESS_MEDIAN,
        )
    ours = [m for m in mem if m["kind"] == "planner"]
    theirs = [m for m in mem if m["kind"] == f"planner@{COMPARE_REF}"]
    if theirs:
        t_ours = max(m["traced_peak_mb"] for m in ours)
        t_theirs = max(m["traced_peak_mb"] for m in theirs)
        h_ours = max(m["hwm_peak_mb"] for m in ours)
        h_theirs = max(m["hwm_peak_mb"] for m in theirs)
        add(
            "peak memory of a plan at 0.25 deg",
            f"<= {COMPARE_REF}'s (tracemalloc, largest scene)",
            f"tracemalloc {t_ours:.1f} vs {t_theirs:.1f} MB; VmHWM {h_ours:.1f} vs "
            f"{h_theirs:.1f} MB",
            t_ours <= t_theirs,
        )
    else:
        add("peak memory of a plan at 0.25 deg", f"<= {COMPARE_REF}'s",
            f"{COMPARE_REF} not exported (git archive failed)", None)
    add(
        "planner and baseline agree on path existence",
        "every scene",
        "yes" if not mismatches else f"{len(mismatches)} disagreement(s)",
        not mismatches,
    )
    print_table(
        ["target", "goal", "measured", "verdict"],
        [
            [t["target"], t["goal"], t["measured"], "n/a" if t["ok"] is None else verdict(t["ok"])]
            for t in report.targets
        ],
        "llll",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 and 0.5 deg only, fewer repeats")
    ap.add_argument("--save", metavar="OUT.json", help="write every measurement as JSON")
    ap.add_argument(
        "--light", action="store_true",
        help="every resolution, but 2/1/1 repeats, reference at 0.5 deg, no weight sweep, two "
        "memory scenes (for a loaded machine)",
    )
    ap.add_argument("--repeats", metavar="N1,N2,N3",
                    help="timed repeats per scene at each resolution (default 5,3,2)")
    ap.add_argument("--reference-deg", type=float, metavar="DEG",
                    help="resolution of the reference search (default 0.25)")
    ap.add_argument(
        "--reference", metavar="REF.json",
        help="reference lengths: read from this file if it exists (skips their slow search), "
        "else computed and written to it",
    )
    ap.add_argument(
        "--child-memory", nargs=3, metavar=("KIND", "SCENE", "RES_DEG"), help=argparse.SUPPRESS
    )
    ap.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_memory:
        kind, name, res_deg = args.child_memory
        child_memory(kind, name, float(res_deg), args.trace)
        return 0

    t_start = time.perf_counter()
    cfg = QUICK if args.quick else LIGHT if args.light else DEFAULT
    if args.repeats:
        counts = [int(x) for x in args.repeats.split(",")]
        cfg = RunConfig(**{**asdict(cfg), "repeats": dict(zip(cfg.resolutions_deg, counts,
                                                              strict=True))})
    if args.reference_deg:
        cfg = RunConfig(**{**asdict(cfg), "reference_deg": args.reference_deg})
    global REF_PLANNER
    ref_dir = tempfile.TemporaryDirectory()
    REF_PLANNER = load_ref_planner(COMPARE_REF, Path(ref_dir.name))
    scenes = list(SCENES.values())
    report = Report()
    report.meta = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "quick": args.quick,
        "config": {k: v for k, v in asdict(cfg).items() if k != "repeats"},
        "repeats": {str(k): v for k, v in cfg.repeats.items()},
        "load_average_start": load_average(),
    }
    print("Planner benchmark" + (" (--quick)" if args.quick else ""))
    print(
        f"python {report.meta['python']}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"{platform.machine()}, {os.cpu_count()} CPUs; load average {load_average()}"
    )
    print("times: wall clock (time.perf_counter) in ms; joint-space lengths in rad")
    report.meta["scene_problems"] = print_scenes(scenes)
    print(f"\nwarmup: {warmup(scenes):.1f} s (untimed)")

    for res_deg in cfg.resolutions_deg:
        for _ in range(cfg.repeats[res_deg]):
            for scene in scenes:
                skip = not scene.expect_path and res_deg < cfg.baseline_no_path_below_deg
                report.samples.append(run_once(scene, res_deg, run_baseline=not skip))
        print_timing(report, res_deg, cfg.repeats[res_deg])

    speed = print_speed_summary(report, cfg)
    report.speed = {str(k): v for k, v in speed.items()}
    mismatches = print_agreement(report, scenes, cfg)
    no_path = print_no_path(report, scenes)

    t0 = time.perf_counter()
    report.weights = weight_sweep(scenes) if cfg.weights else []
    cached = None
    if args.reference and Path(args.reference).exists():
        cached = json.loads(Path(args.reference).read_text())
        print(f"\nreference lengths of {len(cached)} scenes read from {args.reference}")
    report.reference = reference_lengths(
        scenes, report.samples, report.weights, cfg.reference_deg, cached
    )
    if args.reference and cached is None:
        Path(args.reference).write_text(json.dumps(_json_safe(
            {k: {"length": v["length"], "source": v["source"]} for k, v in report.reference.items()}
        ), indent=1))
        print(f"reference lengths written to {args.reference}")
    print(f"\n(weight sweep and reference paths: {time.perf_counter() - t0:.0f} s)")
    if report.weights:
        print_weights(report.weights, report.reference)
    else:
        print("\n(A* weight sweep skipped: --light)")
    excess = print_lengths(report, report.reference, cfg)

    report.free_space = free_space(scenes, cfg.free_space_deg)
    if cfg.free_space_deg:
        print_free_space(report.free_space, scenes, cfg)
    else:
        print("\n(free-space table skipped: --light)")

    report.memory = measure_memory(cfg.memory_scenes, 0.25, cfg.trace_baseline, COMPARE_REF)
    print_memory(report.memory)

    check_targets(report, cfg, mismatches, no_path, excess, report.memory, speed)
    total_s = time.perf_counter() - t_start
    report.meta["seconds"] = total_s
    report.meta["load_average_end"] = load_average()
    print(f"\nwhole run: {total_s:.0f} s; load average at the end {load_average()}")
    if args.save:
        payload = _json_safe(asdict(report))
        Path(args.save).write_text(json.dumps(payload, indent=1, allow_nan=False))
        print(f"saved {args.save}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
