"""Grid graph maths, the one home for it (ARCHITECTURE.md): connectivity, the planning grid,
the 8-connected relaxation and shortest-path lengths on occupancy grids (bounded loops only).

- ``connected`` is the check every generator runs: start and goal must be joined by cells a disc
  robot fits through. It is conservative — obstacles are grown by the robot radius and the grid
  may be coarsened (a coarse block is free only if all its cells are), so "connected" here
  implies connected on the exact grid, and a rejected map is only ever a false alarm.
- ``planning_grid`` is the grid every planner and L* work on (obstacles grown by the robot
  radius rounded up to whole cells), ``relax8`` the one Bellman relaxation of its 8-connected
  graph (no corner cutting), ``bfs_distance`` the Jacobi reference, ``fast_distance`` the
  Gauss–Seidel solver and ``shortest_path_length`` the L* that SPL uses (DESIGN.md "Evaluation").
- ``batch_last_vmap`` is how a solver runs under ``vmap``: maps laid out batch-last, in chunks
  on the CPU (shared by ``fast_distance`` and value iteration in ``planners/dp.py``).
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

def inflate(occ: jax.Array, cells: int) -> jax.Array:
    """Grow occupied cells [H, W] bool by ``cells`` in every direction (square structuring element).

    The outside of the map counts as occupied (it is wall), so cells near the border grow too.
    """
    if cells <= 0:
        return occ
    if cells <= 4:  # separable shifted ORs: the same cells, far cheaper than reduce_window under vmap
        return dilate(occ, cells)
    k = 2 * cells + 1
    padded = jnp.pad(occ.astype(jnp.int8), cells, constant_values=1)
    grown = jax.lax.reduce_window(padded, jnp.int8(0), jax.lax.max, (k, k), (1, 1), "VALID")
    return grown > 0


def dilate(x: jax.Array, cells: int) -> jax.Array:
    """``inflate`` of every bit plane of ``x`` [H, W] (bool or unsigned ints: OR of the square
    neighbourhood, separably; the outside is all ones)."""
    if cells <= 0:
        return x
    h, w = x.shape
    fill = True if x.dtype == jnp.bool_ else jnp.iinfo(x.dtype).max
    xp = jnp.pad(x, cells, constant_values=fill)
    k = 2 * cells + 1
    rows = functools.reduce(jnp.bitwise_or, [xp[i:i + h, :] for i in range(k)])
    return functools.reduce(jnp.bitwise_or, [rows[:, j:j + w] for j in range(k)])


def coarsen_free(free: jax.Array, f: int) -> jax.Array:
    """Coarse free mask: a f×f block is free only if every cell in it is free (cells past the edge count as blocked)."""
    if f == 1:
        return free
    h, w = free.shape
    hp, wp = -(-h // f) * f, -(-w // f) * f
    pad = jnp.zeros((hp, wp), bool).at[:h, :w].set(free)
    return pad.reshape(hp // f, f, wp // f, f).all(axis=(1, 3))


def pack_bits(mask: jax.Array) -> jax.Array:
    """Bool [H, W] -> uint32 [H, ceil(W/32)], column 32k+b in bit b of word k."""
    h, w = mask.shape
    nw = -(-w // 32)
    pad = jnp.zeros((h, nw * 32), jnp.uint32).at[:, :w].set(mask.astype(jnp.uint32))
    return jnp.sum(pad.reshape(h, nw, 32) << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)


def flood_fill_bits(free: jax.Array, seed: jax.Array, max_iters: int, unroll: int = 8) -> jax.Array:
    """Cells reachable from ``seed`` through ``free`` by 4-connected moves, on bit-packed rows
    (32 cells per uint32 op). A ``while_loop`` that stops when nothing changes or after
    ``max_iters`` dilations (bounded).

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


def planning_grid(m, resolution: float, robot_radius: float, target=None):
    """(free [H, W], target cell, start cell) of map ``m``: the grid with obstacles grown by the
    robot radius rounded up to whole cells (as ``connected``), the outside is wall; the start,
    goal and target cells are free (the robot stands there / must reach them)."""
    target = m.goal if target is None else target
    cells = int(math.ceil(robot_radius / resolution - 1e-9))
    free = ~inflate(m.grid != 0, cells)
    t = world_to_cell(target, resolution)
    s = world_to_cell(m.start, resolution)
    g = world_to_cell(m.goal, resolution)
    free = free.at[t[0], t[1]].set(True).at[s[0], s[1]].set(True).at[g[0], g[1]].set(True)
    return free, t, s


