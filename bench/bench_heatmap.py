"""Benchmark the console's C-space heatmap update latency against naive approaches.

Usage::

    python bench/bench_heatmap.py [--quick] [--save out.json]

Two events, at 1 and 0.5 deg, in two scenes (the paper's joint state ``paper_v_a`` with the
middle arm moving, alone and with three keep-out zones):

- **full update** (an arm moved): :meth:`app.console.heatmap.HeatmapCache.get` misses (the left
  arm's J2 alternates by 0.02 rad), so the planar scene is extracted, the layers are computed
  and the base image is drawn; then the markers, then the JPEG encoding viser does when
  ``handle.image`` is set (``cv2.cvtColor`` RGB -> BGR, ``cv2.imencode`` ".jpeg" quality 80,
  as ``viser._image_encoding`` does). The stages are also timed one by one.
- **target change** (only the goal markers and the previewed path move): the cache hits, the
  render copies the cached base and draws the markers, then the same encoding.

Baselines, measured in the same run on the same inputs:

- full update, *brute force*: the exact clearance of every cell centre to every obstacle
  (:func:`bench.baseline.centre_clearance`, i.e. :func:`planner.distance.clearance` in chunks),
  once per source; a cell is free at margin m when its centre clearance exceeds m plus the
  half-cell displacement bound (the baseline planner's rule); the image drawn from scratch.
- full update, *grids from scratch*: :func:`planner.grid.build_grid` of all obstacles at each
  of the four margins plus one per source, no reuse; the image drawn from scratch.
- target change, *no base cache*: the whole image (cells, axes, legend) redrawn each time.
- target change, *no layer cache*: everything recomputed on every event (what a console does
  that does not know which inputs shape the map).

Times are wall clock (:func:`time.perf_counter`) in milliseconds; angles in radians inside.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # runnable as a plain script from anywhere
    sys.path.insert(0, str(_ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from app.console import heatmap  # noqa: E402
from app.console.heatmap import (  # noqa: E402
    MARGINS_M,
    CSpaceLayers,
    HeatmapCache,
    compute_layers,
    layers_for_state,
    plot_layout,
    render,
    source_of,
)
from bench.baseline import centre_clearance, displacement_bound  # noqa: E402
from bench.machine import load_average  # noqa: E402
from planner.grid import build_grid  # noqa: E402
from robot_description.extraction import moving_arm_model, planar_scene  # noqa: E402
from robot_description.kinematics import cspace_frame  # noqa: E402
from robot_description.parameters import RobotParams, load_parameters  # noqa: E402
from robot_description.presets import PAPER_TARGET_DEG, preset_state  # noqa: E402
from robot_description.zones import BoxZone, CylinderZone, SphereZone, Zone, planar_zone_obstacles  # noqa: E402

MOVING = "middle"
JPEG_QUALITY = 80
SIZE_PX = 360
TARGET_FULL_MS = 100.0  # the issue: update within 100 ms at 1 deg
TARGET_TARGET_MS = 5.0  # this module's aim: a target change costs a few ms


@dataclass(frozen=True)
class RunConfig:
    """Repetitions per resolution [deg] for the fast paths and for the slow baselines."""

    resolutions_deg: tuple[float, ...]
    fast: dict[float, int]
    slow: dict[float, int]


DEFAULT = RunConfig((1.0, 0.5), fast={1.0: 60, 0.5: 30}, slow={1.0: 8, 0.5: 4})
QUICK = RunConfig((1.0, 0.5), fast={1.0: 20, 0.5: 10}, slow={1.0: 3, 0.5: 2})


@dataclass
class Row:
    """Timings [ms] of one measured case."""

    scene: str
    res_deg: float
    event: str
    method: str
    times_ms: list[float] = field(default_factory=list)

    @property
    def median(self) -> float:
        """Median [ms]."""
        return statistics.median(self.times_ms)

    @property
    def p95(self) -> float:
        """95th percentile [ms] (linear interpolation)."""
        return float(np.percentile(self.times_ms, 95))


# --------------------------------------------------------------------------- inputs


def encode(img: np.ndarray) -> bytes:
    """What viser does on ``handle.image = img`` with cv2: RGB -> BGR, JPEG quality 80."""
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpeg", bgr, [int(cv2.IMWRITE_JPEG_QUALITY), JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def make_zones(params: RobotParams, state: dict[str, float]) -> tuple[Zone, ...]:
    """Three keep-out zones in the middle arm's band: a cylinder, a sphere, a box (robot frame)."""
    _, band = moving_arm_model(params, state, MOVING)
    C = cspace_frame(params, MOVING, state[f"{MOVING}_j1_lift"])
    z = 0.5 * (band[0] + band[1])

    def at(x: float, y: float) -> tuple[float, float, float]:
        p = C @ np.array([x, y, z, 1.0])
        return (float(p[0]), float(p[1]), float(p[2]))

    specs = [
        CylinderZone(label="retractor", center_m=at(0.42, -0.25), radius_m=0.04, height_m=0.3),
        SphereZone(label="head", center_m=at(-0.35, 0.30), radius_m=0.08),
        BoxZone(label="tray", center_m=at(-0.30, -0.35), size_m=(0.12, 0.08, 0.2), yaw_deg=20.0),
    ]
    return tuple(Zone(id=f"{k:032x}", created_at="2026-12-13T00:00:00.000+00:00", zone=s)
                 for k, s in enumerate(specs, start=1))


