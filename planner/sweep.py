"""Critical collision angles of a rotating rounded rectangle against a fixed capsule.

This is the analytic core of the C-space mapping (the paper's section III, eqs. 1-21). Both links
of the arm reduce to the same question: a body that rotates about a pivot, how far can it turn
before it touches an obstacle?

The body, in its own frame (pivot at the origin, x along the link), is the rectangle
``R = [0, length] x [-half_width, half_width]`` grown by ``inflation``:
``K = R (+) disk(inflation)`` (Minkowski sum). At body angle ``phi`` it collides with a fixed
segment ``AB`` (a point when A == B) when ``AB`` meets ``K`` turned by ``phi``.

- Forearm: pivot = elbow, length = l2, half_width = w2/2, inflation = obstacle radius +
  clearance. The elbow semicircle (radius w2/2) is a disk about the pivot, so it only matters when
  the obstacle comes within w2/2 + inflation of the elbow, and then every angle collides.
- Upper arm: pivot = shoulder, length = l1, half_width = 0 (the stadium is the segment grown by
  w1/2), inflation = w1/2 + obstacle radius + clearance.

Derivation (ours; the OCR'd formulas are partly garbled, and the paper's eqs. 2-3 and 7-8 are the
special cases ``inflation = 0`` of the expressions below):

1. A point Q at distance d from the pivot and polar angle beta collides at body angle phi
   exactly when ``psi = beta - phi`` lies in ``Psi(d) = {psi : d (cos psi, sin psi) in K}``.
   K is convex, symmetric about its x axis, and its radial function is unimodal on [0, pi/2]
   (rising along the end edge, peaking towards the corner, falling along the side edge), so for
   d > half_width + inflation: ``Psi(d) = [psi_a, psi_b] U [-psi_b, -psi_a]`` with
   ``psi_a = 0`` while d <= length + inflation (one arc, the paper's "first case"; eqs. 2-3 are
   ``psi_b = asin(w2 / 2d)``), and two arcs beside the corners beyond that, up to
   ``r_max = |corner| + inflation``.
   ``psi_b`` leaves K through the side edge (``asin(H/d)``, H = half_width + inflation) or the
   rounded corner; ``psi_a`` enters through the end edge (``acos(m/d)``, m = length +
   inflation) or the rounded corner. At the corner both come from the intersection of the
   circle of radius d with the corner circle (law of cosines).
2. A segment: as Q runs along AB, each of the two arcs moves continuously, so the union of all
   upper arcs is one interval ``[min(beta - psi_b), max(beta - psi_a)]`` and the lower arcs give
   ``[min(beta + psi_a), max(beta + psi_b)]``. The extremes lie at the ends of the part of AB
   inside ``r_max`` (the segment's end points: the paper's feature points P1, P2, eqs. 12-13,
   20) or where a rounded corner is tangent to the line AB (the paper's eqs. 7-8, 19:
   ``acos(d_rol / sqrt(l2^2 + w2^2/4))``): on the side edges and the end edge the arc ends are
   monotone along the line (their derivative vanishes only if the line is parallel to that edge
   at the same distance). So the extremes are taken over at most four points of AB, in closed
   form; no sampling. The paper's four cases against the circle O_max and its rotation by
   theta_OH (Fig. 10) are covered at once because we work with the foot of the perpendicular
   from the pivot onto the line AB (the paper's point H) for any orientation.

Where the OCR'd paper is wrong (each checked against the independent oracle in tests/):
eqs. 2-3 give one arc, but for l2 < d <= sqrt(l2^2 + w2^2/4) only the far corners reach the
point and the blocked set is two arcs; eq. 8 has the wrong sign on its arctan term (the blocked
range is symmetric about the point's direction); eq. 16 must use w1, not w2; eq. 17 holds only
for d >= sqrt(l1^2 + w1^2/4) (between l1 and that, the flat side touches first); eq. 18 needs
asin, not acos. The formulas here do not use those equations; they are derived as above.

Isolated tangent contacts (measure zero) are not reported. All arrays broadcast together.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class SweptArcs(NamedTuple):
    """Colliding body angles for each (pivot, segment) pair; arrays of one common shape (...).

    Attributes:
        full: True where every angle collides (the segment is within half_width + inflation
            of the pivot).
        active: True where the collision set is the two arcs below (and not ``full``).
        upper_lo, upper_hi: The arc [upper_lo, upper_hi] of body angles [rad], not wrapped.
        lower_lo, lower_hi: The arc [lower_lo, lower_hi] [rad], not wrapped; it may overlap
            the upper arc. Both arcs lie within pi of the direction of the foot point.
    """

    full: np.ndarray
    active: np.ndarray
    upper_lo: np.ndarray
    upper_hi: np.ndarray
    lower_lo: np.ndarray
    lower_hi: np.ndarray


def swept_arcs(
    a: np.ndarray,
    b: np.ndarray,
    length: np.ndarray | float,
    half_width: np.ndarray | float,
    inflation: np.ndarray | float,
) -> SweptArcs:
    """Body angles at which a rotating rounded rectangle touches a segment.

    Args:
        a: (..., 2) first segment end point relative to the pivot [m].
        b: (..., 2) second end point relative to the pivot [m] (equal to ``a`` for a point).
        length: (...) or scalar body length along its x axis from the pivot [m], > 0.
        half_width: (...) or scalar body half-width [m], >= 0.
        inflation: (...) or scalar growth of the body [m], >= 0 (obstacle radius + margins).

    Returns:
        SweptArcs with arrays of shape (...).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    length = np.asarray(length, dtype=float)
    h = np.asarray(half_width, dtype=float)
    rho = np.asarray(inflation, dtype=float)
    shape = np.broadcast_shapes(
        a.shape[:-1], b.shape[:-1], rho.shape, length.shape, h.shape
    )
    full = np.zeros(shape, dtype=bool)
    active = np.zeros(shape, dtype=bool)
    out = [np.full(shape, np.nan) for _ in range(4)]
    # Broad phase, before any per-pair work: a pair can touch only if some point of AB lies
    # within r_max = |far corner| + inflation of the pivot, and every point of AB is within
    # half its length of its midpoint. The cut is loose (1e-9 m) so round-off never drops a
    # pair; the exact tests below decide. Most pairs of a grid are far, so they stop here.
    mx = 0.5 * (a[..., 0] + b[..., 0])
    my = 0.5 * (a[..., 1] + b[..., 1])
    half_seg = 0.5 * np.hypot(b[..., 0] - a[..., 0], b[..., 1] - a[..., 1])
    r_max_all = np.hypot(length, h) + rho
    near = np.nonzero(
        np.broadcast_to(np.hypot(mx, my) - half_seg <= r_max_all + 1e-9, shape)
    )
    if near[0].size == 0:
        return SweptArcs(full, active, *out)

    def pick(x: np.ndarray, k: int | None = None) -> np.ndarray:
        """x (or its component k) at the near pairs, as a contiguous 1-D array."""
        x = x if k is None else x[..., k]
        return x if x.ndim == 0 else np.broadcast_to(x, shape)[near]

    ax, ay, bx, by = pick(a, 0), pick(a, 1), pick(b, 0), pick(b, 1)
    length, h, rho = pick(length), pick(h), pick(rho)

    # Line frame: unit direction t and normal n = (t_y, -t_x) pointing from the pivot to the
    # line, so a point of the line is p n + s t, at polar angle nu + atan2(s, p).
    dx, dy = bx - ax, by - ay
    seg = np.hypot(dx, dy)
    point = seg < 1e-12
    # A point (or a vanishing segment): t is perpendicular to pivot -> point, so p = |A|, s = 0.
    ra = np.hypot(ax, ay)
    ra_safe = np.where(ra > 0, ra, 1.0)
    seg_safe = np.where(point, 1.0, seg)
    tx = np.where(point, np.where(ra > 0, -ay / ra_safe, 1.0), dx / seg_safe)
    ty = np.where(point, np.where(ra > 0, ax / ra_safe, 0.0), dy / seg_safe)
    p_signed = ax * ty - ay * tx
    sign = np.where(p_signed < 0, -1.0, 1.0)
    tx *= sign
    ty *= sign
    p = np.abs(p_signed)
    sa = ax * tx + ay * ty
    sb = bx * tx + by * ty
    s_lo = np.minimum(sa, sb)
    s_hi = np.maximum(sa, sb)

    r_c = np.hypot(length, h)  # pivot -> far corner
    s_near = np.minimum(np.maximum(0.0, s_lo), s_hi)
    full_near = np.hypot(p, s_near) <= h + rho
    r_max = r_c + rho
    reach_s = np.sqrt(np.maximum(r_max * r_max - p * p, 0.0))
    s0 = np.maximum(s_lo, -reach_s)
    s1 = np.minimum(s_hi, reach_s)
    active_near = (~full_near) & (p <= r_max) & (s0 <= s1)
    full[near] = full_near
    active[near] = active_near

    sel = np.nonzero(active_near)[0]
    if sel.size == 0:
        return SweptArcs(full, active, *out)
    # Only the pairs that can touch pay for the trigonometry below. Arrays are laid out
    # candidates-first, (4, K), so the reductions run over contiguous rows.
    p, s0, s1 = p[sel], s0[sel], s1[sel]
    rho = rho[sel] if rho.ndim else rho
    length = length[sel] if length.ndim else length
    h = h[sel] if h.ndim else h
    r_c = r_c[sel] if r_c.ndim else r_c
    nu = np.arctan2(-tx[sel], ty[sel])  # angle of n
    gamma_c = np.arctan2(h, length)
    big_h = h + rho  # side edge offset
    m = length + rho  # end edge offset
    d_side = np.hypot(length, big_h)  # exit moves from the side edge to the corner
    d_end = np.hypot(m, h)  # entry moves from the end edge to the corner

    # Candidate points along the line: both ends of the part within r_max, and the two points
    # where a rounded corner (r_c from the pivot, rho from the line) is tangent to the line.
    tangent = np.sqrt(np.maximum(r_c * r_c - (p - rho) ** 2, 0.0))
    cand = np.minimum(np.maximum(np.stack([s0, s1, tangent, -tangent]), s0), s1)
    d2 = p * p + cand * cand
    d = np.maximum(np.sqrt(d2), 1e-300)

    # Corner circle (centre at angle gamma_c, distance r_c; radius rho) met by the circle of
    # radius d: the intersections are at gamma_c +- delta (law of cosines).
    cos_delta = (d2 + (r_c * r_c - rho * rho)) / (2.0 * r_c * d)
    delta = np.arccos(np.minimum(np.maximum(cos_delta, -1.0), 1.0))
    psi_b = np.where(d <= d_side, np.arcsin(np.minimum(big_h / d, 1.0)), gamma_c + delta)
    psi_a = np.where(
        d <= m, 0.0, np.where(d <= d_end, np.arccos(np.minimum(m / d, 1.0)), gamma_c - delta)
    )
    beta = nu + np.arctan2(cand, p)
    idx = tuple(axis[sel] for axis in near)
    for k, values in enumerate(
        (
            np.min(beta - psi_b, axis=0),
            np.max(beta - psi_a, axis=0),
            np.min(beta + psi_a, axis=0),
            np.max(beta + psi_b, axis=0),
        )
    ):
        out[k][idx] = values
    return SweptArcs(full, active, *out)
