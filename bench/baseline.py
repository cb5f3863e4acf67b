"""The straightforward planner the analytic one is measured against.

What a competent engineer writes first, without the analytic C-space mapping:

1. **Map**: check every cell centre with the exact clearance of
   :func:`planner.distance.clearance`, vectorised over chunks of cells. Any arm point moves at
   most ``R1 |d theta1| + R2 |d theta2|`` [m] when the joints move by ``d theta`` [rad]
   (``R1 = arm.reach``, ``R2 = arm.forearm_reach``), so a cell whose centre has clearance above
   ``(R1 + R2) res / 2`` is free everywhere; any other cell is blocked. Same cell convention as
   the planner: ``n = floor((hi - lo) / res)`` cells per axis, cell ``i`` covers
   ``[lo + i res, lo + (i + 1) res)``, centre at ``lo + (i + 1/2) res``.
2. **Search**: weighted A* with :mod:`heapq`, 8-connected, edge costs Euclidean in radians,
   ``f = (1 - w) g + w h`` with ``h`` the Euclidean distance to the goal cell centre. There is
   no connectivity pre-check: a start and goal in different components cost a full flood of
   the start's component before "no path" is known.
3. **Shortcut**: drop collinear grid waypoints, then greedy farthest-reachable-waypoint
   shortcutting; a segment is accepted when the clearance at samples spaced so that the
   displacement bound of half a step is ``tol`` exceeds ``tol`` at every sample.

Units: metres and radians inside; timings in milliseconds.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.arm import PlanarArm
from planner.distance import clearance as exact_clearance
from planner.distance import point_segment_distance, segment_box_distance
from planner.obstacles import Obstacle, obstacle_arrays

#: Configurations per vectorised clearance call (bounds the temporaries to a few MB each).
CHUNK = 16384
#: Spacing of the map's coarse theta2 samples [rad] (about 8 deg, a whole number of cells).
COARSE_STEP = math.radians(8.0)
#: Default shortcut certification tolerance [m].
SHORTCUT_TOL = 1e-3

_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class BaselineTiming:
    """Wall-clock time of each stage [ms]."""

    map_ms: float
    search_ms: float
    shortcut_ms: float
    total_ms: float


@dataclass(frozen=True)
class BaselineGrid:
    """Conservative occupancy grid of the baseline.

    Attributes:
        resolution: Cell size [rad].
        lo: (2,) lower corner (theta1_lo, theta2_lo) [rad].
        occupied: (n1, n2) bool, True where the cell may collide.
    """

    resolution: float
    lo: np.ndarray
    occupied: np.ndarray


@dataclass(frozen=True)
class BaselineResult:
    """Outcome of :func:`plan`.

    Attributes:
        status: 'ok', 'no_path', 'invalid_start' or 'invalid_goal'.
        message: Human-readable detail.
        path: (N, 2) waypoints [rad] after shortcutting (empty without a path).
        raw_path: (K, 2) waypoints [rad] straight from the search (start, cell centres, goal).
        length: Joint-space length of ``path`` [rad].
        raw_length: Joint-space length of ``raw_path`` [rad].
        expanded: Number of cells expanded by the search.
        timing: Stage timings [ms].
        grid: The occupancy grid used.
    """

    status: str
    message: str
    path: np.ndarray
    raw_path: np.ndarray
    length: float
    raw_length: float
    expanded: int
    timing: BaselineTiming
    grid: BaselineGrid


def displacement_bound(arm: PlanarArm, d1: float, d2: float) -> float:
    """Largest distance [m] any arm point moves when the joints move by d1, d2 [rad]."""
    return arm.reach * abs(d1) + arm.forearm_reach * abs(d2)


def grid_shape(arm: PlanarArm, resolution: float) -> tuple[int, int]:
    """Cells per axis (n1, n2) for a cell size [rad]: floor((hi - lo) / res)."""
    (lo1, hi1), (lo2, hi2) = arm.limits
    eps = 1e-9  # the planner's tolerance: 340 deg / 0.25 deg is 1360 cells, not 1359
    return math.floor((hi1 - lo1) / resolution + eps), math.floor((hi2 - lo2) / resolution + eps)


def cell_centres(arm: PlanarArm, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre angles along each axis [rad]: shapes (n1,) and (n2,)."""
    n1, n2 = grid_shape(arm, resolution)
    (lo1, _), (lo2, _) = arm.limits
    return lo1 + (np.arange(n1) + 0.5) * resolution, lo2 + (np.arange(n2) + 0.5) * resolution