def shortest_path_length(m, resolution: float, robot_radius: float, target=None) -> jax.Array:
    """L8 (m): the 8-connected shortest path (no corner cutting) from the start cell of map ``m``
    to ``target`` (default: its goal) on its planning grid; ``inf`` if unreachable. Equals value
    iteration's optimal cost-to-go there (no slip) bit for bit (tests/test_dp.py). vmap over maps."""
    free, t, s = planning_grid(m, resolution, robot_radius, target)
    v = fast_distance(free, t)
    if resolution != 1.0:
        v = v * jnp.float32(resolution)
    return v[s[0], s[1]]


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


def bfs_distance(free: jax.Array, goal_cell: jax.Array, max_iters: int) -> jax.Array:
    """Exact shortest-path cost [H, W] (in cells) to ``goal_cell`` over free cells.

    8-connected moves cost 1 (straight) or sqrt(2) (diagonal, only when both side cells are
    free: no corner cutting); unreachable cells get ``inf``. A bounded Bellman–Ford relaxation
    (``jacobi_step``: every sweep relaxes all cells at once), stopped when nothing changes. The
    reference the faster ``fast_distance`` and value iteration are tested against.
    """
    dist0 = _goal_dist0(free, goal_cell)

    def body(carry):
        dist, _, it = carry
        best = jacobi_step(dist, free)
        return best, jnp.any(best < dist), it + 1

    dist, _, _ = jax.lax.while_loop(lambda c: c[1] & (c[2] < max_iters), body, (dist0, jnp.bool_(True), jnp.int32(0)))
    return dist


_SQRT2 = math.sqrt(2.0)
_INF = float("inf")


def pad(a: jax.Array, fill) -> jax.Array:
    """``a`` [H, W, *batch] with a ring of one ``fill`` cell around the grid (the outside is wall)."""
    return jnp.pad(a, [(1, 1), (1, 1)] + [(0, 0)] * (a.ndim - 2), constant_values=fill)


def neighbour(ap: jax.Array, dy: int, dx: int) -> jax.Array:
    """a[y + dy, x + dx] for every interior (y, x) of the padded array ``ap``."""
    h, w = ap.shape[0] - 2, ap.shape[1] - 2
    return ap[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]


def select_min(a, b):
    """min(a, b) as compare + select: vectorizes on XLA:CPU, where ``jnp.minimum``'s NaN handling costs more."""
    return jnp.where(a < b, a, b)


def relax8(v: jax.Array, fp: jax.Array, gamma: float = 1.0, centre=None) -> jax.Array:
    """The one 8-connected relaxation of the grid graph: per cell, min over its allowed moves of
    move cost (1 or √2 cells) + ``gamma`` × v(target). A diagonal is allowed only when both side
    cells are free (no corner cutting). ``v`` [H, W, *b] (+inf on blocked cells), ``fp`` the
    padded free mask (``pad(free, False)``).

    Diagonals share their side-cell tests: min over dx of [free(y, x+dx)] v(y+dy, x+dx), then
    [free(y+dy, x)] (the same float32 as the min over all 8 candidates: rounding is monotone, so
    min(a, b) + c == min(a + c, b + c)). Blocked cells come out +inf; with ``centre`` (bool
    [H, W, *b]) only those cells are relaxed and the others keep ``v`` (one select either way).
    Shared by ``bfs_distance``/``fast_distance`` (through ``jacobi_step``) and value iteration.
    """
    vp = pad(v, _INF)
    nb = neighbour
    g = (lambda x: x) if gamma == 1.0 else (lambda x: jnp.float32(gamma) * x)
    best = g(select_min(select_min(nb(vp, 0, 1), nb(vp, 0, -1)), select_min(nb(vp, 1, 0), nb(vp, -1, 0)))) + jnp.float32(1.0)
    left, right = nb(fp, 0, -1), nb(fp, 0, 1)
    for dy in (1, -1):
        d = select_min(jnp.where(left, nb(vp, dy, -1), _INF), jnp.where(right, nb(vp, dy, 1), _INF))
        best = select_min(best, jnp.where(nb(fp, dy, 0), g(d) + jnp.float32(_SQRT2), _INF))
    if centre is None:
        return jnp.where(nb(fp, 0, 0), best, _INF)
    return jnp.where(centre, best, v)


