"""``grid.fast_distance`` (Gauss–Seidel raster sweeps) against ``bfs_distance`` (Jacobi
Bellman–Ford, the reference), against an independent heapq Dijkstra, and on hand-computed
grids: same 8-connected graph (diagonals only when both side cells are free), same costs
(1 and sqrt 2), float32, ``inf`` where unreachable.

Grids are small (<= 40 x 40) and shapes are fixed per test so each jitted function compiles once.
"""
from __future__ import annotations

import functools
import heapq
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from jaxnav.grid import (jacobi_step, _row_relax_loop, _row_relax_unrolled, bfs_distance,
                                            fast_distance)

SQ2 = math.sqrt(2.0)


@functools.lru_cache(maxsize=None)
def _fast(max_rounds: int = 64, batched: bool = False):
    f = functools.partial(fast_distance, max_rounds=max_rounds)
    return jax.jit(jax.vmap(f) if batched else f)


@functools.lru_cache(maxsize=None)
def _bfs(h: int, w: int, batched: bool = False):
    f = functools.partial(bfs_distance, max_iters=h * w)
    return jax.jit(jax.vmap(f) if batched else f)


def fast(free, goal, max_rounds=64):
    return np.asarray(_fast(max_rounds)(jnp.asarray(free), jnp.asarray(goal, jnp.int32)))


def bfs(free, goal):
    free = np.asarray(free)
    return np.asarray(_bfs(*free.shape)(jnp.asarray(free), jnp.asarray(goal, jnp.int32)))


def assert_same(a, b, atol=1e-3):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == np.float32 and a.shape == b.shape
    np.testing.assert_array_equal(np.isinf(a), np.isinf(b))
    fin = np.isfinite(b)
    np.testing.assert_allclose(a[fin], b[fin], rtol=0, atol=atol)


def dijkstra(free, goal):
    """Independent reference: heapq Dijkstra on the 8-connected grid, no corner cutting."""
    free = np.asarray(free, bool)
    h, w = free.shape
    dist = np.full((h, w), np.inf)
    gy, gx = goal
    if not free[gy, gx]:
        return dist
    dist[gy, gx] = 0.0
    heap = [(0.0, gy, gx)]
    while heap:
        d, y, x = heapq.heappop(heap)
        if d > dist[y, x]:
            continue
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                ny, nx = y + dy, x + dx
                if (dy, dx) == (0, 0) or not (0 <= ny < h and 0 <= nx < w) or not free[ny, nx]:
                    continue
                if dy and dx and not (free[y + dy, x] and free[y, x + dx]):
                    continue  # corner cutting
                nd = d + (SQ2 if dy and dx else 1.0)
                if nd < dist[ny, nx]:
                    dist[ny, nx] = nd
                    heapq.heappush(heap, (nd, ny, nx))
    return dist


def random_grid(rng, h, w, density):
    return rng.random((h, w)) >= density


def spiral_maze(n=39):
    """Concentric square walls (Chebyshev radius 2, 4, ... around the centre), each with one gap,
    gaps alternating top / bottom: from outside to the centre the path winds half way round every
    ring, reversing its vertical direction at each one."""
    c = n // 2
    yy, xx = np.mgrid[:n, :n]
    r = np.maximum(abs(yy - c), abs(xx - c))
    free = ~((r % 2 == 0) & (r > 0) & (r < c))
    for k, rad in enumerate(range(2, c, 2)):
        free[c - rad if k % 2 == 0 else c + rad, c] = True
    return free, (c, c)


def wall_grid():
    """5 x 5, wall in column 2 over rows 0..3: the only way across is the gap at (4, 2)."""
    free = np.ones((5, 5), bool)
    free[0:4, 2] = False
    return free


# ---------------------------------------------------------------------------------------------
# Hand-computed
# ---------------------------------------------------------------------------------------------
def test_empty_3x3_from_corner():
    d = fast(np.ones((3, 3), bool), (0, 0))
    expect = np.array([[0, 1, 2],
                       [1, SQ2, 1 + SQ2],
                       [2, 1 + SQ2, 2 * SQ2]], np.float32)
    np.testing.assert_allclose(d, expect, atol=1e-6)