def centre_clearance(
    arm: PlanarArm, obstacles: Sequence[Obstacle], resolution: float, margin: float = 0.0
) -> np.ndarray:
    """Exact clearance [m] at every cell centre, shape (n1, n2), computed in chunks."""
    a, b, r = obstacle_arrays(obstacles)
    t1, t2 = cell_centres(arm, resolution)
    n1, n2 = len(t1), len(t2)
    out = np.empty((n1, n2))
    rows = max(1, CHUNK // n2)
    for i0 in range(0, n1, rows):
        i1 = min(n1, i0 + rows)
        q = np.empty((i1 - i0, n2, 2))
        q[..., 0] = t1[i0:i1, None]
        q[..., 1] = t2[None, :]
        out[i0:i1] = exact_clearance(arm, a, b, r, q.reshape(-1, 2), margin).reshape(i1 - i0, n2)
    return out


def build_grid(
    arm: PlanarArm, obstacles: Sequence[Obstacle], resolution: float, clearance: float = 0.0
) -> BaselineGrid:
    """Brute-force conservative grid: blocked where centre clearance <= the half-diagonal bound.

    The same grid as thresholding :func:`centre_clearance` at ``(R1 + R2) res / 2``, computed
    the way a competent engineer would vectorise it: the upper arm's clearance depends on
    theta1 alone, so it is evaluated once per row and a row it blocks is blocked whole; the
    forearm lies within ``R2`` of the elbow, so an obstacle farther than ``R2 + bound`` from
    the elbow of a row cannot block any cell of it (broad phase); the remaining
    (row, obstacle) pairs get the exact forearm distance at every column (narrow phase).

    Args:
        resolution: Cell size [rad].
        clearance: Extra margin on every obstacle [m].
    """
    n1, n2 = grid_shape(arm, resolution)
    t1, t2 = cell_centres(arm, resolution)
    lo = np.array([arm.limits[0][0], arm.limits[1][0]])
    occupied = np.zeros((n1, n2), dtype=bool)
    a, b, r = obstacle_arrays(obstacles)
    if len(a) == 0:
        return BaselineGrid(resolution=resolution, lo=lo, occupied=occupied)
    bound = displacement_bound(arm, resolution / 2.0, resolution / 2.0)
    r = r + clearance
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    c1, s1 = np.cos(t1)[:, None], np.sin(t1)[:, None]  # (n1, 1)
    # Obstacle end points in the upper-arm frame, (n1, M).
    uax, uay = ax * c1 + ay * s1, ay * c1 - ax * s1
    ubx, uby = bx * c1 + by * s1, by * c1 - bx * s1
    upper = segment_box_distance(uax, uay, ubx, uby, arm.l1, 0.0) - arm.h1 - r
    rows = np.min(upper, axis=1) <= bound
    occupied[rows] = True
    # Broad phase: the elbow is at (l1, 0) in the upper-arm frame.
    elbow = point_segment_distance(arm.l1, 0.0, uax, uay, ubx, uby) - r  # (n1, M)
    near = ~rows[:, None] & (elbow <= arm.forearm_reach + bound)
    ii, mm = np.nonzero(near)  # row-major: ii sorted
    if ii.size == 0:
        return BaselineGrid(resolution=resolution, lo=lo, occupied=occupied)
    # Narrow phase, coarse to fine along theta2: the forearm's clearance is R2-Lipschitz in
    # theta2, so its value at every k-th column bounds it below at the columns in between;
    # the exact distance is computed only where that bound does not clear the cell.
    k = max(2, round(COARSE_STEP / resolution))
    coarse = np.arange(0, n2, k)
    lip = arm.forearm_reach * resolution  # [m] per column
    cols = np.arange(n2)
    left = np.minimum(cols // k, len(coarse) - 1)  # coarse sample at or before each column
    right = np.minimum(left + 1, len(coarse) - 1)
    dist_left = lip * np.abs(cols - coarse[left])
    dist_right = lip * np.abs(cols - coarse[right])
    step = max(1, CHUNK * 4 // len(coarse))
    for p0 in range(0, ii.size, step):
        i, m = ii[p0 : p0 + step], mm[p0 : p0 + step]
        ends = (uax[i, m] - arm.l1, uay[i, m], ubx[i, m] - arm.l1, uby[i, m], r[m])
        c = _forearm_clearance(arm, ends, t2[coarse][None, :], slice(None))  # (P, len(coarse))
        lower = np.maximum(c[:, left] - dist_left, c[:, right] - dist_right)  # (P, n2)
        pp, jj = np.nonzero(lower <= bound)
        hit = np.zeros((len(i), n2), dtype=bool)
        if pp.size:
            exact = _forearm_clearance(arm, ends, t2[jj], pp)
            hit[pp, jj] = exact <= bound
        # OR over the obstacles of each row: the pairs are sorted by row.
        starts = np.flatnonzero(np.r_[True, i[1:] != i[:-1]])
        occupied[i[starts]] |= np.logical_or.reduceat(hit, starts, axis=0)
    return BaselineGrid(resolution=resolution, lo=lo, occupied=occupied)


def _forearm_clearance(
    arm: PlanarArm,
    ends: tuple[np.ndarray, ...],
    theta2: np.ndarray,
    pick: np.ndarray | slice,
) -> np.ndarray:
    """Forearm clearance [m] of (row, obstacle) pairs at angles theta2 [rad].

    Args:
        ends: (eax, eay, ebx, eby, r), each (P,): obstacle end points relative to the elbow in
            the upper-arm frame [m] and radii (margin included) [m].
        theta2: Angles [rad], broadcastable against the picked pairs: (1, J) with
            ``pick = slice(None)`` gives (P, J); (K,) with a (K,) index array gives (K,).
        pick: Which pairs each angle belongs to.
    """
    eax, eay, ebx, eby, r = (e[pick] for e in ends)
    if isinstance(pick, slice):
        eax, eay, ebx, eby, r = (e[:, None] for e in (eax, eay, ebx, eby, r))
    c2, s2 = np.cos(theta2), np.sin(theta2)
    fax, fay = eax * c2 + eay * s2, eay * c2 - eax * s2
    fbx, fby = ebx * c2 + eby * s2, eby * c2 - ebx * s2
    disk = point_segment_distance(0.0, 0.0, eax, eay, ebx, eby) - arm.h2
    box = segment_box_distance(fax, fay, fbx, fby, arm.l2, arm.h2)
    return np.minimum(box, disk) - r


def build_grid_exhaustive(
    arm: PlanarArm, obstacles: Sequence[Obstacle], resolution: float, clearance: float = 0.0
) -> BaselineGrid:
    """The same grid as :func:`build_grid` from the full clearance of every cell centre (slow:
    the reference the fast map is tested against)."""
    bound = displacement_bound(arm, resolution / 2.0, resolution / 2.0)
    occupied = centre_clearance(arm, obstacles, resolution, clearance) <= bound
    lo = np.array([arm.limits[0][0], arm.limits[1][0]])
    return BaselineGrid(resolution=resolution, lo=lo, occupied=occupied)


def segment_free(
    arm: PlanarArm,
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray],
    p: np.ndarray,
    q: np.ndarray,
    margin: float = 0.0,
    tol: float = SHORTCUT_TOL,
) -> bool:
    """True when the straight joint-space motion p -> q [rad] is certified collision-free.

    Samples are spaced so that no arm point is more than ``tol`` [m] from where it is at the
    nearest sample; the motion is free when every sample has clearance > ``tol``.
    """
    a, b, r = arrays
    if len(a) == 0:
        return True
    d = np.asarray(q, dtype=float) - np.asarray(p, dtype=float)
    total = displacement_bound(arm, d[0], d[1])
    n = max(2, math.ceil(total / (2.0 * tol)) + 1)
    for s0 in range(0, n, CHUNK):
        s = np.arange(s0, min(n, s0 + CHUNK)) / (n - 1)
        samples = p[None, :] + s[:, None] * d[None, :]
        if np.any(exact_clearance(arm, a, b, r, samples, margin) <= tol):
            return False
    return True


def path_length(path: np.ndarray) -> float:
    """Joint-space length of a polyline (N, 2) [rad]."""
    if len(path) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(path, axis=0).T)))