def jacobi_step(dist: jax.Array, free: jax.Array) -> jax.Array:
    """One Bellman–Ford sweep (all 8 moves, all cells at once) of [H, W, *batch] distances."""
    return jnp.where(free, select_min(dist, relax8(dist, pad(free, False))), _INF)


def _ax0_shift(a: jax.Array, off: int, fill) -> jax.Array:
    """a[x + off] along axis 0 (static ``off``), ``fill`` shifted in."""
    edge = jnp.full((abs(off),) + a.shape[1:], fill, a.dtype)
    return jnp.concatenate([a[off:], edge]) if off > 0 else jnp.concatenate([edge, a[:off]])


def _row_relax_level(s: int):
    """One doubling level of stride ``s``: (v, ok) -> (v relaxed by jumps of s, ok for stride 2s)."""
    def run(carry):
        v, ok = carry
        sf = jnp.float32(s)
        left = jnp.where(ok, _ax0_shift(v, -s, jnp.inf) + sf, jnp.inf)
        right = jnp.where(_ax0_shift(ok, s, False), _ax0_shift(v, s, jnp.inf) + sf, jnp.inf)
        return jnp.minimum(v, jnp.minimum(left, right)), ok & _ax0_shift(ok, -s, False)
    return run


def _row_relax_loop(v: jax.Array, f: jax.Array) -> jax.Array:
    levels = (v.shape[0] - 1).bit_length()
    branches = [_row_relax_level(1 << k) for k in range(levels)]
    ok = f & _ax0_shift(f, -1, False)
    return jax.lax.fori_loop(0, levels, lambda k, c: jax.lax.switch(k, branches, c), (v, ok))[0]


def _row_relax_unrolled(v: jax.Array, f: jax.Array) -> jax.Array:
    carry = (v, f & _ax0_shift(f, -1, False))
    for k in range((v.shape[0] - 1).bit_length()):
        carry = _row_relax_level(1 << k)(carry)
    return carry[0]


def _row_relax(v: jax.Array, f: jax.Array) -> jax.Array:
    """Exact in-row distance transform along axis 0 of a row [W, *batch]:
    v[x] <- min over y in x's run of free cells of v[y] + |x - y| (v is inf off ``f``).

    Hillis–Steele doubling, both directions at once: after the level of stride s every offset
    |x - y| < 2s is covered; ``ok`` [x] says cells x - s .. x are all free, so no jump crosses an
    obstacle. On CPU one level per trip of a ``fori_loop`` (through a ``switch`` on static
    strides): unrolled, XLA:CPU fuses the shifted reads of every earlier level into each later one
    and recomputes them (exponential work), and dynamic-offset slices are ~3x slower. Elsewhere
    the levels are unrolled (no per-level loop trips or branch syncs on a GPU).
    """
    if v.shape[0] == 1:
        return v
    return jax.lax.platform_dependent(v, f, cpu=_row_relax_loop, default=_row_relax_unrolled)


def _raster_sweep(dist: jax.Array, pen: jax.Array, reverse) -> jax.Array:
    """One Gauss–Seidel half-sweep over the rows of [H, W, *batch] arrays, top to bottom (or bottom
    to top when ``reverse``): each row first takes the moves from the neighbour row already swept —
    straight (cost 1) and diagonal (sqrt 2, only when both side cells are free) — then the exact
    in-row transform. Every value written is the cost of a real path, or the old value.

    ``pen`` is 0 on free cells and inf on blocked ones: masks are additions of it (exact, and much
    faster than boolean selects on CPU), so each candidate is the very float32 a Jacobi step of
    ``bfs_distance`` computes.
    """
    sq2 = jnp.float32(_SQRT2)
    inf = jnp.float32(jnp.inf)

    def step(carry, row):
        pd, pp = carry            # swept distances / pen of the neighbour row
        d, p = row
        v = jnp.minimum(d, pd + jnp.float32(1.0))
        diag = jnp.minimum(_ax0_shift(pd, -1, inf) + _ax0_shift(p, -1, inf),
                           _ax0_shift(pd, 1, inf) + _ax0_shift(p, 1, inf)) + (pp + sq2)
        v = _row_relax(jnp.minimum(v, diag) + p, p == 0)
        return (v, p), v

    init = (jnp.full(dist.shape[1:], inf), jnp.full(pen.shape[1:], inf))
    return jax.lax.cond(reverse,
                        lambda: jax.lax.scan(step, init, (dist, pen), reverse=True)[1],
                        lambda: jax.lax.scan(step, init, (dist, pen))[1])


