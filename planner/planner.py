"""The planner: analytic map -> conservative grid -> corridor -> weighted A* -> shortcutting."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from planner.arm import PlanarArm
from planner.astar import SearchResult, weighted_astar
from planner.certify import SegmentChecker, grid_segments_free
from planner.connectivity import connected_ends
from planner.corridor import coarse_factor, corridor_mask
from planner.errors import GoalInCollision, InvalidInput, NoPath, PlanningFailed, StartInCollision
from planner.footprint import SearchFootprint
from planner.grid import OccupancyGrid, build_grid
from planner.obstacles import Obstacle
from planner.shortcut import greedy_shortcut, path_length, relax

Status = Literal["ok", "no_path", "invalid_start", "invalid_goal"]

_CONNECT_RINGS = 6  # how many rings of cells around the exact start/goal to try joining
_CONNECT_MAX = 6  # connections kept per end


@dataclass(frozen=True)
class PlannerOptions:
    """Planner settings.

    Attributes:
        resolution: Grid cell size [rad], > 0 (default 1 deg).
        weight: w of f = (1 - w) g + w h, in [0.5, 0.9] (0.5 = plain A*).
        clearance: Global margin added to every obstacle radius [m], >= 0.
        shortcut: Post-process the grid path (certified shortcuts and relaxation).
        footprint: Also return the search's footprint (``PlanResult.footprint``: the cells
            expanded and the corridor used); off by default, and then nothing of it is kept.
    """

    resolution: float = math.radians(1.0)
    weight: float = 0.7
    clearance: float = 0.0
    shortcut: bool = True
    footprint: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.resolution, (int, float)) and math.isfinite(self.resolution)):
            raise InvalidInput(f"resolution must be a finite number, got {self.resolution!r}")
        if self.resolution <= 0:
            raise InvalidInput(f"resolution must be > 0, got {self.resolution}")
        if not (isinstance(self.weight, (int, float)) and 0.5 <= self.weight <= 0.9):
            raise InvalidInput(f"weight must be in [0.5, 0.9], got {self.weight!r}")
        if not (
            isinstance(self.clearance, (int, float))
            and math.isfinite(self.clearance)
            and self.clearance >= 0
        ):
            raise InvalidInput(f"clearance must be a finite number >= 0 m, got {self.clearance!r}")


@dataclass(frozen=True)
class PlanTiming:
    """Wall-clock time of each stage [ms]."""

    map_ms: float = 0.0
    search_ms: float = 0.0
    shortcut_ms: float = 0.0
    total_ms: float = 0.0


@dataclass(frozen=True)
class PlanResult:
    """Outcome of :func:`plan`.

    Attributes:
        status: "ok", "no_path", "invalid_start" or "invalid_goal".
        message: Human-readable reason or summary.
        path: (N, 2) waypoints [rad], exactly from start to goal; (0, 2) unless status is "ok".
            Straight segments between consecutive waypoints are collision-free.
        length: Sum of Euclidean segment lengths [rad] (0 unless "ok").
        expanded: Cells expanded by the search.
        timing: Stage timings.
        grid: The conservative occupancy grid (None when start or goal was refused).
        grid_path: (K, 2) the search's waypoints before shortcutting [rad].
        footprint: The search's footprint (planner.footprint), only when the options asked
            for it and the grid was built (None when start or goal was refused).
    """

    status: Status
    message: str
    path: np.ndarray
    length: float
    expanded: int
    timing: PlanTiming
    grid: OccupancyGrid | None = None
    grid_path: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    footprint: SearchFootprint | None = None

    @property
    def ok(self) -> bool:
        """True when a path was found."""
        return self.status == "ok"

    def failure(self) -> PlanningFailed | None:
        """None when ok, else the matching PlanningFailed subclass's instance (its message
        the result's): the one mapping of the status strings to the exception tree."""
        if self.status == "ok":
            return None
        return _FAILURES[self.status](self.message)

    def raise_for_status(self) -> PlanResult:
        """Return self when ok, else raise the matching PlanningFailed subclass."""
        failed = self.failure()
        if failed is not None:
            raise failed
        return self


_FAILURES: dict[str, type[PlanningFailed]] = {
    cls.status: cls for cls in (NoPath, StartInCollision, GoalInCollision)}