def astar(
    occupied: np.ndarray, start: tuple[int, int], goal: tuple[int, int], weight: float
) -> tuple[list[int] | None, int]:
    """Weighted A* on an 8-connected grid, costs in cell units.

    Args:
        occupied: (n1, n2) bool grid.
        start, goal: Cell indices (i, j).
        weight: w in f = (1 - w) g + w h.

    Returns:
        (flat cell indices from start to goal, or None when unreachable; expansions).
    """
    n1, n2 = occupied.shape
    blocked = occupied.ravel().tolist()
    size = n1 * n2
    g = [math.inf] * size
    parent = [-1] * size
    closed = bytearray(size)
    gi, gj = goal
    s = start[0] * n2 + start[1]
    target = gi * n2 + gj
    wg, wh = 1.0 - weight, weight
    g[s] = 0.0
    heap = [(wh * math.hypot(start[0] - gi, start[1] - gj), s)]
    moves = [
        (-1, -1, _SQRT2),
        (-1, 0, 1.0),
        (-1, 1, _SQRT2),
        (0, -1, 1.0),
        (0, 1, 1.0),
        (1, -1, _SQRT2),
        (1, 0, 1.0),
        (1, 1, _SQRT2),
    ]
    expanded = 0
    hypot, push, pop = math.hypot, heapq.heappush, heapq.heappop
    while heap:
        _, u = pop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        expanded += 1
        if u == target:
            cells = [u]
            while parent[u] >= 0:
                u = parent[u]
                cells.append(u)
            return cells[::-1], expanded
        ui, uj = divmod(u, n2)
        gu = g[u]
        for di, dj, cost in moves:
            vi, vj = ui + di, uj + dj
            if vi < 0 or vj < 0 or vi >= n1 or vj >= n2:
                continue
            v = vi * n2 + vj
            if blocked[v] or closed[v]:
                continue
            gv = gu + cost
            if gv < g[v]:
                g[v] = gv
                parent[v] = u
                push(heap, (wg * gv + wh * hypot(vi - gi, vj - gj), v))
    return None, expanded


