"""On-device connectivity and shortest paths on occupancy grids (bounded loops only).

``connected`` is the check every generator runs: start and goal must be joined by cells a disc
robot fits through. It is conservative — obstacles are grown by the robot radius and the grid
may be coarsened (a coarse block is free only if all its cells are), so "connected" here
implies connected on the exact grid, and a rejected map is only ever a false alarm.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

_CROSS = ((0, 1), (0, -1), (1, 0), (-1, 0))


def inflate(occ: jax.Array, cells: int) -> jax.Array:
    """Grow occupied cells [H, W] bool by ``cells`` in every direction (square structuring element)."""
    if cells <= 0:
        return occ
    k = 2 * cells + 1
    grown = jax.lax.reduce_window(occ.astype(jnp.int8), jnp.int8(0), jax.lax.max, (k, k), (1, 1), "SAME")
    return grown > 0


def coarsen_free(free: jax.Array, f: int) -> jax.Array:
    """Coarse free mask: a f×f block is free only if every cell in it is free (cells past the edge count as blocked)."""
    if f == 1:
        return free
    h, w = free.shape
    hp, wp = -(-h // f) * f, -(-w // f) * f
    pad = jnp.zeros((hp, wp), bool).at[:h, :w].set(free)
    return pad.reshape(hp // f, f, wp // f, f).all(axis=(1, 3))


def _shift(a: jax.Array, dy: int, dx: int) -> jax.Array:
    """a shifted by (dy, dx) with zeros (False) shifted in."""
    h, w = a.shape
    out = jnp.zeros_like(a)
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    return out.at[yd, xd].set(a[ys, xs])


def flood_fill(free: jax.Array, seed: jax.Array, max_iters: int, unroll: int = 8) -> jax.Array:
    """Cells [H, W] reachable from ``seed`` through ``free`` by 4-connected moves.

    A ``while_loop`` that stops when nothing changes or after ``max_iters`` dilations (bounded).
    """
    def body(carry):
        reach, _, it = carry
        new = reach
        for _ in range(unroll):
            grown = new
            for dy, dx in _CROSS:
                grown = grown | _shift(new, dy, dx)
            new = grown & free
        return new, jnp.any(new != reach), it + unroll

    def cond(carry):
        _, changed, it = carry
        return changed & (it < max_iters)

    reach0 = seed & free
    reach, _, _ = jax.lax.while_loop(cond, body, (reach0, jnp.bool_(True), jnp.int32(0)))
    return reach


def pack_bits(mask: jax.Array) -> jax.Array:
    """Bool [H, W] -> uint32 [H, ceil(W/32)], column 32k+b in bit b of word k."""
    h, w = mask.shape
    nw = -(-w // 32)
    pad = jnp.zeros((h, nw * 32), jnp.uint32).at[:, :w].set(mask.astype(jnp.uint32))
    return jnp.sum(pad.reshape(h, nw, 32) << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)


def flood_fill_bits(free: jax.Array, seed: jax.Array, max_iters: int, unroll: int = 8) -> jax.Array:
    """``flood_fill`` on bit-packed rows (32 cells per uint32 op): the generators' fast path.

    Args: free, seed as packed uint32 [H, NW]. Returns the packed reachable set.
    """
    zero_col = jnp.zeros_like(free[:, :1])
    zero_row = jnp.zeros_like(free[:1, :])

    def dilate(x):
        left = (x << 1) | jnp.concatenate([zero_col, x[:, :-1] >> 31], axis=1)
        right = (x >> 1) | jnp.concatenate([x[:, 1:] << 31, zero_col], axis=1)
        up = jnp.concatenate([x[1:], zero_row], axis=0)
        down = jnp.concatenate([zero_row, x[:-1]], axis=0)
        return (x | left | right | up | down) & free

    def body(carry):
        reach, _, it = carry
        new = reach
        for _ in range(unroll):
            new = dilate(new)
        return new, jnp.any(new != reach), it + unroll

    reach, _, _ = jax.lax.while_loop(lambda c: c[1] & (c[2] < max_iters), body,
                                     (seed & free, jnp.bool_(True), jnp.int32(0)))
    return reach


def world_to_cell(p: jax.Array, resolution: float, f: int = 1) -> jax.Array:
    """(row, col) of the (coarse) cell holding point ``p`` = (x, y) metres."""
    return jnp.floor(p[::-1] / (resolution * f)).astype(jnp.int32)


def connected(grid: jax.Array, start: jax.Array, goal: jax.Array, resolution: float, robot_radius: float,
              coarsen: int = 1) -> jax.Array:
    """Whether a disc robot can go from ``start`` to ``goal`` (metres) on ``grid`` [H, W]."""
    cells = int(-(-robot_radius // resolution))
    free = coarsen_free(~inflate(grid != 0, cells), coarsen)
    h, w = free.shape
    s = world_to_cell(start, resolution, coarsen)
    g = world_to_cell(goal, resolution, coarsen)
    s = jnp.clip(s, 0, jnp.array([h - 1, w - 1]))
    g = jnp.clip(g, 0, jnp.array([h - 1, w - 1]))
    seed = pack_bits(jnp.zeros((h, w), bool).at[s[0], s[1]].set(True))
    reach = flood_fill_bits(pack_bits(free), seed, max_iters=h * w)
    goal_bit = (reach[g[0], g[1] // 32] >> (g[1] % 32).astype(jnp.uint32)) & 1
    return (goal_bit == 1) & free[s[0], s[1]]


def bfs_distance(free: jax.Array, goal_cell: jax.Array, max_iters: int, diagonal: bool = True) -> jax.Array:
    """Exact shortest-path cost [H, W] (in cells) to ``goal_cell`` over free cells.

    8-connected moves cost 1 (straight) or sqrt(2) (diagonal, only when both side cells are
    free: no corner cutting); unreachable cells get ``inf``. A bounded Bellman–Ford relaxation
    (every sweep relaxes all cells at once), stopped when nothing changes.
    """
    h, w = free.shape
    inf = jnp.float32(jnp.inf)
    dist0 = jnp.full((h, w), inf).at[goal_cell[0], goal_cell[1]].set(0.0)
    dist0 = jnp.where(free, dist0, inf)
    moves = [(dy, dx, 1.0) for dy, dx in _CROSS]
    if diagonal:
        moves += [(dy, dx, math.sqrt(2.0)) for dy in (1, -1) for dx in (1, -1)]

    def shift_f(a, dy, dx):
        pad = jnp.pad(a, 1, constant_values=jnp.inf)
        return jax.lax.dynamic_slice(pad, (1 - dy, 1 - dx), (h, w))

    def shift_b(a, dy, dx):
        pad = jnp.pad(a, 1, constant_values=False)
        return jax.lax.dynamic_slice(pad, (1 - dy, 1 - dx), (h, w))

    def body(carry):
        dist, _, it = carry
        best = dist
        for dy, dx, c in moves:
            cand = shift_f(dist, dy, dx) + c
            if dy and dx:
                cand = jnp.where(shift_b(free, dy, 0) & shift_b(free, 0, dx), cand, inf)
            best = jnp.minimum(best, cand)
        best = jnp.where(free, best, inf)
        return best, jnp.any(best < dist), it + 1

    dist, _, _ = jax.lax.while_loop(lambda c: c[1] & (c[2] < max_iters), body, (dist0, jnp.bool_(True), jnp.int32(0)))
    return dist
