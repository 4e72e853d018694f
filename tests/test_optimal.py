"""The exact optimum L* (``jaxnav.optimal``) against an independent NumPy reference (a visibility
graph over every polygon vertex, separating-axis segment tests in float64, heapq Dijkstra), a
hand-worked map and its bounds (straight line, the 8-connected L8, lower <= upper). That no path
the oracle drives is shorter is tested with its rollouts in tests/test_dp.py."""
from __future__ import annotations

import heapq
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import evaluation, grid, optimal
from jaxnav.types import Map, pad_boxes


# -- the NumPy reference ------------------------------------------------------------------------
def ref_polygons(boxes, valid, rho, model):
    polys = []
    for k in range(boxes.shape[1]):
        if not valid[k]:
            continue
        x0, y0, x1, y1 = boxes[:, k].astype(np.float64)
        if model == "upper":
            pts = [(x0 - rho, y0 - rho), (x1 + rho, y0 - rho), (x1 + rho, y1 + rho), (x0 - rho, y1 + rho)]
        else:
            pts = [(x0 - rho, y0), (x0, y0 - rho), (x1, y0 - rho), (x1 + rho, y0), (x1 + rho, y1), (x1, y1 + rho),
                   (x0, y1 + rho), (x0 - rho, y1)]
        polys.append(np.array(pts))
    return polys


def sat_blocks(a, b, poly, tol=1e-9):
    """True iff segment a-b meets the open convex polygon: on every axis (the polygon's edge normals
    and the segment's normal) the segment's projection meets the open projection of the polygon."""
    axes = [np.array([-(q - p)[1], (q - p)[0]]) for p, q in zip(poly, np.roll(poly, -1, axis=0))]
    d = b - a
    if np.hypot(*d) > 0:
        axes.append(np.array([-d[1], d[0]]))
    for ax in axes:
        ax = ax / np.hypot(*ax)
        pp = poly @ ax
        sp = np.array([a @ ax, b @ ax])
        if sp.max() <= pp.min() + tol or sp.min() >= pp.max() - tol:  # the segment misses the open interval
            return False
    return True


def ref_length(m, rho, d_win, size, model):
    boxes, valid = np.asarray(m.boxes, np.float64), np.asarray(m.box_valid)
    polys = ref_polygons(boxes, valid, rho, model)
    start, goal = np.asarray(m.start, np.float64), np.asarray(m.goal, np.float64)
    nodes = [start] + [v for poly in polys for v in poly
                       if np.all(v >= rho - 1e-9) and np.all(v <= size - rho + 1e-9)]
    free = lambda a, b: not any(sat_blocks(a, b, poly) for poly in polys)
    n = len(nodes)
    dist = [math.inf] * n
    dist[0] = 0.0
    heap = [(0.0, 0)]
    best = math.inf
    while heap:
        du, u = heapq.heappop(heap)
        if du > dist[u]:
            continue
        g = np.hypot(*(goal - nodes[u]))
        end = nodes[u] + (goal - nodes[u]) * (max(g - d_win, 0.0) / max(g, 1e-12))
        if free(nodes[u], end):
            best = min(best, du + max(g - d_win, 0.0))
        for v in range(n):
            if v != u and free(nodes[u], nodes[v]):
                nd = du + np.hypot(*(nodes[v] - nodes[u]))
                if nd < dist[v] - 1e-12:
                    dist[v] = nd
                    heapq.heappush(heap, (nd, v))
    return best


@pytest.fixture(scope="module")
def small_maps():
    env, params = jaxnav.make("small")
    st = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(evaluation.heldout_keys(5, 12), params)[1]
    return env, params, st


@pytest.mark.parametrize("model", optimal.MODELS)
def test_equals_brute_force_reference(small_maps, model):
    env, params, st = small_maps
    got = optimal.lengths(st.map, params, model)
    rho = params.robot_radius + params.d_col
    size = np.asarray(st.map.size(params.resolution), np.float64)
    for i in range(got.shape[0]):
        m = jax.tree.map(lambda x: x[i], st.map)
        ref = ref_length(m, rho, params.d_win, size, model)
        np.testing.assert_allclose(got[i], ref, rtol=1e-4, atol=1e-3, err_msg=f"map {i} ({model})")