def markers(k: int) -> dict:
    """The overlay inputs of event k: goals on a small circle around the paper target, a path."""
    goal = np.radians(PAPER_TARGET_DEG) + 0.05 * np.array([math.cos(k), math.sin(k)])
    down = np.array([goal[0] + 0.9, -goal[1]])
    path = np.linspace((0.0, 0.0), goal, 24) + np.column_stack(
        [0.3 * np.sin(np.linspace(0, math.pi, 24)), np.zeros(24)])
    return dict(current=(0.0, 0.0), goals={"elbow_up": goal, "elbow_down": down},
                goal_valid={"elbow_up": True, "elbow_down": False}, path=path)


def moved(state: dict[str, float], k: int) -> dict[str, float]:
    """The state with the left arm's J2 moved by 0.02 rad on odd k (every event a cache miss)."""
    out = dict(state)
    out["left_j2_shoulder"] += 0.02 * (k % 2)
    return out


# --------------------------------------------------------------------------- baselines


def brute_force_layers(arm, obstacles, res: float, sources: Sequence[str]) -> CSpaceLayers:
    """Levels and causes from the exact clearance at every cell centre, one pass per source."""
    bound = displacement_bound(arm, res / 2.0, res / 2.0)
    shape = build_grid(arm, (), res).occupied.shape
    lo = build_grid(arm, (), res).lo
    total = np.full(shape, np.inf)
    cause = np.zeros(shape, dtype=np.int8)
    for code, name in enumerate(sources, start=1):
        group = [o for o in obstacles if source_of(o.tag) == name]
        if not group:
            continue
        c = centre_clearance(arm, group, res, MARGINS_M[0])
        cause[(c <= bound) & (cause == 0)] = code
        total = np.minimum(total, c)
    level = np.full(shape, -1, dtype=np.int8)
    for k, m in enumerate(MARGINS_M):
        level[total > bound + (m - MARGINS_M[0])] = k
    level[cause > 0] = -1
    cause[level >= 0] = 0
    return CSpaceLayers(res, lo, level, cause, tuple(sources), MARGINS_M)


def grids_from_scratch(arm, obstacles, res: float, sources: Sequence[str]) -> CSpaceLayers:
    """Every grid built on its own: all obstacles at each margin, then each source alone."""
    raw = [build_grid(arm, obstacles, res, m).occupied for m in MARGINS_M]
    level = np.full(raw[0].shape, -1, dtype=np.int8)
    free = np.ones(raw[0].shape, dtype=bool)
    for k, occ in enumerate(raw):
        free &= ~occ
        level[free] = k
    cause = np.zeros(raw[0].shape, dtype=np.int8)
    for code, name in enumerate(sources, start=1):
        group = [o for o in obstacles if source_of(o.tag) == name]
        if group:
            occ = build_grid(arm, group, res, MARGINS_M[0]).occupied
            cause[occ & (cause == 0)] = code
    lo = build_grid(arm, (), res).lo
    return CSpaceLayers(res, lo, level, cause, tuple(sources), MARGINS_M)


def render_uncached(layers: CSpaceLayers, **kw: object) -> np.ndarray:
    """:func:`render` without the base cache: the whole image drawn from scratch."""
    lay = plot_layout(layers, SIZE_PX)
    img = heatmap._build_base(layers, SIZE_PX).copy()  # the uncached builder the cache wraps
    heatmap._draw_overlays(img, lay, np.asarray(kw["current"], float), kw["goals"],
                           kw["goal_valid"], kw["path"], None, None)
    return img


