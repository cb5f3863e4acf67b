"""Tests for shortcut.py: shortcuts keep the ends and only jumps their tests accepted."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.shortcut import greedy_shortcut, relax


def _staircase(n: int) -> np.ndarray:
    """(n, 2) a staircase of unit steps (a grid path)."""
    k = np.arange(n)
    return np.stack([(k + 1) // 2, k // 2], axis=1).astype(float)


def _blocked_by_wall(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """A test that refuses every segment crossing the line x = 3.5 above y = 1 (for the hand
    example below): True where the segment is allowed."""
    x0, x1, y0, y1 = q0[:, 0], q1[:, 0], q0[:, 1], q1[:, 1]
    crosses = (np.minimum(x0, x1) < 3.5) & (np.maximum(x0, x1) > 3.5)
    t = np.where(crosses, (3.5 - x0) / np.where(x1 != x0, x1 - x0, 1.0), 0.0)
    return ~(crosses & (y0 + t * (y1 - y0) > 1.0))


def test_everything_free_gives_the_direct_segment() -> None:
    path = _staircase(30)

    def always(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        return np.ones(len(q0), dtype=bool)

    out = greedy_shortcut(path, always, always)
    assert out.tolist() == [path[0].tolist(), path[-1].tolist()]


def test_nothing_free_keeps_the_grid_path() -> None:
    path = _staircase(12)

    def never(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        return np.zeros(len(q0), dtype=bool)

    assert np.array_equal(greedy_shortcut(path, never, never), path)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(3, 80), seed=st.integers(0, 2**31))
def test_kept_jumps_are_accepted_by_a_test(n: int, seed: int) -> None:
    """Random acceptance (a fixed random answer per pair of indices): every kept jump is a
    consecutive step or was accepted by the cheap or the exact test."""
    rng = np.random.default_rng(seed)
    path = np.cumsum(rng.uniform(0.1, 1.0, (n, 2)), axis=0)
    table = rng.random((n, n)) < 0.3
    index = {tuple(p): k for k, p in enumerate(path)}

    def lookup(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        return np.array([table[index[tuple(a)], index[tuple(b)]] for a, b in zip(q0, q1,
                                                                                strict=True)])

    out = greedy_shortcut(path, lookup, lookup)
    kept = [index[tuple(p)] for p in out]
    assert kept[0] == 0 and kept[-1] == n - 1 and kept == sorted(set(kept))
    for a, b in itertools.pairwise(kept):
        assert b == a + 1 or table[a, b], (a, b)


def test_a_wall_is_walked_round_and_the_path_shortens() -> None:
    path = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [5, 0], [6, 1], [7, 2], [8, 3.0]])
    out = greedy_shortcut(path, _blocked_by_wall, _blocked_by_wall)
    assert _blocked_by_wall(out[:-1], out[1:]).all()
    tight = relax(out, _blocked_by_wall)
    assert np.array_equal(tight[0], path[0]) and np.array_equal(tight[-1], path[-1])
    assert _blocked_by_wall(tight[:-1], tight[1:]).all()
    length = np.sum(np.hypot(*np.diff(tight, axis=0).T))
    assert length <= np.sum(np.hypot(*np.diff(out, axis=0).T)) + 1e-12
