"""Smallest fcl distance over sets of convex part pairs, skipping pairs a proven bound clears.

The certified path check (robot_description.path_check) needs, at every sample, the smallest
distance between the moving arm's convex parts and everything they can hit. fcl's broad phase
(trimesh's CollisionManager) finds it, but every sample then pays for moving each part in
every manager that holds it and for a Python callback per candidate pair. This module does the
same search on a lower bound it can prove, computed for all pairs at once with numpy:

Ball cover. Every part is the convex hull of its vertices (fcl ``Convex``). Its vertices' box
in their principal axes contains the hull; that box is cut into ``n`` equal slabs along its
longest side, and each slab lies in the ball about its centre whose radius is the slab's half
diagonal. For a compact part (``n = 1``, or when that is no tighter) the ball about the box
centre through the farthest vertex is used instead (a ball is convex: holding the vertices it
holds the hull). Either way the union of the balls contains the part in the part's own frame,
hence in any pose of it (a rigid motion moves the balls with it). Radii carry a relative 1e-9
and an absolute ``COVER_EPS_M`` for float rounding.

Lower bound. For parts A, B covered by balls (a_i, r_i), (b_j, s_j)::

    dist(A, B) >= min_ij (|a_i - b_j| - r_i - s_j)                                  [m]

since any point of A lies in some ball a_i and any point of B in some ball b_j.

Branch and bound (:func:`search`). The pairs are tried in increasing order of their bound; a
pair is skipped (and so is every later one) once its bound is at least the smallest fcl
distance found so far plus ``SKIP_SLACK_M``: its true distance is then at least that bound, and
fcl's GJK distance of it at least the bound minus fcl's 1e-6 m tolerance, so it could not have
been the minimum. The result is the same minimum (and, but for ties, the same pair) as fcl over
every pair. With a ``cutoff`` the search only answers "the minimum, if it is below the cutoff":
otherwise it returns a proven lower bound (at least the cutoff) without measuring anything.

Distances are fcl's *unsigned* ones (-1 for intersecting parts; see path_check._min_distance
for why not signed): an intersection ends the search at once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import fcl
import numpy as np

COVER_EPS_M = 1e-9
"""Absolute margin added to every covering ball's radius [m] (float rounding)."""

SKIP_SLACK_M = 2e-6
"""A pair is skipped only when its bound exceeds the best fcl distance by this much [m]: fcl's
GJK distance is exact to about 1e-6 m, so a skipped pair's fcl distance is above the best."""

MAX_SLABS = 8
"""Most balls per part (an elongated part is cut into at most this many slabs)."""

_REQUEST = fcl.DistanceRequest(enable_signed_distance=False)