def scene_of(params: RobotParams, state: dict[str, float], zones: tuple[Zone, ...]):
    """(arm, obstacles) exactly as :func:`layers_for_state` builds them."""
    arm, obstacles, _ = planar_scene(params, state, MOVING)
    if zones:
        _, band = moving_arm_model(params, state, MOVING)
        Cinv = np.linalg.inv(cspace_frame(params, MOVING, state[f"{MOVING}_j1_lift"]))
        obstacles = tuple(obstacles) + planar_zone_obstacles(zones, Cinv, band)
    return arm, tuple(obstacles)


# --------------------------------------------------------------------------- measurement


def time_events(n: int, event: Callable[[int], object]) -> list[float]:
    """Run event(k) for k = 0..n-1 after one untimed call; the wall-clock time of each [ms]."""
    event(-1)
    gc.collect()
    out = []
    for k in range(n):
        t0 = time.perf_counter()
        event(k)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def measure(params: RobotParams, name: str, state: dict[str, float], zones: tuple[Zone, ...],
            res_deg: float, cfg: RunConfig) -> list[Row]:
    """Every case of one scene at one resolution."""
    res = math.radians(res_deg)
    fast, slow = cfg.fast[res_deg], cfg.slow[res_deg]
    sources = ("left", "right", "zone")
    rows: list[Row] = []

    def row(event: str, method: str, times: list[float]) -> None:
        rows.append(Row(name, res_deg, event, method, times))

    # (a) full update, ours: the console's path (cache miss -> layers -> render -> encode).
    cache = HeatmapCache()

    def full(k: int) -> None:
        layers = cache.get(params, moved(state, k), MOVING, zones, res)
        encode(render(layers, **markers(k)))

    before = cache.recomputes
    row("full update", "ours", time_events(fast, full))
    assert cache.recomputes - before == fast + 1, "every full-update event must recompute"

    # The same event, stage by stage.
    st_scene, st_layers, st_render, st_encode = [], [], [], []
    for k in range(fast):
        s = moved(state, k)
        t0 = time.perf_counter()
        arm, obstacles = scene_of(params, s, zones)
        t1 = time.perf_counter()
        layers = compute_layers(arm, obstacles, res, sources=sources)
        t2 = time.perf_counter()
        img = render(layers, **markers(k))
        t3 = time.perf_counter()
        encode(img)
        t4 = time.perf_counter()
        for acc, a, b in ((st_scene, t0, t1), (st_layers, t1, t2), (st_render, t2, t3),
                          (st_encode, t3, t4)):
            acc.append((b - a) * 1e3)
    row("full update", "  stage: planar scene + zones", st_scene)
    row("full update", "  stage: compute_layers", st_layers)
    row("full update", "  stage: render (base + markers)", st_render)
    row("full update", "  stage: JPEG encode", st_encode)

    # (a) baselines.
    def brute(k: int) -> None:
        arm, obstacles = scene_of(params, moved(state, k), zones)
        layers = brute_force_layers(arm, obstacles, res, sources)
        encode(render_uncached(layers, **markers(k)))

    def scratch(k: int) -> None:
        arm, obstacles = scene_of(params, moved(state, k), zones)
        layers = grids_from_scratch(arm, obstacles, res, sources)
        encode(render_uncached(layers, **markers(k)))

    row("full update", "baseline: brute-force clearance", time_events(slow, brute))
    row("full update", "baseline: grids from scratch", time_events(fast, scratch))

    # (b) target change: the cache hits, only the markers move.
    cache = HeatmapCache()
    cache.get(params, state, MOVING, zones, res)

    def target(k: int) -> None:
        layers = cache.get(params, state, MOVING, zones, res)
        encode(render(layers, **markers(k)))

    before = cache.recomputes
    row("target change", "ours", time_events(fast * 5, target))
    assert cache.recomputes == before, "a target change must not recompute the layers"
    layers = cache.get(params, state, MOVING, zones, res)
    st_get, st_render, st_encode = [], [], []
    for k in range(fast * 5):
        t0 = time.perf_counter()
        layers = cache.get(params, state, MOVING, zones, res)
        t1 = time.perf_counter()
        img = render(layers, **markers(k))
        t2 = time.perf_counter()
        encode(img)
        t3 = time.perf_counter()
        for acc, a, b in ((st_get, t0, t1), (st_render, t1, t2), (st_encode, t2, t3)):
            acc.append((b - a) * 1e3)
    row("target change", "  stage: cache.get (hit)", st_get)
    row("target change", "  stage: render (copy + markers)", st_render)
    row("target change", "  stage: JPEG encode", st_encode)

    def no_base_cache(k: int) -> None:
        encode(render_uncached(cache.get(params, state, MOVING, zones, res), **markers(k)))

    def no_layer_cache(k: int) -> None:
        lay, _, _ = layers_for_state(params, state, MOVING, zones, res)
        encode(render_uncached(lay, **markers(k)))

    row("target change", "baseline: no base cache", time_events(fast, no_base_cache))
    row("target change", "baseline: no layer cache", time_events(fast, no_layer_cache))
    return rows