def drop_collinear(path: np.ndarray) -> np.ndarray:
    """Remove interior waypoints where the direction does not change (grid paths)."""
    if len(path) < 3:
        return path
    d = np.diff(path, axis=0)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    dot = np.sum(d[:-1] * d[1:], axis=1)
    scale = np.hypot(*d[:-1].T) * np.hypot(*d[1:].T)
    keep = np.ones(len(path), dtype=bool)
    keep[1:-1] = ~((np.abs(cross) <= 1e-9 * scale) & (dot > 0))
    return path[keep]


def shortcut(
    arm: PlanarArm,
    obstacles: Sequence[Obstacle],
    path: np.ndarray,
    margin: float = 0.0,
    tol: float = SHORTCUT_TOL,
) -> np.ndarray:
    """Greedy farthest-reachable-waypoint shortcutting of a certified path (N, 2) [rad].

    From each kept waypoint, jump to the farthest later waypoint reachable by a certified
    straight segment (:func:`segment_free`); fall back to the next waypoint (already certified
    by the grid) when none is.
    """
    path = drop_collinear(path)
    arrays = obstacle_arrays(obstacles)
    out = [path[0]]
    i, n = 0, len(path)
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not segment_free(arm, arrays, path[i], path[j], margin, tol):
            j -= 1
        out.append(path[j])
        i = j
    return np.array(out)