def sphere_cover(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Balls whose union contains the convex hull of ``vertices`` (module docstring).

    Args:
        vertices: (N, 3) points [m], N >= 1.

    Returns:
        (centres (S, 3) [m], radii (S,) [m]), 1 <= S <= MAX_SLABS.
    """
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"vertices must be a finite (N >= 1, 3) array, got {v.shape}")
    c0 = v.mean(axis=0)
    # Principal axes (rows, orthonormal): a prism's long side comes out as one of them.
    _, _, axes = np.linalg.svd(v - c0, full_matrices=True)
    p = (v - c0) @ axes.T  # (N, 3) coordinates along the axes
    lo, hi = p.min(axis=0), p.max(axis=0)
    ext = hi - lo
    mid = (lo + hi) / 2
    centre = c0 + mid @ axes
    r_one = float(np.linalg.norm(v - centre, axis=1).max())
    k = int(np.argmax(ext))
    side = float(np.delete(ext, k).max())
    n = int(min(MAX_SLABS, max(1, math.ceil(ext[k] / max(side, 1e-12)))))
    slab = float(ext[k]) / n
    half_diag = 0.5 * math.sqrt(slab**2 + float(np.sum(np.delete(ext, k) ** 2)))
    if n == 1 or half_diag >= r_one:
        centres, radii = centre[None, :], np.array([r_one])
    else:
        q = np.tile(mid, (n, 1))
        q[:, k] = lo[k] + slab * (np.arange(n) + 0.5)
        centres, radii = c0 + q @ axes, np.full(n, half_diag)
    return centres, radii * (1 + 1e-9) + COVER_EPS_M


class PartSet:
    """Convex parts with their own fcl objects, poses and covering balls.

    A part's fcl object is given its pose only when one of its pairs needs an fcl distance
    (most pairs are skipped by the bound, and most parts with them). The balls of a part are
    consecutive: part i has balls ``start[i]:start[i + 1]``.

    Args:
        parts: (part name, link name, fcl geometry, (N, 3) vertices [m] in the link frame) per
            part; the geometry is shared, not copied (python-fcl never frees it from an
            object, so several objects may hold one geometry).
    """

    def __init__(self, parts: Sequence[tuple[str, str, Any, np.ndarray]]) -> None:
        self.names: tuple[str, ...] = tuple(p[0] for p in parts)
        self.link: tuple[str, ...] = tuple(p[1] for p in parts)
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.names)}
        self._objs = [fcl.CollisionObject(g, fcl.Transform()) for _, _, g, _ in parts]
        centres, radii = [], []
        for _, _, _, verts in parts:
            c, r = sphere_cover(verts)
            centres.append(c)
            radii.append(r)
        self.start = np.cumsum([0] + [len(r) for r in radii])
        self.local = np.vstack(centres) if centres else np.zeros((0, 3))
        """(S, 3) ball centres in their link frames [m]."""
        self.radius = np.concatenate(radii) if radii else np.zeros(0)
        """(S,) ball radii [m]."""
        self.world = self.local.copy()
        """(S, 3) ball centres at the current poses [m]."""
        self._T: list[np.ndarray] = [np.eye(4) for _ in parts]
        self._stale: set[int] = set(range(len(parts)))  # poses not yet given to fcl
        self.exact_calls = 0
        """fcl distance queries made so far (for profiling and tests)."""

    def __len__(self) -> int:
        return len(self.names)

    def balls(self, parts: Sequence[int] | np.ndarray) -> np.ndarray:
        """The ball indices of ``parts``, part after part."""
        idx = [int(i) for i in parts]
        if not idx:
            return np.zeros(0, dtype=int)
        return np.concatenate([np.arange(self.start[i], self.start[i + 1]) for i in idx])

    def pose(self, parts: Sequence[int] | np.ndarray, T: np.ndarray) -> None:
        """Place ``parts`` (indices, all in one rigid body) at ``T`` (4, 4), robot <- link."""
        for i in parts:
            self._T[int(i)] = T
            self._stale.add(int(i))
        rows = self.balls(parts)
        self.world[rows] = self.local[rows] @ T[:3, :3].T + T[:3, 3]

    def pose_bodies(self, body_parts: Sequence[Sequence[int]], rows: np.ndarray,
                    ball_body: np.ndarray, Ts: np.ndarray, balls: bool = True) -> None:
        """Place several rigid bodies at once.

        Args:
            body_parts: Per body k, its parts.
            rows: (R,) every ball of those parts.
            ball_body: (R,) each ball's body k.
            Ts: (K, 4, 4) body k's pose, robot <- link.
            balls: Also move the balls (False: only the fcl poses; the balls' centres are then
                stale until the next call with True, and no bound may be taken from them).
        """
        for k, ps in enumerate(body_parts):
            T = Ts[k]
            for i in ps:
                self._T[i] = T
            self._stale.update(ps)
        if balls:
            R, t = Ts[ball_body, :3, :3], Ts[ball_body, :3, 3]
            self.world[rows] = np.einsum("rij,rj->ri", R, self.local[rows]) + t

    def _obj(self, k: int) -> Any:
        """Part k's fcl object, at its current pose."""
        if k in self._stale:
            T = self._T[k]
            self._objs[k].setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))
            self._stale.discard(k)
        return self._objs[k]

    def distance(self, i: int, j: int, other: PartSet | None = None) -> float:
        """fcl's unsigned distance [m] of part i and part j of ``other`` (default: this set)
        at their current poses (-1: they intersect)."""
        o = self if other is None else other
        self.exact_calls += 1
        return float(fcl.distance(self._obj(i), o._obj(j), _REQUEST, fcl.DistanceResult()))