# --------------------------------------------------------------------------- report


def print_rows(rows: Sequence[Row]) -> None:
    """One table per (scene, resolution, event): median, p95, n, baseline/ours ratio."""
    keys = list(dict.fromkeys((r.scene, r.res_deg, r.event) for r in rows))
    for scene, res_deg, event in keys:
        group = [r for r in rows if (r.scene, r.res_deg, r.event) == (scene, res_deg, event)]
        ours = next(r for r in group if r.method == "ours")
        print(f"\n{scene}, {res_deg:g} deg, {event}")
        print(f"  {'method':<36} {'median':>8} {'p95':>8} {'n':>4}  {'x ours (median)':>15}")
        for r in group:
            stage = r.method.startswith("  ") or r is ours
            ratio = "" if stage else f"{r.median / ours.median:.1f}x"
            print(f"  {r.method:<36} {r.median:8.2f} {r.p95:8.2f} {len(r.times_ms):4d}  "
                  f"{ratio:>15}")


def check_targets(rows: Sequence[Row]) -> list[dict]:
    """The targets at 1 deg, every scene: full update <= 100 ms, target change <= 5 ms."""
    out = []
    print("\nTargets (1 deg, 360 px, JPEG q80)")
    for r in rows:
        if r.res_deg != 1.0 or r.method != "ours":
            continue
        goal = TARGET_FULL_MS if r.event == "full update" else TARGET_TARGET_MS
        ok = r.p95 <= goal
        out.append({"scene": r.scene, "event": r.event, "goal_ms": goal, "median_ms": r.median,
                    "p95_ms": r.p95, "ok": ok})
        print(f"  {r.scene:<14} {r.event:<14} p95 {r.p95:7.2f} ms (median {r.median:6.2f}) "
              f"<= {goal:g} ms: {'PASS' if ok else 'FAIL'}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--save", metavar="OUT.json", help="write every timing as JSON")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else DEFAULT
    t_start = time.perf_counter()
    print("Heatmap benchmark" + (" (--quick)" if args.quick else ""))
    print(f"python {platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}, "
          f"{platform.machine()}, {os.cpu_count()} CPUs; load average {load_average()}")
    print(f"image {SIZE_PX}x{SIZE_PX} px, JPEG quality {JPEG_QUALITY}; times in ms (wall clock)")
    params = load_parameters()
    state = preset_state(params, "paper_v_a")
    scenes = {"paper": (), "paper+3 zones": make_zones(params, state)}
    for name, zones in scenes.items():
        arm, obstacles = scene_of(params, state, zones)
        layers = compute_layers(arm, obstacles, math.radians(1.0))
        counts = {s: int(np.count_nonzero(layers.cause == k))
                  for k, s in enumerate(layers.sources, start=1)}
        print(f"scene {name}: {len(obstacles)} obstacles, cells blocked at 1 deg by source "
              f"{counts}, free {int(np.count_nonzero(layers.level >= 0))} of "
              f"{layers.level.size}")
    rows: list[Row] = []
    for res_deg in cfg.resolutions_deg:
        for name, zones in scenes.items():
            rows += measure(params, name, state, zones, res_deg, cfg)
    print_rows(rows)
    targets = check_targets(rows)
    print(f"\nwhole run: {time.perf_counter() - t_start:.0f} s; load average {load_average()}")
    if args.save:
        payload = {"rows": [{"scene": r.scene, "res_deg": r.res_deg, "event": r.event,
                             "method": r.method.strip(), "times_ms": r.times_ms} for r in rows],
                   "targets": targets}
        Path(args.save).write_text(json.dumps(payload, indent=1))
        print(f"saved {args.save}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