def hand_map(width=20, height=10):
    grid_ = np.zeros((height, width), np.int8)
    grid_[0:6, 8:12] = 1  # one wall from the bottom edge: x in [8, 12], y in [0, 6]
    boxes = jnp.array([[8.0], [0.0], [12.0], [6.0]], jnp.float32)
    m = Map(grid=jnp.asarray(grid_), boxes=boxes, box_label=jnp.ones((1,), jnp.int8), box_valid=jnp.ones((1,), bool),
            start=jnp.array([2.0, 2.0], jnp.float32), goal=jnp.array([18.0, 2.0], jnp.float32))
    return pad_boxes(m)


def test_hand_worked_wall():
    """Over the wall's two top corners: upper = |s - c1| + (4 + 2ρ) + |c2 - g| - d_win with the
    square corners c1 = (8 - ρ, 6 + ρ), c2 = (12 + ρ, 6 + ρ); the lower bound (chamfered corners)
    is shorter by less than 2 × (2 - √2)ρ and matches the reference."""
    params = jaxnav.EnvParams()
    rho, d_win = params.robot_radius + params.d_col, params.d_win
    m = jax.tree.map(lambda x: x[None], hand_map())
    up = optimal.lengths(m, params, "upper")[0]
    c1, c2, s, g = np.array([8 - rho, 6 + rho]), np.array([12 + rho, 6 + rho]), np.array([2.0, 2.0]), np.array([18.0, 2.0])
    want_up = np.hypot(*(c1 - s)) + (4 + 2 * rho) + np.hypot(*(g - c2)) - d_win
    np.testing.assert_allclose(up, want_up, rtol=1e-5)
    lo = optimal.lengths(m, params, "lower")[0]
    assert up - 2 * (2 - math.sqrt(2)) * rho < lo < up
    np.testing.assert_allclose(lo, ref_length(jax.tree.map(lambda x: x[0], m), rho, d_win, np.array([20.0, 10.0]),
                                              "lower"), rtol=1e-5)


def test_bounds_on_held_out_maps(small_maps):
    env, params, st = small_maps
    lo = optimal.lengths(st.map, params, "lower")
    up = optimal.lengths(st.map, params, "upper")
    l8 = np.asarray(jax.vmap(lambda m: grid.shortest_path_length(m, params.resolution, params.robot_radius))(st.map))
    straight = np.linalg.norm(np.asarray(st.map.goal - st.map.start), axis=-1) - params.d_win
    assert np.all(lo <= up + 1e-4)
    assert np.all(lo >= straight - 1e-4)
    # L8 runs between cell centres from the start's cell to the goal's: at most half a diagonal off.
    assert np.all(up <= l8 + math.sqrt(2) / 2 * params.resolution)


def test_cache_round_trip(small_maps, tmp_path):
    env, params, st = small_maps
    a = optimal.cached_lengths(st.map, params, cache_dir=tmp_path)
    (f,) = list(tmp_path.glob("*.npy"))
    np.testing.assert_array_equal(np.load(f), a)
    np.save(f, a + 1.0)  # the second call reads the file, not a recomputation
    np.testing.assert_array_equal(optimal.cached_lengths(st.map, params, cache_dir=tmp_path), a + 1.0)
    f.write_bytes(b"corrupt")
    np.testing.assert_array_equal(optimal.cached_lengths(st.map, params, cache_dir=tmp_path), a)
    with pytest.raises(ValueError, match="model='exact': allowed values are 'lower', 'upper'"):
        optimal.lengths(st.map, params, "exact")


def test_path_polyline_has_the_optimal_length(small_maps):
    env, params, st = small_maps
    lo = optimal.lengths(st.map, params, "lower")
    for i in range(3):
        p = optimal.path(jax.tree.map(lambda x: x[i], st.map), params)
        assert np.allclose(p[0], np.asarray(st.map.start[i]))
        assert abs(np.linalg.norm(p[-1] - np.asarray(st.map.goal[i])) - params.d_win) < 1e-3
        np.testing.assert_allclose(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=-1)), lo[i], rtol=1e-5)