def _empty_result(
    status: str, message: str, grid: BaselineGrid, expanded: int, times: tuple[float, ...]
) -> BaselineResult:
    empty = np.empty((0, 2))
    t_map, t_search, t_short, t_total = times
    return BaselineResult(
        status,
        message,
        empty,
        empty,
        math.nan,
        math.nan,
        expanded,
        BaselineTiming(t_map, t_search, t_short, t_total),
        grid,
    )


def plan(
    arm: PlanarArm,
    obstacles: Sequence[Obstacle],
    start: np.ndarray,
    goal: np.ndarray,
    resolution: float = math.radians(1.0),
    weight: float = 0.7,
    clearance: float = 0.0,
    do_shortcut: bool = True,
    tol: float = SHORTCUT_TOL,
) -> BaselineResult:
    """Plan start -> goal [rad] with the brute-force map, heap A* and greedy shortcutting.

    Args:
        resolution: Cell size [rad].
        weight: A* weight w in (0, 1).
        clearance: Extra margin on every obstacle [m].
        do_shortcut: Shortcut the grid path.
        tol: Shortcut certification tolerance [m].
    """
    t0 = time.perf_counter()
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    grid = build_grid(arm, obstacles, resolution, clearance)
    t1 = time.perf_counter()
    map_ms = (t1 - t0) * 1e3

    arrays = obstacle_arrays(obstacles)
    ends = np.stack([start, goal])
    c_ends = exact_clearance(arm, *arrays, ends, clearance)
    n1, n2 = grid.occupied.shape
    cells = np.clip(np.floor((ends - grid.lo) / resolution).astype(int), 0, [n1 - 1, n2 - 1])
    centres = grid.lo + (cells + 0.5) * resolution
    for k, name in enumerate(("start", "goal")):
        if not arm.within_limits(*ends[k]) or c_ends[k] <= 0:
            t = (time.perf_counter() - t0) * 1e3
            return _empty_result(
                f"invalid_{name}",
                f"{name} collides or is outside the limits",
                grid,
                0,
                (map_ms, 0.0, 0.0, t),
            )
        if grid.occupied[tuple(cells[k])] or not segment_free(
            arm, arrays, ends[k], centres[k], clearance, tol
        ):
            t = (time.perf_counter() - t0) * 1e3
            return _empty_result(
                "no_path",
                f"{name} cell is blocked in the conservative map",
                grid,
                0,
                (map_ms, 0.0, 0.0, t),
            )

    flat, expanded = astar(grid.occupied, tuple(cells[0]), tuple(cells[1]), weight)
    t2 = time.perf_counter()
    search_ms = (t2 - t1) * 1e3
    if flat is None:
        return _empty_result(
            "no_path",
            "start and goal are not connected in the map",
            grid,
            expanded,
            (map_ms, search_ms, 0.0, (t2 - t0) * 1e3),
        )
    ij = np.array(np.unravel_index(np.array(flat), (n1, n2))).T
    raw = np.vstack([start, grid.lo + (ij + 0.5) * resolution, goal])
    path = shortcut(arm, obstacles, raw, clearance, tol) if do_shortcut else raw
    t3 = time.perf_counter()
    return BaselineResult(
        status="ok",
        message=f"{len(path)} waypoints",
        path=path,
        raw_path=raw,
        length=path_length(path),
        raw_length=path_length(raw),
        expanded=expanded,
        timing=BaselineTiming(map_ms, search_ms, (t3 - t2) * 1e3, (t3 - t0) * 1e3),
        grid=grid,
    )
