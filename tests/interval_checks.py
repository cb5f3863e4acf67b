"""Helpers that compare C-space interval arrays [rad] against the workspace oracle."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from oracle import Obstacle, forearm_margin, upper_arm_margin
from scipy.optimize import minimize_scalar

from planner.arm import PlanarArm

PI = math.pi
AMBIGUOUS_M = 1e-7  # |margin| below this [m]: tangent, either answer accepted
ENDPOINT_TOL_M = 1e-6  # an interval end point must have |margin| below this [m]
ENDPOINT_STEP = 1e-6  # probe offset either side of each end point [rad]
PI_TOL = 1e-9  # an end point this close to +-pi [rad] is the split, not a critical angle
SPURIOUS_GAP = 1e-12  # a gap narrower than this [rad] between two intervals is a merge defect
# [rad] reversal / gap size the oracle comparison repairs before checking (geometrically below
# AMBIGUOUS_M for any link length <= 0.5 m); exact form is enforced by the canonical tests.
TOLERANT_SLACK = 1e-7


def wrap(theta: float) -> float:
    """Angle [rad] mapped into [-pi, pi)."""
    return (theta + PI) % (2.0 * PI) - PI


def validate_intervals(iv: np.ndarray, slack: float = 0.0) -> None:
    """Shape (k, 2), finite, lo <= hi, inside [-pi, pi], sorted and pairwise disjoint.

    ``slack`` [rad] forgives ulp-level defects (reversed or touching by less than slack); the
    strict form (slack 0) is enforced by the canonical-form tests.
    """
    iv = np.asarray(iv, dtype=float)
    assert iv.ndim == 2 and iv.shape[1] == 2, f"bad shape {iv.shape}"
    assert np.all(np.isfinite(iv)), f"non-finite interval ends {iv.tolist()}"
    assert np.all(iv[:, 0] <= iv[:, 1] + slack), f"reversed interval {iv.tolist()}"
    lim = PI + slack
    assert np.all(iv >= -lim) and np.all(iv <= lim), f"outside [-pi, pi]: {iv.tolist()}"
    if len(iv) > 1:
        assert np.all(iv[1:, 0] > iv[:-1, 1] - slack), f"unsorted / overlapping: {iv.tolist()}"


def canonical_form_problems(iv: np.ndarray) -> list[str]:
    """Violations of the canonical form beyond validate_intervals [rad]:

    * two consecutive intervals separated by a gap narrower than SPURIOUS_GAP (a union that
      was not merged: the gap angles collide but are reported free);
    * an end point within PI_TOL of +-pi that is not exactly +-pi (a split end off by ulps);
    * an interval with hi < lo (a tangency point reversed by rounding).
    """
    iv = np.asarray(iv, dtype=float).reshape(-1, 2)
    problems: list[str] = [
        f"reversed interval {row.tolist()} (hi - lo = {row[1] - row[0]:.3e} rad)"
        for row in iv
        if row[1] < row[0]
    ]
    for k in range(len(iv) - 1):
        gap = iv[k + 1, 0] - iv[k, 1]
        if 0.0 <= gap < SPURIOUS_GAP:
            problems.append(
                f"spurious gap of {gap:.3e} rad between {iv[k].tolist()} and {iv[k + 1].tolist()}"
            )
    for end in iv.ravel():
        if 0.0 < abs(abs(end) - PI) <= PI_TOL:
            problems.append(f"end point {end!r} is {abs(end) - PI:+.3e} rad off +-pi")
    return problems


def tolerant_view(iv: np.ndarray) -> np.ndarray:
    """``iv`` with rounding-level defects repaired [rad].

    Reversed pieces become points, gaps below TOLERANT_SLACK are merged and ends near +-pi are
    snapped to +-pi, so the oracle comparison tests geometry, not last-bit formatting.
    """
    iv = np.asarray(iv, dtype=float).reshape(-1, 2).copy()
    rev = iv[:, 1] < iv[:, 0]
    iv[rev] = iv[rev].mean(axis=1, keepdims=True)
    iv[np.abs(iv - PI) <= PI_TOL] = PI
    iv[np.abs(iv + PI) <= PI_TOL] = -PI
    return merge([tuple(r) for r in iv], tol=TOLERANT_SLACK)


def contains(iv: np.ndarray, theta: float, tol: float = 0.0) -> bool:
    """True when theta [rad] lies in one of the closed intervals widened by tol [rad]."""
    if not len(iv):
        return False
    return bool(np.any((iv[:, 0] - tol <= theta) & (theta <= iv[:, 1] + tol)))


def probe_angles(iv: np.ndarray, n: int = 721) -> list[float]:
    """n uniform angles on [-pi, pi], every end point +- ENDPOINT_STEP (wrapped) and every
    interval mid point [rad]."""
    angles = list(np.linspace(-PI, PI, n))
    for lo, hi in np.asarray(iv, dtype=float).reshape(-1, 2):
        angles.append(0.5 * (lo + hi))
        for end in (lo, hi):
            for delta in (-ENDPOINT_STEP, ENDPOINT_STEP):
                x = float(end) + delta
                angles.append(x if -PI <= x <= PI else wrap(x))
    return angles


def refined_minima(
    margin: Callable[[float], float], grid: np.ndarray, values: np.ndarray
) -> list[float]:
    """Angles [rad] of the local minima of margin, refined between grid neighbours.

    Catches colliding arcs narrower than the grid spacing that the intervals might miss.
    """
    out: list[float] = []
    k = len(grid)
    for i in range(1, k - 1):
        if values[i] < values[i - 1] and values[i] <= values[i + 1] and values[i] < 0.05:
            res = minimize_scalar(
                margin,
                bounds=(grid[i - 1], grid[i + 1]),
                method="bounded",
                options={"xatol": 1e-10},
            )
            out.append(float(res.x))
    return out


def check_against_margin(
    iv: np.ndarray, margin: Callable[[float], float], what: str, n: int = 721
) -> None:
    """Membership in ``iv`` must equal ``margin(theta) <= 0`` away from tangency; ends critical.

    ``iv`` is validated, then compared through tolerant_view (ulp-level defects are reported by
    canonical_form_problems in dedicated tests). Collects every disagreement and fails once.
    """
    raw = np.asarray(iv, dtype=float)
    validate_intervals(raw, slack=TOLERANT_SLACK)
    iv = tolerant_view(raw)
    bad: list[str] = []
    grid = np.linspace(-PI, PI, n)
    grid_m = np.array([margin(float(t)) for t in grid])
    extra = probe_angles(iv, n)[n:]
    extra += refined_minima(margin, grid, grid_m)
    for theta, m in [*zip(grid, grid_m, strict=True), *((t, margin(t)) for t in extra)]:
        if abs(m) < AMBIGUOUS_M:
            continue
        inside = contains(iv, theta)
        if inside != (m <= 0.0):
            bad.append(f"theta={theta!r}: in_interval={inside} oracle_margin={m:.3e} m")
    for end in iv.ravel():
        if abs(abs(end) - PI) <= PI_TOL:
            continue
        m = margin(float(end))
        if abs(m) >= ENDPOINT_TOL_M:
            bad.append(f"end point {end!r}: oracle margin {m:.3e} m is not ~0 (not critical)")
    assert not bad, (
        f"{what}: {len(bad)} disagreements with the oracle; intervals={raw.tolist()}\n  "
        + "\n  ".join(bad[:8])
    )


def check_forearm(
    iv: np.ndarray,
    arm: PlanarArm,
    obstacles: Sequence[Obstacle],
    theta1: float,
    clearance: float,
    n: int = 721,
) -> None:
    """forearm_intervals(...) result vs the oracle's forearm margin over theta2."""
    check_against_margin(
        iv,
        lambda t2: forearm_margin(arm, obstacles, theta1, t2, clearance),
        f"forearm_intervals(arm={arm}, obstacles={list(obstacles)}, theta1={theta1!r}, "
        f"clearance={clearance!r})",
        n,
    )