def test_no_corner_cutting():
    free = np.array([[1, 0], [0, 1]], bool)            # diagonal pair, both side cells blocked
    d = fast(free, (0, 0))
    assert d[0, 0] == 0 and np.isinf(d[1, 1]) and np.isinf(d[0, 1]) and np.isinf(d[1, 0])
    free = np.array([[1, 0], [1, 1]], bool)            # one side cell blocked: no diagonal either
    d = fast(free, (0, 0))
    np.testing.assert_allclose(d, [[0, np.inf], [1, 2]])


def test_wall_detour():
    # (0,0) -> (4,1): one diagonal + 3 straight; -> (4,2) -> (4,3) straight (the diagonals through
    # the gap would cut the wall's corner (3,2)); (4,3) -> (3,4) diagonal; 3 straight to (0,4).
    d = fast(wall_grid(), (0, 0))
    assert np.isinf(d[0:4, 2]).all()
    np.testing.assert_allclose(d[4, 1], 3 + SQ2, atol=1e-5)
    np.testing.assert_allclose(d[4, 2], 4 + SQ2, atol=1e-5)
    np.testing.assert_allclose(d[0, 4], 8 + 2 * SQ2, atol=1e-5)


def test_unreachable_and_blocked_goal():
    rng = np.random.default_rng(3)
    free = random_grid(rng, 20, 20, 0.15)
    free[:, 10] = False                                   # a full wall: the right half is cut off
    free[5, 3] = True
    d = fast(free, (5, 3))
    assert np.isinf(d[:, 10:]).all()
    assert np.isinf(d[~free]).all()
    assert_same(d, bfs(free, (5, 3)))
    free[5, 3] = False                                    # goal on an obstacle: nothing reachable
    assert np.isinf(fast(free, (5, 3))).all()


def test_degenerate_shapes():
    for free, goal in [(np.ones((1, 1), bool), (0, 0)),
                       (np.array([[1, 1, 0, 1, 1, 1, 1]], bool), (0, 4)),
                       (np.array([[1], [1], [0], [1], [1]], bool), (4, 0))]:
        assert_same(fast(free, goal), bfs(free, goal))
        assert_same(fast(free, goal), dijkstra(free, goal))


# ---------------------------------------------------------------------------------------------
# Against the references
# ---------------------------------------------------------------------------------------------
def test_matches_dijkstra():
    rng = np.random.default_rng(7)
    free = random_grid(rng, 12, 15, 0.3)
    free[6, 7] = True
    for grid, goal in [(free, (6, 7)), (wall_grid(), (0, 0))]:
        d = fast(grid, goal)
        ref = dijkstra(grid, goal)
        assert_same(d, ref.astype(np.float32), atol=1e-4)


def test_random_grids_match_bfs_vmapped():
    rng = np.random.default_rng(0)
    n, h, w = 16, 40, 40
    dens = rng.uniform(0.0, 0.4, n)
    free = np.stack([random_grid(rng, h, w, p) for p in dens])
    goal = np.stack([rng.integers(0, h, n), rng.integers(0, w, n)], 1).astype(np.int32)
    free[np.arange(n), goal[:, 0], goal[:, 1]] = True
    d = np.asarray(_fast(64, True)(jnp.asarray(free), jnp.asarray(goal)))
    ref = np.asarray(_bfs(h, w, True)(jnp.asarray(free), jnp.asarray(goal)))
    assert_same(d, ref)
    # the unbatched path gives the same as the batched (batch-last) one
    for i in (0, 5):
        assert_same(fast(free[i], goal[i]), d[i], atol=0)
    # and the result is a fixpoint of one Bellman–Ford step
    dt = jnp.transpose(jnp.asarray(d), (1, 2, 0))
    ft = jnp.transpose(jnp.asarray(free), (1, 2, 0))
    assert not bool(jnp.any(jacobi_step(dt, ft) < dt))


def test_spiral_maze():
    free, goal = spiral_maze()
    ref = bfs(free, goal)
    assert np.isfinite(ref[0, 0]) and ref[0, 0] > 150      # a long winding path
    assert_same(fast(free, goal), ref)
    assert_same(fast(free, goal), dijkstra(free, goal).astype(np.float32), atol=1e-3)
    # too few rounds for the maze: the Jacobi fallback must still finish it exactly
    for rounds in (0, 1, 3):
        assert_same(fast(free, goal, max_rounds=rounds), ref)