@dataclass(frozen=True)
class Block:
    """All pairs of some parts of one set (rows) with some parts of another (columns).

    Attributes:
        rows, cols: (A,), (B,) the parts.
        row_balls, col_balls: Their balls, part after part.
        row_starts, col_starts: (A,), (B,) each part's first ball in ``row_balls`` /
            ``col_balls``.
    """

    rows: np.ndarray
    cols: np.ndarray
    row_balls: np.ndarray
    col_balls: np.ndarray
    row_starts: np.ndarray
    col_starts: np.ndarray
    radii: np.ndarray
    """(row balls, column balls) sums of the two radii [m]."""
    all_cols: bool
    """The columns are every ball of their set, in order (no gather needed)."""

    @staticmethod
    def of(a: PartSet, rows: Sequence[int], b: PartSet, cols: Sequence[int]) -> Block:
        """The block of parts ``rows`` of ``a`` against parts ``cols`` of ``b``."""
        r = np.asarray(rows, dtype=int)
        c = np.asarray(cols, dtype=int)
        rs = np.cumsum([0] + [int(a.start[i + 1] - a.start[i]) for i in r[:-1]]) if len(r) else r
        cs = np.cumsum([0] + [int(b.start[j + 1] - b.start[j]) for j in c[:-1]]) if len(c) else c
        ra, rb = a.balls(r), b.balls(c)
        return Block(r, c, ra, rb, np.asarray(rs, dtype=int), np.asarray(cs, dtype=int),
                     a.radius[ra][:, None] + b.radius[rb][None, :],
                     bool(np.array_equal(rb, np.arange(len(b.radius)))))

    def bounds(self, a: PartSet, b: PartSet) -> np.ndarray:
        """(A, B) proven lower bounds [m] on the distance of every pair at the current poses
        (module docstring): the smallest ball gap of each part pair."""
        if len(self.rows) == 0 or len(self.cols) == 0:
            return np.full((len(self.rows), len(self.cols)), math.inf)
        wb = b.world if self.all_cols else b.world[self.col_balls]
        # Differences, not |a|^2 + |b|^2 - 2ab: that loses ~1e-8 m to cancellation near 0.
        d = a.world[self.row_balls][:, None, :] - wb[None, :, :]
        gap = np.sqrt(np.einsum("ijk,ijk->ij", d, d)) - self.radii
        gap = np.minimum.reduceat(gap, self.row_starts, axis=0)
        return np.minimum.reduceat(gap, self.col_starts, axis=1)


def search(a: PartSet, b: PartSet, block: Block, lb: np.ndarray, cutoff: float = math.inf,
           measured: list[tuple[int, float]] | None = None) -> tuple[float, int, int, bool]:
    """The smallest fcl distance over the pairs of ``block`` whose bound ``lb`` (A, B) [m] is
    finite (+inf excludes a pair), if it is below ``cutoff`` [m] (module docstring).

    Args:
        measured: When given, every pair measured is appended: (index into ``lb.ravel()``,
            its fcl distance [m]).

    Returns:
        (value [m], part of ``a``, part of ``b``, exact): exact True: the minimum and its pair
        (-1 when the parts intersect); False: a proven lower bound on the minimum, at least
        ``min(cutoff, smallest bound)``, and no pair (-1, -1).
    """
    flat = lb.ravel()
    if flat.size == 0:
        return math.inf, -1, -1, True
    low = float(flat.min())
    if low == math.inf:  # no pair at all: nothing to measure
        return math.inf, -1, -1, True
    if low >= cutoff:  # nothing can come below the cutoff: the bound is the answer
        return low, -1, -1, False
    cand = np.flatnonzero(flat < cutoff + SKIP_SLACK_M)
    best, found = cutoff, -1
    ncol = lb.shape[1]
    for f in cand[np.argsort(flat[cand], kind="stable")].tolist():
        if flat[f] >= best + SKIP_SLACK_M:
            break
        i, j = int(block.rows[f // ncol]), int(block.cols[f % ncol])
        d = a.distance(i, j, b)
        if measured is not None:
            measured.append((f, d))
        if d < best:
            best, found = d, f
            if d <= 0.0:
                break
    if found < 0:  # every pair measured was >= cutoff, every other one's bound above it
        return cutoff, -1, -1, False
    return best, int(block.rows[found // ncol]), int(block.cols[found % ncol]), True


def part_set_from_managers(parts: Mapping[str, Sequence[tuple[str, Any]]],
                           managers: Mapping[str, Any]) -> PartSet:
    """A PartSet of every part of ``parts`` (link -> [(part name, trimesh mesh)]), sharing the
    fcl geometry of the link managers ``managers`` (link -> trimesh CollisionManager)."""
    rows = []
    for link, ps in parts.items():
        objs = managers[link]._objs  # trimesh's fcl handles (package-internal)
        for name, mesh in ps:
            rows.append((name, link, objs[name]["geom"], np.asarray(mesh.vertices)))
    return PartSet(rows)