def _settle(dist: jax.Array, free: jax.Array, max_rounds: int) -> jax.Array:
    """Half-sweeps, alternately down and up, until one after the first changes nothing, or
    ``max_rounds`` rounds (2 half-sweeps each); then Jacobi steps while anything still changes
    (none at all when the sweeps settled).

    Why a still half-sweep (say down) proves the fixpoint: it left every row unchanged, so each
    row already satisfies its straight and diagonal inequalities from the row above and the unit
    in-row ones (the first doubling level is exactly those); the half-sweep before it (up) left
    every row no higher than its candidates from the row below, computed in float32 exactly as a
    Jacobi step computes them, and no value changed since. So all 8 Bellman inequalities hold:
    a ``bfs_distance`` step would change nothing.
    """
    h, w = free.shape[:2]
    pen = jnp.where(free, jnp.float32(0.0), jnp.inf)

    def body(c):
        d, up, _, it = c
        new = _raster_sweep(d, pen, up)
        return new, ~up, jnp.any(new < d), it + 1

    def unsettled(c):
        return c[2] | (c[3] < 2)

    d, _, changed, it = jax.lax.while_loop(
        lambda c: unsettled(c) & (c[3] < 2 * max_rounds), body,
        (dist, jnp.bool_(False), jnp.bool_(True), jnp.int32(0)))

    def j_body(c):
        d, _, it = c
        new = jacobi_step(d, free)
        return new, jnp.any(new < d), it + 1

    return jax.lax.while_loop(lambda c: c[1] & (c[2] < h * w), j_body,
                              (d, changed | (it < 2), jnp.int32(0)))[0]


def _goal_dist0(free: jax.Array, goal_cell: jax.Array) -> jax.Array:
    h, w = free.shape
    dist0 = jnp.full((h, w), jnp.inf, jnp.float32).at[goal_cell[0], goal_cell[1]].set(0.0)
    return jnp.where(free, dist0, jnp.inf)


def fast_distance(free: jax.Array, goal_cell: jax.Array, max_rounds: int = 64) -> jax.Array:
    """``bfs_distance(free, goal_cell, h * w)`` — same graph, costs, float32 and
    ``inf`` for unreachable cells — in a few raster sweeps instead of one Jacobi sweep per path cell.

    Gauss–Seidel: a ``lax.scan`` over rows, alternately downwards and upwards; each row is relaxed
    from the row just swept (straight and, without corner cutting, diagonal moves) and then by an
    exact in-row distance transform (doubling over runs of free cells), so one half-sweep settles
    every path monotone in the row index and a round (down + up) absorbs one vertical reversal.
    It stops at the first half-sweep after the first one that changes nothing — then all 8
    Bellman inequalities hold in float32, the fixpoint ``bfs_distance`` stops at (see
    ``_settle``) — or after ``max_rounds`` rounds (static); a grid not settled by then goes on
    with Jacobi steps until it is, so the result is exact for any ``max_rounds``. Every value
    ever written is the cost of a real path, so the fixpoint is the shortest-path cost.

    jit- and vmap-able (``custom_vmap``): under ``vmap`` the maps are laid out batch-last (each
    row step works on one [W, batch] slab) and a batch stops once its slowest map has settled; on
    CPU the batch goes in chunks of ~64 maps (``_CPU_CHUNK``), on GPU all at once. Timings against
    value iteration: benchmarks/results/dp_throughput_*.md.
    """
    return _fast_distance_cv(max_rounds)(free, goal_cell)


_CPU_CHUNK = 64  # maps settled together on CPU: small slabs stay in cache, and a chunk stops with its slowest map