"""Status string -> the exception it stands for (each class names its own status)."""


def _config(name: str, q: Sequence[float] | np.ndarray, arm: PlanarArm) -> np.ndarray:
    try:
        arr = np.asarray(q, dtype=float).reshape(2)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be two joint angles, got {q!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} must be finite, got {arr.tolist()}")
    if not arm.within_limits(arr[0], arr[1]):
        (lo1, hi1), (lo2, hi2) = arm.limits
        raise InvalidInput(
            f"{name} ({math.degrees(arr[0]):.3f}, {math.degrees(arr[1]):.3f}) deg is outside the "
            f"joint limits [{math.degrees(lo1):.3f}, {math.degrees(hi1):.3f}] x "
            f"[{math.degrees(lo2):.3f}, {math.degrees(hi2):.3f}] deg"
        )
    return arr


def _connections(
    grid: OccupancyGrid, checker: SegmentChecker, q: np.ndarray
) -> dict[tuple[int, int], float]:
    """Free cells near q whose centre a certified straight segment joins to q, with its length."""
    n1, n2 = grid.shape
    ci, cj = grid.cell_of(q)
    found: dict[tuple[int, int], float] = {}
    free = ~grid.occupied
    for ring in range(_CONNECT_RINGS + 1):
        i0, i1 = max(ci - ring, 0), min(ci + ring, n1 - 1)
        j0, j1 = max(cj - ring, 0), min(cj + ring, n2 - 1)
        ii, jj = np.mgrid[i0 : i1 + 1, j0 : j1 + 1]
        on_ring = np.maximum(np.abs(ii - ci), np.abs(jj - cj)) == ring
        ii, jj = ii[on_ring], jj[on_ring]
        ok = free[ii, jj]
        ii, jj = ii[ok], jj[ok]
        if ii.size == 0:
            continue
        centres = grid.centre(ii, jj)
        dist = np.hypot(*(centres - q).T)
        order = np.argsort(dist, kind="stable")
        ii, jj, centres, dist = ii[order], jj[order], centres[order], dist[order]
        ends = np.repeat(q[None], len(ii), axis=0)
        ok = grid_segments_free(grid, ends, centres)
        if np.count_nonzero(ok) < _CONNECT_MAX and not np.all(ok):
            rest = np.flatnonzero(~ok)
            ok[rest] = checker.segments_free(ends[rest], centres[rest])
        for k in np.flatnonzero(ok)[:_CONNECT_MAX]:
            found[(int(ii[k]), int(jj[k]))] = float(dist[k])
        if found:
            break
    return found


def _search(
    grid: OccupancyGrid,
    sources: dict[tuple[int, int], float],
    targets: dict[tuple[int, int], float],
    goal: np.ndarray,
    weight: float,
    record: bool = False,
) -> tuple[SearchResult, str]:
    """Connectivity check, coarse corridor, then weighted A* (whole grid if the corridor fails).

    Returns:
        The search result (expansions summed over both searches; with ``record``, the closed
        set is the union of both) and, when nothing was found, the reason.
    """
    free = ~grid.occupied
    # Free-space connectivity first: answers "no path" without searching. The labels (int32
    # per cell) are released inside connected_ends, before the searches (the peak at 0.25 deg).
    sources, targets = connected_ends(free, sources, targets)
    if not targets:
        return (
            SearchResult(np.empty((0, 2), dtype=np.int64), math.inf, 0),
            "start and goal lie in different connected regions of the free C-space",
        )
    goal_xy = (float(goal[0]), float(goal[1]))
    lo_xy = (float(grid.lo[0]), float(grid.lo[1]))
    corridor = corridor_mask(free, sources, targets, coarse_factor(grid.resolution))
    spent = 0
    spent_closed = None
    if corridor is not None:
        found = weighted_astar(
            free & corridor, sources, targets, goal_xy, lo_xy, grid.resolution, weight, record
        )
        if found.found:
            return found, ""
        spent = found.expanded  # the optimistic corridor had no fine passage
        spent_closed = found.closed
    found = weighted_astar(free, sources, targets, goal_xy, lo_xy, grid.resolution, weight,
                           record)
    # Unreachable after the connectivity check; kept so that a bug cannot return a bad path.
    why = "" if found.found else "search exhausted the free space"
    closed = found.closed
    if closed is not None and spent_closed is not None:
        closed = closed | spent_closed
    return SearchResult(found.cells, found.cost, found.expanded + spent, closed), why