def check_upper(
    iv: np.ndarray,
    arm: PlanarArm,
    obstacles: Sequence[Obstacle],
    clearance: float,
    n: int = 721,
) -> None:
    """upper_arm_intervals(...) result vs the oracle's upper-arm margin over theta1."""
    check_against_margin(
        iv,
        lambda t1: upper_arm_margin(arm, obstacles, t1, clearance),
        f"upper_arm_intervals(arm={arm}, obstacles={list(obstacles)}, clearance={clearance!r})",
        n,
    )


def drop_points(iv: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """The intervals without (near) zero-length ones (isolated tangencies) [rad]."""
    iv = np.asarray(iv, dtype=float).reshape(-1, 2)
    return iv[iv[:, 1] - iv[:, 0] > tol]


def shifted(iv: np.ndarray, alpha: float) -> np.ndarray:
    """The circular set ``iv`` rotated by alpha [rad], re-expressed in the split-at-pi form."""
    pieces: list[tuple[float, float]] = []
    for lo, hi in drop_points(iv):
        if hi - lo >= 2.0 * PI - 1e-12:
            return np.array([[-PI, PI]])
        a = wrap(lo + alpha)
        b = a + (hi - lo)
        if b > PI:
            pieces += [(a, PI), (-PI, b - 2.0 * PI)]
        else:
            pieces.append((a, b))
    return merge(pieces)


def merge(pieces: Sequence[tuple[float, float]], tol: float = 1e-9) -> np.ndarray:
    """Sorted union of closed intervals, joining ones closer than tol [rad]."""
    out: list[list[float]] = []
    for lo, hi in sorted(pieces):
        if out and lo <= out[-1][1] + tol:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return np.array(out, dtype=float).reshape(-1, 2)


def circle_sets_close(a: np.ndarray, b: np.ndarray, tol: float = 1e-7) -> bool:
    """True when two interval arrays describe the same subset of the circle (to tol) [rad]."""
    ma, mb = merge([tuple(r) for r in drop_points(a)]), merge([tuple(r) for r in drop_points(b)])
    return ma.shape == mb.shape and bool(np.allclose(ma, mb, atol=tol, rtol=0.0))