def _chunked(batch_fn, free: jax.Array, goal_cell: jax.Array, chunk: int, single_fn=None, balanced: bool = True):
    """``batch_fn(free [B, H, W], goal_cell [B, 2])`` over chunks of at most ``chunk`` maps, one
    after another (``lax.map``). Padding maps are all blocked (they settle at once); ``balanced``
    spreads the maps evenly over the chunks (else every chunk holds exactly ``chunk``);
    ``single_fn(free [H, W], goal_cell [2])`` runs a batch of one in the unbatched layout."""
    b = free.shape[0]
    if b == 1 and single_fn is not None:
        return jax.tree.map(lambda x: x[None], single_fn(free[0], goal_cell[0]))
    n = -(-b // chunk)
    if n == 1:
        return batch_fn(free, goal_cell)
    size = -(-b // n) if balanced else chunk
    pad_n = n * size - b
    free = jnp.concatenate([free, jnp.zeros((pad_n,) + free.shape[1:], bool)])
    goal_cell = jnp.concatenate([goal_cell, jnp.zeros((pad_n, 2), goal_cell.dtype)])
    out = jax.lax.map(lambda a: batch_fn(a[0], a[1]),
                      (free.reshape((n, size) + free.shape[1:]), goal_cell.reshape((n, size, 2))))
    return jax.tree.map(lambda x: x.reshape((n * size,) + x.shape[2:])[:b], out)


def broadcast_unbatched(axis_size: int, in_batched, *args):
    """In a ``custom_vmap`` rule: give every argument the batch axis, broadcasting the unbatched ones."""
    return tuple(a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip(args, in_batched))


def batch_last_vmap(single_fn, batch_fn, cpu_chunk: int, balanced: bool = True, one_map_unbatched: bool = False,
                    n_out: int = 1):
    """A solver ``(free [H, W], goal_cell [2]) -> out`` that, under ``jax.vmap``, runs
    ``batch_fn(free [B, H, W], goal_cell [B, 2])`` instead: maps laid out batch-last (every shifted
    read is a contiguous SIMD vector of maps), in chunks of ``cpu_chunk`` maps on the CPU
    (``_chunked``; ``balanced``: even chunks, else exactly ``cpu_chunk``; ``one_map_unbatched``: a
    batch of one runs ``single_fn``) and all at once elsewhere. ``n_out``: number of outputs."""

    @jax.custom_batching.custom_vmap
    def fn(free, goal_cell):
        return single_fn(free, goal_cell)

    @fn.def_vmap
    def fn_vmap(axis_size, in_batched, free, goal_cell):
        free, goal_cell = broadcast_unbatched(axis_size, in_batched, free, goal_cell)
        cpu = functools.partial(_chunked, batch_fn, chunk=cpu_chunk,
                                single_fn=single_fn if one_map_unbatched else None, balanced=balanced)
        out = jax.lax.platform_dependent(free, goal_cell, cpu=cpu, default=batch_fn)
        return out, (True,) * n_out if n_out > 1 else True

    return fn


def _settle_batch(free: jax.Array, goal_cell: jax.Array, max_rounds: int) -> jax.Array:
    """``_settle`` of a batch [B, H, W], laid out batch-last ([H, W, B]: rows are [W, B] slabs)."""
    dist0 = jax.vmap(_goal_dist0)(free, goal_cell)
    out = _settle(jnp.transpose(dist0, (1, 2, 0)), jnp.transpose(free, (1, 2, 0)), max_rounds)
    return jnp.transpose(out, (2, 0, 1))


@functools.lru_cache(maxsize=None)
def _fast_distance_cv(max_rounds: int):
    """custom_vmap'd (free, goal_cell) -> dist for a static ``max_rounds``."""
    return batch_last_vmap(lambda f, g: _settle(_goal_dist0(f, g), f, max_rounds),
                           functools.partial(_settle_batch, max_rounds=max_rounds), _CPU_CHUNK)


# ---------------------------------------------------------------------------------------------
# Coarse planning on a belief (issue 16, item 3): a fixed-shape coarse grid whose passability
# comes from a fine (inflated) traversability mask through EDGES, so a door narrower than a
# coarse cell stays open; an int16 distance-to-goal field relaxed a fixed number of Jacobi
# sweeps per step (warm-started by the caller); line of sight of a disc on a local window.
# ---------------------------------------------------------------------------------------------
COARSE_STRAIGHT = 5  # int16 cost of a straight coarse move (one coarse cell)
COARSE_DIAG = 7  # int16 cost of a diagonal move (7/5 = 1.4 ~ sqrt 2)
COARSE_CAP = 32000  # "unreachable" (values never exceed it; cap + 7 < 2**15)
# The 8 moves (d_row, d_col) of the coarse graph, straight first, and their costs.
COARSE_MOVES = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))
COARSE_COSTS = (COARSE_STRAIGHT,) * 4 + (COARSE_DIAG,) * 4