def _refused(status: Status, message: str, t0: float) -> PlanResult:
    total = (time.perf_counter() - t0) * 1e3
    return PlanResult(status, message, np.empty((0, 2)), 0.0, 0, PlanTiming(total_ms=total))


def plan(
    arm: PlanarArm,
    obstacles: Sequence[Obstacle],
    start: Sequence[float] | np.ndarray,
    goal: Sequence[float] | np.ndarray,
    options: PlannerOptions | None = None,
) -> PlanResult:
    """Plan a collision-free joint-space path for the planar arm.

    Args:
        arm: The planar arm (its joint limits bound the search).
        obstacles: Points and segments in the arm frame [m].
        start: (theta1, theta2) [rad], inside the joint limits: a sequence or a (2,) array.
        goal: (theta1, theta2) [rad], inside the joint limits: a sequence or a (2,) array.
        options: Planner settings (defaults: 1 deg, w = 0.7, no margin, shortcutting on).

    Returns:
        PlanResult. Malformed input raises InvalidInput instead.
    """
    t0 = time.perf_counter()
    opts = options or PlannerOptions()
    q_start = _config("start", start, arm)
    q_goal = _config("goal", goal, arm)
    checker = SegmentChecker(arm, obstacles, opts.clearance)
    c_start, c_goal = checker.clearance(np.stack([q_start, q_goal]))
    if c_start <= 0:
        return _refused("invalid_start", f"start collides (clearance {c_start * 1e3:.2f} mm)", t0)
    if c_goal <= 0:
        return _refused("invalid_goal", f"goal collides (clearance {c_goal * 1e3:.2f} mm)", t0)

    grid = build_grid(arm, obstacles, opts.resolution, opts.clearance)
    t_map = time.perf_counter()

    def finish(status: Status, message: str, path: np.ndarray, grid_path: np.ndarray,
               expanded: int, t_search: float, search: SearchResult | None = None
               ) -> PlanResult:
        t_end = time.perf_counter()
        timing = PlanTiming(
            map_ms=(t_map - t0) * 1e3,
            search_ms=(t_search - t_map) * 1e3,
            shortcut_ms=(t_end - t_search) * 1e3,
            total_ms=(t_end - t0) * 1e3,
        )
        length = path_length(path) if status == "ok" else 0.0
        footprint = None
        if opts.footprint:
            footprint = SearchFootprint.build(
                grid.shape, (float(grid.lo[0]), float(grid.lo[1])), grid.resolution,
                None if search is None else search.closed,
                np.empty((0, 2)) if search is None else search.cells, path)
        return PlanResult(status, message, path, length, expanded, timing, grid, grid_path,
                          footprint)

    direct = np.stack([q_start, q_goal])
    if checker.segment_free(q_start, q_goal):
        return finish("ok", "direct segment is free", direct, direct, 0, time.perf_counter())

    sources = _connections(grid, checker, q_start)
    targets = _connections(grid, checker, q_goal)
    empty = np.empty((0, 2))
    if not sources or not targets:
        end = "start" if not sources else "goal"
        return finish(
            "no_path",
            f"{end} is free but no grid cell near it can be reached by a certified straight "
            "motion (it is boxed in, or closer to an obstacle than the grid resolves: try a "
            "finer resolution or a smaller clearance)",
            empty, empty, 0, time.perf_counter(),
        )
    found, why = _search(grid, sources, targets, q_goal, opts.weight, opts.footprint)
    t_search = time.perf_counter()
    if not found.found:
        return finish("no_path", why, empty, empty, found.expanded, t_search, found)
    centres = grid.centre(found.cells[:, 0], found.cells[:, 1])
    grid_path = np.vstack([q_start, centres, q_goal])
    path = grid_path
    if opts.shortcut:

        def on_grid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return grid_segments_free(grid, a, b)

        path = greedy_shortcut(grid_path, on_grid, checker.segments_free)
        path = relax(path, checker.segments_free)
    return finish("ok", f"path found ({len(path)} waypoints)", path, grid_path,
                  found.expanded, t_search, found)
