"""Smallest fcl distance over a set of convex part pairs, skipping pairs a proven bound clears.

The certified path check (robot_description.path_check) needs, at every sample, the smallest
distance between the moving arm's convex parts and everything they can hit. fcl's broad phase
(trimesh's CollisionManager) finds it, but every sample then pays for moving each part in
every manager that holds it and for a Python callback per candidate pair. This module does the
same search with a lower bound it can prove:

Sphere cover. Every part is the convex hull of its vertices (fcl ``Convex``). Its vertices'
box in their principal axes contains the hull; that box is cut into ``n`` equal slabs along its
longest side, and each slab lies in the ball about its centre whose radius is the slab's half
diagonal. For a compact part (``n = 1``) the ball about the box centre through the farthest
vertex is used instead (a ball is convex, so holding the vertices it holds the hull). Either
way the union of the balls contains the part, in the part's own frame, hence in any pose of it
(a rigid motion moves the balls with it). Radii carry a relative 1e-9 and an absolute
``COVER_EPS_M`` for float rounding.

Lower bound. For parts A, B covered by balls (a_i, r_i), (b_j, s_j)::

    dist(A, B) >= min_ij (|a_i - b_j| - r_i - s_j)                                  [m]

since any point of A lies in some ball a_i and any point of B in some ball b_j.

Branch and bound. The pairs are tried in increasing order of their bound; a pair is skipped
(and so is every later one) once its bound is at least the smallest fcl distance found so far
plus ``SKIP_SLACK_M``: its true distance is then at least that bound, and fcl's GJK distance of
it at least the bound minus fcl's 1e-6 m tolerance, so it could not have been the minimum. The
result is the same minimum (and, but for ties, the same pair) as fcl over every pair.

Distances are fcl's *unsigned* ones (-1 for intersecting parts; see path_check._min_distance
for why not signed): an intersection ends the search at once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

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


@dataclass(frozen=True)
class PairTable:
    """Part pairs to search, with their covering-ball pairs (internal layout of PartSet).

    Attributes:
        a, b: (P,) part indices of each pair.
        sa, sb: (Q,) ball indices of every ball pair, grouped by part pair.
        starts: (P,) first ball pair of each part pair in ``sa``/``sb``.
    """

    a: np.ndarray
    b: np.ndarray
    sa: np.ndarray
    sb: np.ndarray
    starts: np.ndarray

    def __len__(self) -> int:
        return len(self.a)


class PartSet:
    """Convex parts with their own fcl objects, poses, covering balls and pair searches.

    A part's fcl object is set to its pose only when one of its pairs needs an exact distance
    (most pairs are skipped by the bound, and most parts with them).

    Args:
        parts: (part name, link name, fcl geometry, (N, 3) vertices [m] in the link frame) per
            part; the geometry is shared, not copied (python-fcl never frees it from an object).
    """

    def __init__(self, parts: Sequence[tuple[str, str, fcl.CollisionGeometry, np.ndarray]]) -> None:
        self.names: tuple[str, ...] = tuple(p[0] for p in parts)
        self.link: tuple[str, ...] = tuple(p[1] for p in parts)
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.names)}
        self._objs = [fcl.CollisionObject(g, fcl.Transform()) for _, _, g, _ in parts]
        centres, radii, owner = [], [], []
        self.balls: list[np.ndarray] = []  # part -> its ball indices
        for i, (_, _, _, verts) in enumerate(parts):
            c, r = sphere_cover(verts)
            self.balls.append(np.arange(len(radii), len(radii) + len(r)))
            centres.append(c)
            radii.extend(r.tolist())
            owner.extend([i] * len(r))
        self._local = np.vstack(centres) if centres else np.zeros((0, 3))
        self.radius = np.asarray(radii, dtype=float)
        self.owner = np.asarray(owner, dtype=int)
        self.world = self._local.copy()  # (S, 3) ball centres at the current poses [m]
        self._T: list[np.ndarray] = [np.eye(4) for _ in parts]
        self._stale: set[int] = set(range(len(parts)))  # poses not yet given to fcl
        self.exact_calls = 0  # fcl distance queries made (for profiling and tests)

    def __len__(self) -> int:
        return len(self.names)

    def pose(self, parts: Sequence[int] | np.ndarray, T: np.ndarray) -> None:
        """Place ``parts`` (indices, all in one rigid body) at ``T`` (4, 4), robot <- link."""
        idx = np.asarray(parts, dtype=int)
        for i in idx.tolist():
            self._T[i] = T
            self._stale.add(i)
        rows = np.concatenate([self.balls[i] for i in idx.tolist()]) if len(idx) else idx
        self.world[rows] = self._local[rows] @ T[:3, :3].T + T[:3, 3]

    def pose_links(self, link_parts: Sequence[np.ndarray], rows: np.ndarray,
                   ball_link: np.ndarray, Ts: np.ndarray) -> None:
        """Place several rigid bodies at once: body k's parts ``link_parts[k]`` at ``Ts[k]``
        ((K, 4, 4)); ``rows`` (R,) are all their balls and ``ball_link`` (R,) each ball's k."""
        for k, ps in enumerate(link_parts):
            T = Ts[k]
            for i in ps.tolist():
                self._T[i] = T
                self._stale.add(i)
        R, t = Ts[ball_link, :3, :3], Ts[ball_link, :3, 3]
        self.world[rows] = np.einsum("rij,rj->ri", R, self._local[rows]) + t

    def table(self, pairs: Sequence[tuple[int, int]], other: PartSet | None = None
              ) -> PairTable:
        """The search table of ``pairs`` (i, j): part i of this set, part j of ``other``
        (default: this set)."""
        o = self if other is None else other
        a = np.array([p[0] for p in pairs], dtype=int)
        b = np.array([p[1] for p in pairs], dtype=int)
        sa: list[int] = []
        sb: list[int] = []
        starts: list[int] = []
        for i, j in zip(a.tolist(), b.tolist(), strict=True):
            starts.append(len(sa))
            ga, gb = self.balls[i], o.balls[j]
            sa.extend(np.repeat(ga, len(gb)).tolist())
            sb.extend(np.tile(gb, len(ga)).tolist())
        return PairTable(a, b, np.asarray(sa, dtype=int), np.asarray(sb, dtype=int),
                         np.asarray(starts, dtype=int))

    def bounds(self, table: PairTable, other: PartSet | None = None) -> np.ndarray:
        """(P,) proven lower bounds [m] on the distance of each pair at the current poses."""
        o = self if other is None else other
        if len(table) == 0:
            return np.zeros(0)
        gap = (np.linalg.norm(self.world[table.sa] - o.world[table.sb], axis=1)
               - self.radius[table.sa] - o.radius[table.sb])
        return np.minimum.reduceat(gap, table.starts)

    def _obj(self, k: int) -> fcl.CollisionObject:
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

    def min_distance(self, table: PairTable, best: float = math.inf,
                     other: PartSet | None = None) -> tuple[float, int]:
        """Smallest fcl distance [m] over the pairs of ``table`` that is below ``best``, and
        its pair's row in the table (``(best, -1)`` when no pair comes below ``best``).

        Branch and bound on :meth:`bounds` (module docstring): the same minimum as fcl over
        every pair; -1 (an intersection) ends the search.
        """
        lb = self.bounds(table, other)
        found = -1
        for p in np.argsort(lb, kind="stable").tolist():
            if lb[p] >= best + SKIP_SLACK_M:
                break
            d = self.distance(int(table.a[p]), int(table.b[p]), other)
            if d < best:
                best, found = d, p
                if d <= 0.0:
                    break
        return best, found

    def touching(self, table: PairTable, other: PartSet | None = None
                 ) -> list[tuple[int, float]]:
        """Rows of ``table`` whose parts touch or intersect (fcl distance <= 0), with it; only
        pairs whose bound is at most ``SKIP_SLACK_M`` are measured (the others are apart)."""
        lb = self.bounds(table, other)
        out = []
        for p in np.flatnonzero(lb <= SKIP_SLACK_M).tolist():
            d = self.distance(int(table.a[p]), int(table.b[p]), other)
            if d <= 0.0:
                out.append((p, d))
        return out


def part_set_from_managers(parts: Mapping[str, Sequence[tuple[str, object]]],
                           managers: Mapping[str, object]) -> PartSet:
    """A PartSet of every part of ``parts`` (link -> [(part name, trimesh mesh)]), sharing the
    fcl geometry of the link managers ``managers`` (link -> trimesh CollisionManager)."""
    rows = []
    for link, ps in parts.items():
        objs = managers[link]._objs  # type: ignore[attr-defined]  # trimesh's fcl handles
        for name, mesh in ps:
            rows.append((name, link, objs[name]["geom"], np.asarray(mesh.vertices)))  # type: ignore[attr-defined]
    return PartSet(rows)