def coarse_factor(resolution: float, cell: float = 2.0, tile: int = 8) -> int:
    """Coarse cell size f (fine cells): the largest power of two dividing ``tile`` with
    f · ``resolution`` <= ``cell`` metres (1 if none is). 1 m grids -> 2 (250 m maps: 125 x 125
    coarse cells of 2 m), 2 m grids -> 1 (the coarse grid is the fine grid)."""
    f = 1
    while 2 * f <= tile and 2 * f * resolution <= cell + 1e-9:
        f *= 2
    return f


def coarse_passability(trav: jax.Array, f: int):
    """Coarse node and edge passability from a fine traversability mask.

    ``trav`` bool [f·hc + 2, f·wc + 2]: fine cells the robot's centre may occupy (occupancy grown
    by the robot radius), with a ring of one fine cell around the hc x wc coarse cells (read for
    the edges of the last row/column; pad with False where there is nothing). Returns bool
    [hc, wc] arrays ``(node, east, north)``: ``node`` = some fine cell of the block is
    traversable; ``east[i, j]`` = some fine row of block row i has traversable cells on both sides
    of the boundary between coarse columns j and j+1 (a fine move crosses it); ``north`` the same
    across the boundary between coarse rows i and i+1. Inside a block connectivity is assumed:
    with a grown band of >= f - 1 fine cells (walls of >= 1 cell, f <= 4, radius >= 1/2 cell) no
    straight wall can split a block.
    """
    core = trav[1:-1, 1:-1]
    any_ = lambda xs: functools.reduce(jnp.bitwise_or, xs)
    # Strided slices and explicit ORs: gathers and small-axis reductions are slow under vmap on
    # the CPU. Works on bool masks and, plane by plane, on unsigned bit planes.
    node = any_([core[a::f, b::f] for a in range(f) for b in range(f)])
    # The last column of each block (core columns f-1, 2f-1, ...) and the column after it.
    cross = core[:, f - 1::f] & trav[1:-1, f + 1::f]  # [hf, wc]
    east = any_([cross[a::f] for a in range(f)])
    cross = core[f - 1::f, :] & trav[f + 1::f, 1:-1]  # [hc, wf]
    north = any_([cross[:, b::f] for b in range(f)])
    return node, east, north


def _shift2(a: jax.Array, di: int, dj: int, fill) -> jax.Array:
    """out[i, j] = a[i + di, j + dj] (``fill`` outside), static offsets."""
    ap = jnp.pad(a, 1, constant_values=fill)
    h, w = a.shape
    return ap[1 + di:1 + di + h, 1 + dj:1 + dj + w]


def coarse_open8(node: jax.Array, east: jax.Array, north: jax.Array) -> jax.Array:
    """bool [8, hc, wc]: whether the move ``COARSE_MOVES[k]`` from each coarse cell is allowed.

    Straight moves need their edge (and both nodes); a diagonal needs both L-shaped detours
    through its side cells open (no corner cutting)."""
    e = east & node & _shift2(node, 0, 1, False)
    n = north & node & _shift2(node, 1, 0, False)
    w_ = _shift2(e, 0, -1, False)  # move west = the east edge of the cell on the left
    s_ = _shift2(n, -1, 0, False)
    ne = e & _shift2(n, 0, 1, False) & n & _shift2(e, 1, 0, False)
    nw = w_ & _shift2(n, 0, -1, False) & n & _shift2(w_, 1, 0, False)
    se = s_ & _shift2(e, -1, 0, False) & e & _shift2(s_, 0, 1, False)
    sw = s_ & _shift2(w_, -1, 0, False) & w_ & _shift2(s_, 0, -1, False)
    return jnp.stack([e, w_, n, s_, ne, nw, se, sw])


