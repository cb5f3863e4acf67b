"""The gridded C-space (the paper's Fig. 12), built conservatively from the analytic map.

A cell is marked occupied when *any* configuration in the closed cell may collide, so a path
that stays in free closed cells is collision-free for the true continuous geometry:

- Upper arm: its colliding theta1 set is exact (it does not depend on theta2), so a row is
  occupied when that set meets the row's closed theta1 span. No inflation is needed.
- Forearm: the colliding theta2 set is computed at the column's centre theta1_c with every
  obstacle grown by ``delta = 2 R sin(res / 4)``, the largest distance any forearm point moves
  when theta1 changes by res/2 (R = l1 + sqrt(l2^2 + w2^2/4), its farthest point from the
  shoulder). If (theta1, theta2) collides for some theta1 in the column, then (theta1_c, theta2)
  collides with the grown obstacles; so a cell is occupied when that grown set meets the cell's
  closed theta2 span. theta2 is handled exactly, only theta1 is inflated.

Cell (i, j) covers [lo1 + i res, lo1 + (i+1) res) x [lo2 + j res, lo2 + (j+1) res), centre at
+ res/2; n = floor((hi - lo) / res) cells per axis, so every cell lies inside the joint limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.arm import PlanarArm
from planner.cspace import forearm_arcs, upper_arm_arcs
from planner.errors import InvalidInput
from planner.intervals import TWO_PI, wrap_angle
from planner.obstacles import Obstacle

_EDGE_EPS = 1e-9  # rad: widen intervals before rasterising so round-off never frees a cell


@dataclass(frozen=True)
class OccupancyGrid:
    """Boolean C-space grid.

    Attributes:
        resolution: Cell size [rad].
        lo: (2,) lower joint limits [rad] (the grid's corner).
        occupied: (n1, n2) bool, theta1 index first; True where the planner treats it blocked.
        upper_blocked: (n1,) bool, rows blocked by the upper arm alone.
    """

    resolution: float
    lo: np.ndarray
    occupied: np.ndarray
    upper_blocked: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(n1, n2) number of cells along theta1 and theta2."""
        return self.occupied.shape

    def centre(self, i: np.ndarray | int, j: np.ndarray | int) -> np.ndarray:
        """Cell centre(s) [rad], shape (..., 2)."""
        i = np.asarray(i)
        j = np.asarray(j)
        r = self.resolution
        return np.stack([self.lo[0] + (i + 0.5) * r, self.lo[1] + (j + 0.5) * r], axis=-1)

    def cell_of(self, q: np.ndarray) -> tuple[int, int]:
        """Index (i, j) of the cell containing configuration q (2,) [rad], clipped to the grid."""
        n1, n2 = self.shape
        i = int(np.clip(math.floor((q[0] - self.lo[0]) / self.resolution), 0, n1 - 1))
        j = int(np.clip(math.floor((q[1] - self.lo[1]) / self.resolution), 0, n2 - 1))
        return i, j


def grid_shape(arm: PlanarArm, resolution: float) -> tuple[int, int]:
    """Number of whole cells (n1, n2) that fit inside the joint limits."""
    (lo1, hi1), (lo2, hi2) = arm.limits
    n1 = math.floor((hi1 - lo1) / resolution + 1e-9)
    n2 = math.floor((hi2 - lo2) / resolution + 1e-9)
    return n1, n2


def _span_marks(
    lo: np.ndarray, hi: np.ndarray, start: float, res: float, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Difference marks of the cells of an axis that closed circular arcs [lo, hi] touch.

    Args:
        lo, hi: (k,) arcs [rad], hi - lo < 2 pi. start: axis origin [rad]. n: cells on the axis.

    Returns:
        which: indices into the k arcs of each kept span; first, stop: first cell and one past
        the last cell of that span (so +1 at ``first``, -1 at ``stop`` then a cumulative sum).
    """
    lo = np.asarray(lo, dtype=float) - _EDGE_EPS
    hi = np.asarray(hi, dtype=float) + _EDGE_EPS
    base = wrap_angle(lo)
    width = hi - lo
    arc = np.arange(lo.size)
    which, first, stop = [], [], []
    # Each arc appears at its wrapped position and one turn lower (limits lie in [-pi, pi]).
    for shift in (0.0, -TWO_PI):
        a = base + shift
        j0 = np.maximum(np.ceil((a - start) / res).astype(np.int64) - 1, 0)
        j1 = np.minimum(np.floor((a + width - start) / res).astype(np.int64), n - 1)
        keep = j0 <= j1
        which.append(arc[keep])
        first.append(j0[keep])
        stop.append(j1[keep] + 1)
    return np.concatenate(which), np.concatenate(first), np.concatenate(stop)


def _add_counts(mark: np.ndarray, index: np.ndarray, sign: int) -> None:
    """mark[index] += sign for every entry of index, repeated indices counted each time.

    The same as ``np.add.at`` (which is slow, one unbuffered step per entry), from a sort.

    Args:
        mark: (n,) int array, changed in place. index: (k,) int indices into it.
    """
    cells, counts = np.unique(index, return_counts=True)
    mark[cells] += (sign * counts).astype(mark.dtype)


def _rasterise_rows(
    lo: np.ndarray, hi: np.ndarray, start: float, res: float, n: int
) -> np.ndarray:
    """(n,) bool: cells of one axis that closed circular arcs [lo, hi] [rad] touch."""
    _, first, stop = _span_marks(lo, hi, start, res, n)
    mark = np.zeros(n + 1, dtype=np.int64)
    _add_counts(mark, first, 1)
    _add_counts(mark, stop, -1)
    return np.cumsum(mark[:n]) > 0


def build_grid(
    arm: PlanarArm, obstacles: Sequence[Obstacle], resolution: float, clearance: float = 0.0
) -> OccupancyGrid:
    """Conservative occupancy grid of the arm's C-space over its joint limits.

    Args:
        arm: The planar arm.
        obstacles: Points and segments in the arm frame.
        resolution: Cell size [rad], > 0.
        clearance: Global margin added to every obstacle radius [m], >= 0.

    Returns:
        The OccupancyGrid; cost O(n1 * M) closed-form evaluations plus O(n1 * n2) raster work.
    """
    if not (math.isfinite(resolution) and resolution > 0):
        raise InvalidInput(f"resolution must be > 0 rad, got {resolution!r}")
    if not (math.isfinite(clearance) and clearance >= 0):
        raise InvalidInput(f"clearance must be >= 0 m, got {clearance!r}")
    n1, n2 = grid_shape(arm, resolution)
    if n1 < 1 or n2 < 1:
        raise InvalidInput(
            f"resolution {math.degrees(resolution):.4g} deg is coarser than the joint range"
        )
    (lo1, _), (lo2, _) = arm.limits
    lo = np.array([lo1, lo2])
    if not obstacles:
        empty = np.zeros((n1, n2), dtype=bool)
        return OccupancyGrid(resolution, lo, empty, np.zeros(n1, dtype=bool))

    up = upper_arm_arcs(arm, obstacles, clearance)
    if np.any(up.full):
        rows = np.ones(n1, dtype=bool)
    else:
        act = up.active
        rows = _rasterise_rows(
            np.concatenate([up.upper_lo[act], up.lower_lo[act]]),
            np.concatenate([up.upper_hi[act], up.lower_hi[act]]),
            lo1,
            resolution,
            n1,
        )

    occupied = np.zeros((n1, n2), dtype=bool)
    occupied[rows] = True
    free_rows = np.flatnonzero(~rows)
    if free_rows.size:
        theta1 = lo1 + (free_rows + 0.5) * resolution
        reach = arm.l1 + arm.forearm_reach
        delta = 2.0 * reach * math.sin(resolution / 4.0)
        arcs = forearm_arcs(arm, obstacles, theta1, clearance + delta)
        full_cols = np.any(arcs.full, axis=1)
        occupied[free_rows[full_cols]] = True
        act = arcs.active & ~full_cols[:, None]
        k, _ = np.nonzero(act)
        if k.size:
            offset = theta1[k]
            lo_all = np.concatenate([arcs.upper_lo[act], arcs.lower_lo[act]]) - np.tile(offset, 2)
            hi_all = np.concatenate([arcs.upper_hi[act], arcs.lower_hi[act]]) - np.tile(offset, 2)
            row_ids = np.tile(free_rows[k], 2)
            which, first, stop = _span_marks(lo_all, hi_all, lo2, resolution, n2)
            base = row_ids[which] * (n2 + 1)
            # int32 keeps numpy's fast cumulative-sum loop (int8/int16 have none) at half the
            # memory of int64; every row's marks sum to zero, so one flat cumulative sum over
            # the padded rows is the same as one per row.
            mark = np.zeros(n1 * (n2 + 1), dtype=np.int32)
            _add_counts(mark, base + first, 1)
            _add_counts(mark, base + stop, -1)
            np.cumsum(mark, out=mark)
            np.logical_or(occupied, mark.reshape(n1, n2 + 1)[:, :n2], out=occupied)
    return OccupancyGrid(resolution, lo, occupied, rows)