def test_spiral_in_a_batch_with_fallback():
    free, goal = spiral_maze()
    rng = np.random.default_rng(1)
    easy = random_grid(rng, *free.shape, 0.1)
    easy[0, 0] = True
    frees = jnp.asarray(np.stack([easy, free, ~np.zeros_like(free)]))
    goals = jnp.asarray(np.array([(0, 0), goal, (20, 3)], np.int32))
    ref = np.asarray(_bfs(*free.shape, True)(frees, goals))
    assert_same(np.asarray(_fast(64, True)(frees, goals)), ref)
    assert_same(np.asarray(_fast(2, True)(frees, goals)), ref)


def test_nested_vmap_and_unbatched_goal():
    rng = np.random.default_rng(5)
    free = np.stack([random_grid(rng, 16, 16, p) for p in (0.0, 0.1, 0.2, 0.3)])
    free[:, 8, 8] = True
    goal = jnp.array([8, 8], jnp.int32)
    ref = np.stack([bfs(f, (8, 8)) for f in free])
    one_goal = jax.jit(jax.vmap(lambda f: fast_distance(f, goal)))(jnp.asarray(free))
    assert_same(np.asarray(one_goal), ref)
    nested = jax.jit(jax.vmap(jax.vmap(fast_distance)))(
        jnp.asarray(free).reshape(2, 2, 16, 16), jnp.broadcast_to(goal, (2, 2, 2)))
    assert_same(np.asarray(nested).reshape(4, 16, 16), ref)


@given(density=st.floats(0.0, 0.4), seed=st.integers(0, 2**31 - 1),
       gy=st.integers(0, 23), gx=st.integers(0, 23))
def test_hypothesis_matches_bfs(density, seed, gy, gx):
    free = random_grid(np.random.default_rng(seed), 24, 24, density)
    assert_same(fast(free, (gy, gx)), bfs(free, (gy, gx)))


@pytest.mark.parametrize("density", [0.0, 0.25])
def test_matches_bfs_rectangular(density):
    rng = np.random.default_rng(11)
    free = random_grid(rng, 17, 40, density)
    free[16, 0] = True
    assert_same(fast(free, (16, 0)), bfs(free, (16, 0)))
    assert_same(fast(free.T, (0, 16)), bfs(free.T, (0, 16)))


def test_row_relax_variants_agree():
    """The CPU (loop) and accelerator (unrolled) in-row transforms are the same function; both
    equal the brute-force min over each free run of v[y] + |x - y|."""
    rng = np.random.default_rng(2)
    w, b = 37, 9
    f = rng.random((w, b)) > 0.3
    v = np.where(f & (rng.random((w, b)) < 0.3), rng.random((w, b)) * 50, np.inf).astype(np.float32)
    loop = np.asarray(jax.jit(_row_relax_loop)(jnp.asarray(v), jnp.asarray(f)))
    unrolled = np.asarray(jax.jit(_row_relax_unrolled)(jnp.asarray(v), jnp.asarray(f)))
    np.testing.assert_array_equal(loop, unrolled)
    seg = np.cumsum(~f, axis=0)
    x = np.arange(w)
    for j in range(b):
        same = (seg[:, None, j] == seg[None, :, j]) & f[:, None, j] & f[None, :, j]
        brute = np.where(same, v[None, :, j] + np.abs(x[:, None] - x[None, :]), np.inf).min(axis=1)
        np.testing.assert_allclose(loop[:, j], np.where(f[:, j], brute, np.inf), atol=1e-4)


def test_many_maps_chunked():
    """More maps than one CPU chunk (``_CPU_CHUNK``): chunks + padding give the same per-map result."""
    rng = np.random.default_rng(4)
    n, h, w = 70, 10, 12
    free = rng.random((n, h, w)) >= rng.uniform(0.0, 0.4, (n, 1, 1))
    goal = np.stack([rng.integers(0, h, n), rng.integers(0, w, n)], 1).astype(np.int32)
    d = np.asarray(_fast(64, True)(jnp.asarray(free), jnp.asarray(goal)))
    ref = np.asarray(_bfs(h, w, True)(jnp.asarray(free), jnp.asarray(goal)))
    assert_same(d, ref)