def coarse_open_bits(node: jax.Array, east: jax.Array, north: jax.Array) -> jax.Array:
    """``coarse_open8`` packed: uint8 [hc, wc] whose bit k says whether move ``COARSE_MOVES[k]`` is
    allowed (one byte per cell; what ``coarse_sweeps`` and the waypoint search read)."""
    u = lambda m: m.astype(jnp.uint8)
    e = u(east & node & _shift2(node, 0, 1, False))
    n = u(north & node & _shift2(node, 1, 0, False))
    w_ = _shift2(e, 0, -1, 0)
    s_ = _shift2(n, -1, 0, 0)
    ne = e & _shift2(n, 0, 1, 0) & n & _shift2(e, 1, 0, 0)
    nw = w_ & _shift2(n, 0, -1, 0) & n & _shift2(w_, 1, 0, 0)
    se = s_ & _shift2(e, -1, 0, 0) & e & _shift2(s_, 0, 1, 0)
    sw = s_ & _shift2(w_, -1, 0, 0) & w_ & _shift2(s_, 0, -1, 0)
    return e | (w_ << 1) | (n << 2) | (s_ << 3) | (ne << 4) | (nw << 5) | (se << 6) | (sw << 7)


def _relax_once(v: jax.Array, allowed, goal: jax.Array) -> jax.Array:
    """One sweep of ``coarse_relax``; ``allowed(k)`` the bool [hc, wc] mask of move k, ``goal`` the
    goal cell's mask. One pad per sweep and a balanced min tree: a chain of compare-selects makes
    XLA:CPU fuse (and recompute) every earlier candidate into each later one."""
    cap = jnp.int16(COARSE_CAP)
    h, w = v.shape
    vp = jnp.pad(v, 1, constant_values=cap)
    cands = [jnp.where(allowed(k), vp[1 + di:1 + di + h, 1 + dj:1 + dj + w] + jnp.int16(c), cap)
             for k, ((di, dj), c) in enumerate(zip(COARSE_MOVES, COARSE_COSTS))]
    while len(cands) > 1:
        cands = [jnp.minimum(cands[i], cands[i + 1]) for i in range(0, len(cands), 2)]
    return jnp.where(goal, jnp.int16(0), jnp.minimum(cands[0], cap))  # an open move to a cap cell stays cap


def _goal_mask(shape, goal_cell: jax.Array) -> jax.Array:
    h, w = shape
    return (jnp.arange(h)[:, None] == goal_cell[0]) & (jnp.arange(w)[None, :] == goal_cell[1])


def coarse_sweeps(v: jax.Array, bits: jax.Array, goal_cell: jax.Array, sweeps: int) -> jax.Array:
    """``sweeps`` x ``coarse_relax`` on the packed graph ``bits`` (``coarse_open_bits``), in a
    ``fori_loop`` (unrolled, XLA:CPU fuses the sweeps into each other and recomputes them)."""
    goal = _goal_mask(v.shape, goal_cell)
    allowed = lambda k: (bits & jnp.uint8(1 << k)) != 0
    return jax.lax.fori_loop(0, sweeps, lambda _, x: _relax_once(x, allowed, goal), v)


def coarse_relax(v: jax.Array, open8: jax.Array, goal_cell: jax.Array) -> jax.Array:
    """One Jacobi Bellman sweep of the int16 distance field ``v`` [hc, wc] on the coarse graph:
    v(c) <- min over allowed moves of cost + v(c + move), the goal cell 0, cells with no allowed
    move ``COARSE_CAP``. No min with the old value, so the field also RISES where the belief
    closed a route (warm starts converge from below as well as from above)."""
    return _relax_once(v, lambda k: open8[k], _goal_mask(v.shape, goal_cell))


def coarse_octile(shape: tuple[int, int], goal_cell: jax.Array) -> jax.Array:
    """int16 distance field of an empty coarse grid (the freespace assumption's warm start):
    5 max(|di|, |dj|) + 2 min(|di|, |dj|) to ``goal_cell``."""
    h, w = shape
    di = jnp.abs(jnp.arange(h)[:, None] - goal_cell[0])
    dj = jnp.abs(jnp.arange(w)[None, :] - goal_cell[1])
    d = COARSE_STRAIGHT * jnp.maximum(di, dj) + (COARSE_DIAG - COARSE_STRAIGHT) * jnp.minimum(di, dj)
    return jnp.minimum(d, COARSE_CAP).astype(jnp.int16)


def coarse_distance(open8: jax.Array, goal_cell: jax.Array, max_iters: int) -> jax.Array:
    """The exact replan: ``coarse_relax`` from scratch (cap everywhere, 0 at the goal) until nothing
    changes (or ``max_iters`` sweeps). The reference the warm-started field is measured against."""
    v0 = jnp.full(open8.shape[1:], COARSE_CAP, jnp.int16)
    v0 = coarse_relax(v0, open8, goal_cell)

    def body(c):
        v, _, it = c
        new = coarse_relax(v, open8, goal_cell)
        return new, jnp.any(new != v), it + 1

    return jax.lax.while_loop(lambda c: c[1] & (c[2] < max_iters), body, (v0, jnp.bool_(True), jnp.int32(0)))[0]


_NB9 = tuple((a, b) for a in (-1, 0, 1) for b in (-1, 0, 1))  # (d_row, d_col) of a cell's 3 x 3 block


def neighbourhood_code(occ: jax.Array) -> jax.Array:
    """int16 [h, w]: bit k of cell (i, j) = ``occ[i + a, j + b]`` for ``(a, b) = _NB9[k]`` (cells
    outside the window occupied): a point's 3 x 3 block in one gather (``segment_clear_code``)."""
    h, w = occ.shape
    op = jnp.pad(occ, 1, constant_values=True)
    return functools.reduce(jnp.bitwise_or, [op[1 + a:1 + a + h, 1 + b:1 + b + w].astype(jnp.int16) << k
                                             for k, (a, b) in enumerate(_NB9)])


def points_blocked(code: jax.Array, origin: jax.Array, resolution: float, x: jax.Array, y: jax.Array,
                   radius: float) -> jax.Array:
    """Whether an occupied cell lies within ``radius`` (<= one cell) of each point (``x``, ``y``)
    (metres, any shape), on the window's ``neighbourhood_code`` (cell (0, 0) = global cell
    ``origin``; outside the window occupied): one gather per point, the exact point-to-box
    distance to the 3 x 3 cells around it, elementwise per axis (no small-axis reductions)."""
    h, w = code.shape
    col = jnp.floor(x / resolution).astype(jnp.int32)
    row = jnp.floor(y / resolution).astype(jnp.int32)
    lr, lc = row - origin[0], col - origin[1]
    inside = (lr >= 0) & (lr < h) & (lc >= 0) & (lc < w)
    # A point whose own cell is outside the window is blocked (that cell is occupied and near).
    blk = jnp.where(inside, code[jnp.clip(lr, 0, h - 1), jnp.clip(lc, 0, w - 1)], jnp.int16(0x1FF))

    def g2(cell, p, d):  # squared distance along one axis to the cell ``cell + d``
        lo = (cell + d).astype(jnp.float32) * resolution
        g = jnp.maximum(jnp.maximum(lo - p, p - (lo + resolution)), 0.0)
        return g * g

    gx = [g2(col, x, d) for d in (-1, 0, 1)]
    gy = [g2(row, y, d) for d in (-1, 0, 1)]
    r2 = jnp.float32(radius * radius)
    near = functools.reduce(jnp.bitwise_or, [(gx[1 + b] + gy[1 + a] < r2).astype(jnp.int16) << k
                                             for k, (a, b) in enumerate(_NB9)])
    return (blk & near) != 0


def segment_clear_code(code: jax.Array, origin: jax.Array, resolution: float, p0: jax.Array, p1: jax.Array,
                       radius: float, n: int) -> jax.Array:
    """``segment_clear`` on the window's ``neighbourhood_code`` (compute it once for many segments)."""
    t = jnp.linspace(0.0, 1.0, n)
    x = p0[0] + t * (p1[0] - p0[0])
    y = p0[1] + t * (p1[1] - p0[1])
    return ~jnp.any(points_blocked(code, origin, resolution, x, y, radius))


def segment_clear(occ: jax.Array, origin: jax.Array, resolution: float, p0: jax.Array, p1: jax.Array,
                  radius: float, n: int) -> jax.Array:
    """Line of sight of a disc: True iff no occupied cell of ``occ`` lies within ``radius`` of the
    ``n`` points spaced evenly on the segment p0 -> p1 (metres).

    ``occ`` bool [h, w] is a local window whose cell (0, 0) is the global cell ``origin`` (row,
    col); cells outside the window count as occupied. Each point checks the exact point-to-box
    distance to the 3 x 3 cells around it (``radius`` <= one cell)."""
    return segment_clear_code(neighbourhood_code(occ), origin, resolution, p0, p1, radius, n)
